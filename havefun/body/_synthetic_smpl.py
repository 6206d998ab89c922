"""Small synthetic SMPL-X and MANO model files, in the exact formats of the licensed ones (tests, CI).

The real files cannot be shipped. These stand-ins have the real key names, dtypes and array
layouts (SMPL-X ``.npz``: ``shapedirs [V, 3, 400]`` or ``[V, 3, 20]``, ``posedirs [V, 3, 486]`` or
``[486, 3V]``, ``J_regressor [55, V]``, ``weights [V, 55]``, ``kintree_table [2, 55]``, ``vt``/``ft``,
hand PCA, a pickled ``joint2num`` entry; MANO ``.pkl``: a Python-2-style protocol-2 pickle whose
``v_template`` / ``shapedirs`` / ``posedirs`` are ``chumpy.ch.Ch`` objects and whose ``J_regressor``
is a ``scipy.sparse`` CSC matrix, module paths as the 2017 files spell them) and the real joint
counts and kinematic trees, so the loaders and the kinematics are exercised for real.

Geometry: one closed box per joint, from the joint to its child (a plausible T-pose skeleton for
SMPL-X, an open hand for MANO), so the union is a closed surface (winding-number inside) that
DMTet can be initialised from. ``J_regressor`` row ``j`` averages the four vertices of box ``j``'s
ring at joint ``j`` (so it regresses the joint exactly); skinning weights blend each box with its
parent / child at the ends; blendshapes are random and small. A few hundred vertices.

The MANO hand is built in the wrist frame of docs/BODY_MODELS.md and then moved by a fixed
rotation and translation (:data:`MANO_NATIVE_ROTATION`, :data:`MANO_NATIVE_TRANSLATION`), so
loading must recover the wrist frame.
"""

from __future__ import annotations

import pickle
import sys
import types
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import roma
import torch

from havefun.body.smpl_model import MANO_JOINT_NAMES, MANO_PARENTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS

__all__ = ["write_synthetic_smplx", "write_synthetic_mano", "MANO_NATIVE_ROTATION", "MANO_NATIVE_TRANSLATION"]


def _rot(axis, angle) -> np.ndarray:
    k = np.asarray(axis, dtype=np.float64)
    return roma.rotvec_to_rotmat(torch.from_numpy(k / np.linalg.norm(k) * angle)).numpy()


MANO_NATIVE_ROTATION = _rot((0.3, 1.0, 0.2), 2.0)  # our wrist frame -> the synthetic file's coordinates
MANO_NATIVE_TRANSLATION = np.array([0.0957, 0.0064, 0.0062])


# ------------------------------------------------------------------------------------ skeletons
def _smplx_skeleton():
    """(joints [55, 3], tails {j: point}, half-extents {j: (w1, w2)}) of a T-pose SMPL-X-like body."""
    j = {}
    j["pelvis"] = (0.0, -0.35, 0.0)
    j["spine1"], j["spine2"], j["spine3"] = (0.0, -0.24, -0.01), (0.0, -0.11, 0.01), (0.0, -0.05, 0.02)
    j["neck"], j["head"], j["jaw"] = (0.0, 0.17, -0.02), (0.0, 0.26, 0.01), (0.0, 0.23, 0.05)
    for s, sg in (("left", 1.0), ("right", -1.0)):
        j[f"{s}_hip"], j[f"{s}_knee"] = (0.06 * sg, -0.44, 0.0), (0.10 * sg, -0.82, 0.01)
        j[f"{s}_ankle"], j[f"{s}_foot"] = (0.09 * sg, -1.22, -0.03), (0.11 * sg, -1.27, 0.10)
        j[f"{s}_collar"], j[f"{s}_shoulder"] = (0.07 * sg, 0.10, 0.0), (0.17 * sg, 0.12, -0.01)
        j[f"{s}_elbow"], j[f"{s}_wrist"] = (0.42 * sg, 0.12, -0.03), (0.67 * sg, 0.12, -0.02)
        j[f"{s}_eye_smplhf"] = (0.03 * sg, 0.32, 0.08)
        w = np.array(j[f"{s}_wrist"])
        bases = {"index": (0.095, 0.0, 0.03), "middle": (0.10, 0.0, 0.008), "ring": (0.095, 0.0, -0.014), "pinky": (0.085, 0.0, -0.034)}
        for f, b in bases.items():
            p = w + np.array([b[0] * sg, b[1], b[2]])
            for k, step in zip((1, 2, 3), (0.0, 0.035, 0.025)):
                p = p + np.array([step * sg, 0.0, 0.0])
                j[f"{s}_{f}{k}"] = tuple(p)
        p = w + np.array([0.03 * sg, -0.015, 0.03])
        for k, step in zip((1, 2, 3), ((0, 0, 0), (0.03, -0.005, 0.02), (0.025, 0.0, 0.015))):
            p = p + np.array([step[0] * sg, step[1], step[2]])
            j[f"{s}_thumb{k}"] = tuple(p)
    joints = np.array([j[n] for n in SMPLX_JOINT_NAMES], dtype=np.float64)
    idx = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
    tails = {idx["pelvis"]: joints[idx["pelvis"]] + (0.0, -0.12, 0.0), idx["head"]: joints[idx["head"]] + (0.0, 0.2, 0.0),
             idx["jaw"]: joints[idx["jaw"]] + (0.0, -0.05, 0.05), idx["spine3"]: joints[idx["neck"]]}
    ext = {idx["pelvis"]: (0.16, 0.10), idx["spine1"]: (0.15, 0.10), idx["spine2"]: (0.15, 0.10), idx["spine3"]: (0.17, 0.10),
           idx["neck"]: (0.05, 0.05), idx["head"]: (0.085, 0.10), idx["jaw"]: (0.04, 0.03)}
    for s, sg in (("left", 1.0), ("right", -1.0)):
        tails[idx[f"{s}_wrist"]] = joints[idx[f"{s}_middle1"]]
        tails[idx[f"{s}_eye_smplhf"]] = joints[idx[f"{s}_eye_smplhf"]] + (0.0, 0.0, 0.02)
        tails[idx[f"{s}_foot"]] = joints[idx[f"{s}_foot"]] + (0.0, 0.0, 0.08)
        for f in ("index", "middle", "ring", "pinky"):
            tails[idx[f"{s}_{f}3"]] = joints[idx[f"{s}_{f}3"]] + (0.022 * sg, 0.0, 0.0)
        tails[idx[f"{s}_thumb3"]] = joints[idx[f"{s}_thumb3"]] + (0.02 * sg, 0.0, 0.01)
        ext.update({idx[f"{s}_hip"]: (0.07, 0.07), idx[f"{s}_knee"]: (0.05, 0.05), idx[f"{s}_ankle"]: (0.04, 0.035),
                    idx[f"{s}_foot"]: (0.04, 0.02), idx[f"{s}_collar"]: (0.05, 0.05), idx[f"{s}_shoulder"]: (0.05, 0.05),
                    idx[f"{s}_elbow"]: (0.04, 0.04), idx[f"{s}_wrist"]: (0.04, 0.012), idx[f"{s}_eye_smplhf"]: (0.012, 0.012)})
        for f in ("index", "middle", "ring", "pinky", "thumb"):
            for k in (1, 2, 3):
                ext[idx[f"{s}_{f}{k}"]] = (0.009, 0.008) if f == "thumb" else (0.008, 0.007)
    return joints, tails, ext


def _mano_skeleton():
    """(joints [16, 3], tails, half-extents) of an open right hand in the wrist frame."""
    j = {"wrist": (0.0, 0.0, 0.0)}
    for f, b in {"index": (0.025, 0.085), "middle": (0.003, 0.09), "ring": (-0.018, 0.085), "pinky": (-0.037, 0.075)}.items():
        y = b[1]
        for k, step in zip((1, 2, 3), (0.0, 0.035, 0.025)):
            y += step
            j[f"{f}{k}"] = (b[0], y, 0.0)
    p = np.array([0.025, 0.025, 0.01])
    for k, step in zip((1, 2, 3), ((0, 0, 0), (0.025, 0.02, 0.012), (0.018, 0.02, 0.008))):
        p = p + np.array(step)
        j[f"thumb{k}"] = tuple(p)
    joints = np.array([j[n] for n in MANO_JOINT_NAMES], dtype=np.float64)
    idx = {n: i for i, n in enumerate(MANO_JOINT_NAMES)}
    tails = {idx["wrist"]: joints[idx["middle1"]], idx["thumb3"]: joints[idx["thumb3"]] + (0.012, 0.015, 0.005)}
    for f in ("index", "middle", "ring", "pinky"):
        tails[idx[f"{f}3"]] = joints[idx[f"{f}3"]] + (0.0, 0.02, 0.0)
    ext = {idx["wrist"]: (0.042, 0.013)}
    for f in ("index", "middle", "ring", "pinky", "thumb"):
        for k in (1, 2, 3):
            ext[idx[f"{f}{k}"]] = (0.0085, 0.0075)
    return joints, tails, ext


def _box_mesh(joints, parents, tails, ext, rng):
    """Boxes per joint -> (verts [V, 3], faces [F, 3] outward, weights [V, J], J_regressor [J, V], box_of [V])."""
    n = len(parents)
    children = {b: [c for c in range(n) if parents[c] == b] for b in range(n)}
    verts, faces, box_of, w_rows = [], [], [], []
    regressor = np.zeros((n, 8 * n))
    for b in range(n):
        a = joints[b]
        primary = children[b][0] if children[b] else None
        c = np.asarray(tails[b]) if b in tails else joints[primary]
        u = c - a
        u = u / np.linalg.norm(u)
        ref = np.array([0.0, 0.0, 1.0]) if abs(u[1]) > 0.7 else np.array([0.0, 1.0, 0.0])
        s1 = np.cross(u, ref)
        s1 /= np.linalg.norm(s1)
        s2 = np.cross(u, s1)
        w1, w2 = ext.get(b, (0.03, 0.03))
        base = len(verts)
        for end in (a, c):
            for d1, d2 in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                verts.append(end + d1 * w1 * s1 + d2 * w2 * s2)
                box_of.append(b)
        regressor[b, base:base + 4] = 0.25  # the ring at joint b: its mean is joint b
        quads = [(0, 1, 2, 3), (7, 6, 5, 4)] + [(i, (i + 1) % 4, 4 + (i + 1) % 4, 4 + i) for i in range(4)]
        centre = 0.5 * (a + c)
        for q in quads:
            for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
                t = [base + k for k in tri]
                p = np.array([verts[k] for k in t])
                normal = np.cross(p[1] - p[0], p[2] - p[0])
                faces.append(t if normal @ (p.mean(0) - centre) > 0 else [t[0], t[2], t[1]])
        # weights: the proximal ring blends with the parent, the distal one with the primary child
        for ring, other in ((0, parents[b]), (1, primary)):
            for _ in range(4):
                row = np.zeros(n)
                if other is None or other < 0:
                    row[b] = 1.0
                else:
                    own = (0.65 if ring == 0 else 0.75) + 0.2 * rng.uniform()
                    row[b], row[other] = own, 1.0 - own
                w_rows.append(row)
    return np.array(verts), np.array(faces, dtype=np.int64), np.array(w_rows), regressor[:, : len(verts)], np.array(box_of)


def _blendshapes(verts, box_of, ext, rng, n_comp: int, scale: float, mask=None):
    size = np.array([max(ext.get(int(b), (0.03, 0.03))) for b in box_of])[:, None, None]
    d = rng.normal(size=(len(verts), 3, n_comp)) * scale * size
    if mask is not None:
        d = d * mask[:, None, None]
    return d


# ------------------------------------------------------------------------------------ SMPL-X
def _smplx_arrays(layout: str, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    joints, tails, ext = _smplx_skeleton()
    verts, faces, weights, jreg, box_of = _box_mesh(joints, SMPLX_PARENTS, tails, ext, rng)
    V = len(verts)
    face_ids = {SMPLX_JOINT_NAMES.index(n) for n in ("head", "jaw", "left_eye_smplhf", "right_eye_smplhf")}
    on_face = np.isin(box_of, list(face_ids)).astype(np.float64)
    n_shape, n_expr = (300, 100) if layout == "2020" else (10, 10)
    shapedirs = np.concatenate([_blendshapes(verts, box_of, ext, rng, n_shape, 0.15),
                                _blendshapes(verts, box_of, ext, rng, n_expr, 0.1, on_face)], 2)
    posedirs = _blendshapes(verts, box_of, ext, rng, 9 * 54, 0.02)  # [V, 3, 486]
    if layout != "2020":
        posedirs = posedirs.reshape(V * 3, -1).T  # the [486, 3V] layout some files store
    kintree = np.array([SMPLX_PARENTS, list(range(55))], dtype=np.int64)
    kintree[0, 0] = 2**32 - 1
    # texture coordinates: each box gets its own cell of a 8 x 7 atlas (4 texcoords per ring vertex)
    cell = np.array([[b % 8, b // 8] for b in box_of], dtype=np.float64)
    corner = np.array([[0.1 + 0.8 * ((k % 4) in (1, 2)), 0.1 + 0.8 * (k % 8 >= 4)] for k in range(V)])
    vt = (cell + corner) / np.array([8.0, 7.0])
    comps = {s: np.linalg.qr(rng.normal(size=(45, 45)))[0].T for s in "lr"}
    means = {s: rng.normal(scale=0.15, size=45) for s in "lr"}
    return {
        "v_template": verts, "f": faces.astype(np.uint32), "shapedirs": shapedirs, "posedirs": posedirs,
        "J_regressor": jreg, "weights": weights, "kintree_table": kintree, "vt": vt, "ft": faces.copy(),
        "hands_componentsl": comps["l"], "hands_componentsr": comps["r"], "hands_meanl": means["l"], "hands_meanr": means["r"],
        "hands_coeffsl": rng.normal(size=(12, 45)), "hands_coeffsr": rng.normal(size=(12, 45)),
        "lmk_faces_idx": rng.integers(0, len(faces), size=51), "lmk_bary_coords": rng.dirichlet(np.ones(3), size=51),
        "dynamic_lmk_faces_idx": rng.integers(0, len(faces), size=(79, 17)),
        "dynamic_lmk_bary_coords": rng.dirichlet(np.ones(3), size=(79, 17)),
    }  # fmt: skip


def write_synthetic_smplx(path, layout: str = "2020", seed: int = 0, fmt: str | None = None) -> Path:
    """Write a synthetic ``SMPLX_<GENDER>.npz`` (or ``.pkl``) to ``path``; returns the path.

    Args:
        layout: ``"2020"`` (300 shape + 100 expression components, ``posedirs [V, 3, 486]``) or
            ``"v1"`` (10 + 10, ``posedirs [486, 3V]``).
        fmt: ``"npz"`` or ``"pkl"`` (default: from the suffix). The pickle holds plain numpy arrays
            and a ``scipy.sparse`` CSC ``J_regressor``.
    """
    if layout not in ("2020", "v1"):
        raise ValueError(f"write_synthetic_smplx(): layout must be '2020' or 'v1', got {layout!r}")
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".")
    arrays = _smplx_arrays(layout, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "npz":
        joint2num = np.array({n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}, dtype=object)  # pickled, as in the real file
        with open(path, "wb") as f:
            np.savez(f, joint2num=joint2num, **arrays)
    elif fmt == "pkl":
        import scipy.sparse

        obj = dict(arrays)
        obj["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
        _dump_py2_pickle(obj, path)
    else:
        raise ValueError(f"write_synthetic_smplx(): fmt must be 'npz' or 'pkl', got {fmt!r}")
    return path


# ------------------------------------------------------------------------------------ MANO
class _FakeCh:
    """Pickles as ``chumpy.ch.Ch`` with chumpy's state layout (the instance dict; ``x`` = the value)."""

    def __init__(self, x):
        self.__dict__.update({"x": np.asarray(x, dtype=np.float64), "_dirty_vars": set(), "_itr": None,
                              "_depends_on_deps": {}, "_make_dense": False, "_make_sparse": False})

    def __getstate__(self):
        return dict(self.__dict__)


@contextmanager
def stand_in_modules(mods: dict[str, types.ModuleType]) -> Iterator[None]:
    """``sys.modules`` holds ``mods`` (name -> module) inside the block, so that pickle finds classes
    under those module paths (a chumpy without chumpy); afterwards each name is what it was before."""
    saved = {k: sys.modules.get(k) for k in mods}
    sys.modules.update(mods)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def _dump_py2_pickle(obj: dict, path: Path) -> None:
    """Protocol-2 pickle with the module paths of the 2017 Python-2 files (``chumpy.ch``,
    ``numpy.core.multiarray``, ``scipy.sparse.csc``, ``copy_reg``, ``__builtin__``)."""
    mods = {"chumpy": types.ModuleType("chumpy"), "chumpy.ch": types.ModuleType("chumpy.ch")}
    cls = type("Ch", (_FakeCh,), {"__module__": "chumpy.ch", "__qualname__": "Ch"})
    mods["chumpy.ch"].Ch = cls
    mods["chumpy"].ch = mods["chumpy.ch"]
    with stand_in_modules(mods):
        obj = {k: (cls(v.x) if isinstance(v, _FakeCh) else v) for k, v in obj.items()}
        data = pickle.dumps(obj, protocol=2, fix_imports=True)
    for new, old in ((b"numpy._core.multiarray", b"numpy.core.multiarray"), (b"numpy._core.numeric", b"numpy.core.numeric"),
                     (b"scipy.sparse._csc", b"scipy.sparse.csc"), (b"scipy.sparse._csr", b"scipy.sparse.csr")):
        data = data.replace(b"c" + new + b"\n", b"c" + old + b"\n")  # GLOBAL opcodes: "c<module>\n<name>\n"
    path.write_bytes(data)


def _mano_arrays(seed: int, side: str) -> dict:
    """The arrays of a synthetic MANO file (plain numpy; ``J_regressor`` dense), native coordinates."""
    rng = np.random.default_rng(seed)
    joints, tails, ext = _mano_skeleton()
    verts, faces, weights, jreg, box_of = _box_mesh(joints, MANO_PARENTS, tails, ext, rng)
    if side == "left":  # mirror x (and flip the triangles to keep them outward)
        verts = verts * np.array([-1.0, 1.0, 1.0])
        faces = faces[:, [0, 2, 1]]
    elif side != "right":
        raise ValueError(f"write_synthetic_mano(): side must be 'right' or 'left', got {side!r}")
    native = verts @ MANO_NATIVE_ROTATION.T + MANO_NATIVE_TRANSLATION
    shapedirs = np.einsum("ed,vdk->vek", MANO_NATIVE_ROTATION, _blendshapes(verts, box_of, ext, rng, 10, 0.15))
    posedirs = _blendshapes(verts, box_of, ext, rng, 9 * 15, 0.02)
    kintree = np.array([MANO_PARENTS, list(range(16))], dtype=np.int64)
    kintree[0, 0] = 2**32 - 1
    return {
        "hands_components": np.linalg.qr(rng.normal(size=(45, 45)))[0].T,
        "f": faces.astype(np.uint32),
        "J_regressor": jreg,
        "kintree_table": kintree,
        "J": jreg @ native,
        "bs_style": "lbs",
        "hands_coeffs": rng.normal(size=(20, 45)),
        "weights": weights,
        "posedirs": posedirs,
        "hands_mean": rng.normal(scale=0.15, size=45),
        "v_template": native,
        "shapedirs": shapedirs,
        "bs_type": "lrotmin",
    }


def write_synthetic_mano(path, seed: int = 0, side: str = "right") -> Path:
    """Write a synthetic ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` to ``path`` (real keys, chumpy
    ``v_template`` / ``shapedirs`` / ``posedirs``, sparse ``J_regressor``; a left hand is the mirror
    image in x of the right one before the native transform); returns the path."""
    import scipy.sparse

    obj = _mano_arrays(seed, side)
    for k in ("v_template", "shapedirs", "posedirs"):
        obj[k] = _FakeCh(obj[k])
    obj["J_regressor"] = scipy.sparse.csc_matrix(obj["J_regressor"])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _dump_py2_pickle(obj, path)
    return path
