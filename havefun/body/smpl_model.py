"""SMPL-X (body) and MANO (hand) behind :class:`ParametricModel`, from the user's licensed files.

Optional backends beside Anny for users who hold the model files (they are licence-gated and never
shipped or downloaded). The files are read with :mod:`havefun.body.smpl_files` (no ``smplx`` or
``chumpy`` import) and the model is reimplemented in plain torch:

* rest vertices ``v = v_template + shapedirs · β + expr_dirs · ψ`` (SMPL-X: ``β`` the first
  ``num_betas`` of the 300 (2020 release) or 10 (v1.0) shape components, ``ψ`` the first
  ``num_expression`` of the 100 / 10 expression components stored after them in ``shapedirs``;
  MANO: 10 shape components, no expressions);
* rest joints ``J = J_regressor · (v_template + shapedirs · β)`` (expressions do not move joints,
  the interface's rule; ``smplx`` regresses them from the expressed face too, a sub-millimetre
  difference for the jaw and eyes);
* pose correctives ``v += posedirs · vec(R_b − I)`` over the non-root joints (``pose_correctives``);
* forward kinematics and dense LBS of :mod:`havefun.body.base`. Its pose convention (axis-angle
  per bone about its own head, in the rest world axes carried by the parent) is exactly SMPL's
  local joint rotation, because SMPL's rest joint frames are aligned with the world axes.

Frames (docs/conventions.md: +Y up, facing +Z, +X the body's left): SMPL-X is already in it and is
used as is (identity frame, so poses and translations fitted with ``smplx`` apply unchanged). MANO
is moved to the wrist frame of the Anny hand (origin at the wrist joint of the mean shape, +Y
towards the middle finger's knuckle, +Z out of the palm); :meth:`MANOModel.pose_from_params`
converts native MANO parameters (``global_orient``, ``hand_pose``, ``transl`` as the ``smplx``
package takes them) to a pose that reproduces the native world-space vertices.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from havefun.body.base import ParametricModel, axis_angle_to_matrix
from havefun.body.smpl_files import ModelFileError, check_shape, read_model_file
from havefun.body.anny_model import default_cache_dir

__all__ = [
    "SMPLXModel",
    "MANOModel",
    "SMPLX_JOINT_NAMES",
    "SMPLX_PARENTS",
    "MANO_JOINT_NAMES",
    "MANO_PARENTS",
    "GENDERS",
    "SIDES",
    "default_model_dir",
    "find_model_file",
    "load_smplx",
    "load_mano",
]

GENDERS = ("neutral", "male", "female")
SIDES = ("right", "left")
SHAPE_RANGE = (-10.0, 10.0)  # |β| in standard deviations of the shape PCA; anything larger is garbage input
SHAPE_SCALE = 1.0 / 0.18  # benchmark sampler: β ~ N(0, 1) clipped to ±2.5 (docs/BODY_MODELS.md)

_BODY = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "jaw", "left_eye_smplhf", "right_eye_smplhf",
]  # fmt: skip
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # MANO / SMPL-X order
SMPLX_JOINT_NAMES = _BODY + [f"{s}_{f}{k}" for s in ("left", "right") for f in _FINGERS for k in (1, 2, 3)]
SMPLX_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15] + [
    p for wrist in (20, 21) for f in range(5) for p in (wrist, 25 + 15 * (wrist - 20) + 3 * f, 26 + 15 * (wrist - 20) + 3 * f)
]
MANO_JOINT_NAMES = ["wrist"] + [f"{f}{k}" for f in _FINGERS for k in (1, 2, 3)]
MANO_PARENTS = [-1] + [p for f in range(5) for p in (0, 1 + 3 * f, 2 + 3 * f)]
_ANNY_FINGER = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}


def _smplx_aliases() -> dict[str, str]:
    """Reference (Anny) bone names -> SMPL-X joints; the first alias of a joint is its reference name."""
    a = {"root": "pelvis"}
    for s, p in (("L", "left"), ("R", "right")):
        a.update({f"upperleg01.{s}": f"{p}_hip", f"upperleg02.{s}": f"{p}_hip", f"lowerleg01.{s}": f"{p}_knee",
                  f"lowerleg02.{s}": f"{p}_knee", f"foot.{s}": f"{p}_ankle"})
        a.update({f"toe{i}-1.{s}": f"{p}_foot" for i in range(1, 6)})
    a.update({"spine03": "spine1", "spine04": "spine1", "spine05": "spine1", "spine02": "spine2", "spine01": "spine3",
              "neck01": "neck"})
    for s, p in (("L", "left"), ("R", "right")):
        a.update({f"clavicle.{s}": f"{p}_collar", f"shoulder01.{s}": f"{p}_collar", f"upperarm01.{s}": f"{p}_shoulder",
                  f"upperarm02.{s}": f"{p}_shoulder", f"lowerarm01.{s}": f"{p}_elbow", f"lowerarm02.{s}": f"{p}_elbow",
                  f"wrist.{s}": f"{p}_wrist", f"eye.{s}": f"{p}_eye_smplhf"})
        a.update({f"finger{_ANNY_FINGER[f]}-{k}.{s}": f"{p}_{f}{k}" for f in _FINGERS for k in (1, 2, 3)})
    return a


def _mano_aliases(side: str) -> dict[str, str]:
    s = "R" if side == "right" else "L"
    a = {f"wrist.{s}": "wrist", "root": "wrist"}
    a.update({f"finger{_ANNY_FINGER[f]}-{k}.{s}": f"{f}{k}" for f in _FINGERS for k in (1, 2, 3)})
    return a


# -------------------------------------------------------------------------------------- files
def default_model_dir() -> Path:
    """``$HAVEFUN_MODEL_DIR``, else ``<HAVEFUN_CACHE_DIR or ~/.cache/havefun>/models``."""
    env = os.environ.get("HAVEFUN_MODEL_DIR")
    if env:
        return Path(env).expanduser()
    return default_cache_dir() / "models"


def find_model_file(backend: str, model_dir: Optional[os.PathLike] = None, *, gender: str = "neutral", side: str = "right") -> Path:
    """The SMPL-X / MANO file for ``backend`` in ``model_dir`` (a folder, or the file itself).

    Looks for ``SMPLX_<GENDER>.npz``, ``SMPLX_<GENDER>.pkl``, ``SMPLX_<GENDER>_2020.npz`` (SMPL-X) or
    ``MANO_<SIDE>.pkl`` (MANO), in the folder and in its ``smplx/`` / ``mano/`` subfolder (the
    layout of the ``smplx`` package's ``model_path``).

    Raises:
        ModelFileError: nothing found; the message lists every path tried.
    """
    if backend not in ("smplx", "mano"):
        raise ValueError(f"find_model_file(): backend must be 'smplx' or 'mano', got {backend!r}")
    base = Path(model_dir).expanduser() if model_dir is not None else default_model_dir()
    if base.is_file():
        return base
    if backend == "smplx":
        if gender not in GENDERS:
            raise ValueError(f"find_model_file(): gender must be one of {list(GENDERS)}, got {gender!r}")
        g = gender.upper()
        names = [f"SMPLX_{g}.npz", f"SMPLX_{g}.pkl", f"SMPLX_{g}_2020.npz"]
        subdir = "smplx"
    else:
        if side not in SIDES:
            raise ValueError(f"find_model_file(): side must be one of {list(SIDES)}, got {side!r}")
        names = [f"MANO_{side.upper()}.pkl"]
        subdir = "mano"
    tried = [base / n for n in names] + [base / subdir / n for n in names]
    for p in tried:
        if p.is_file():
            return p
    hint = "model_dir=" if model_dir is not None else "model_dir= (or $HAVEFUN_MODEL_DIR)"
    raise ModelFileError(
        f"no {'SMPL-X' if backend == 'smplx' else 'MANO'} model file found; tried {', '.join(str(p) for p in tried)}. "
        f"Put the licensed file there or pass {hint} pointing at your folder (docs/BODY_MODELS.md)"
    )


def _as_parents(src: str, kintree: np.ndarray, expected: Sequence[int], names: Sequence[str]) -> list[int]:
    check_shape(src, "kintree_table", kintree, (2, len(expected)), "kinematic tree [2, J]")
    kin = kintree.astype(np.int64)
    if not np.array_equal(kin[1], np.arange(len(expected))):
        raise ModelFileError(f"{src}: key 'kintree_table' row 1 must list the joints 0..{len(expected) - 1} in order, got {kin[1].tolist()}")
    parents = kin[0].tolist()
    parents[0] = -1  # stored as -1 or as 2**32 - 1
    for j, (p, e) in enumerate(zip(parents, expected)):
        if j and p != e:
            raise ModelFileError(
                f"{src}: key 'kintree_table' gives joint {j} ({names[j]}) the parent {p}, the standard tree has "
                f"{e} ({names[e]}); only the standard kinematic tree is supported"
            )
    return parents


def _read_arrays(src: Path, n_joints: int, names: Sequence[str], parents_expected: Sequence[int]) -> dict:
    """Read and check the common SMPL-family keys; returns float64 / int64 numpy arrays."""
    keys = ["v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table"]
    opt = ["vt", "ft", "hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr", "hands_components", "hands_mean"]
    raw = read_model_file(src, keys, opt)
    s = str(src)
    v = raw["v_template"].astype(np.float64)
    check_shape(s, "v_template", v, (None, 3), "template vertices [V, 3]")
    V = v.shape[0]
    f = raw["f"]
    check_shape(s, "f", f, (None, 3), "triangles [F, 3]")
    if not np.issubdtype(f.dtype, np.integer) and not np.all(np.mod(f, 1) == 0):
        raise ModelFileError(f"{s}: key 'f' (triangles) must hold integer vertex indices, got {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= V):
        raise ModelFileError(f"{s}: key 'f' indexes vertices {f.min()}..{f.max()}, but v_template has {V}")
    sd = raw["shapedirs"].astype(np.float64)
    if sd.ndim == 2:
        sd = sd[:, :, None]
    check_shape(s, "shapedirs", sd, (V, 3, None), "shape blendshapes [V, 3, S]")
    P = 9 * (n_joints - 1)
    pd = raw["posedirs"].astype(np.float64)
    if pd.shape == (V, 3, P):
        pd = pd.reshape(V * 3, P).T
    elif pd.shape != (P, V * 3):
        raise ModelFileError(
            f"{s}: key 'posedirs' (pose correctives) has shape {tuple(pd.shape)}, expected ({V}, 3, {P}) or ({P}, {3 * V}) "
            f"(9 entries of (R - I) for each of the {n_joints - 1} non-root joints)"
        )
    jr = raw["J_regressor"].astype(np.float64)
    check_shape(s, "J_regressor", jr, (n_joints, V), f"joint regressor [J={n_joints}, V]")
    w = raw["weights"].astype(np.float64)
    check_shape(s, "weights", w, (V, n_joints), f"skinning weights [V, J={n_joints}]")
    if not np.isfinite(w).all() or (w < -1e-6).any():
        raise ModelFileError(f"{s}: key 'weights' (skinning weights) must be finite and non-negative")
    sums = w.sum(1)
    if (sums <= 1e-8).any():
        bad = int(np.flatnonzero(sums <= 1e-8)[0])
        raise ModelFileError(f"{s}: key 'weights' gives vertex {bad} no skinning weight (its row sums to {sums[bad]:g})")
    w = np.clip(w, 0.0, None) / sums[:, None]
    for k, arr in (("v_template", v), ("shapedirs", sd), ("posedirs", pd), ("J_regressor", jr)):
        if not np.isfinite(arr).all():
            raise ModelFileError(f"{s}: key {k!r} contains NaN or Inf values")
    parents = _as_parents(s, raw["kintree_table"], parents_expected, names)
    out = dict(v_template=v, faces=f, shapedirs=sd, posedirs=pd, J_regressor=jr, weights=w, parents=parents)
    if ("vt" in raw) != ("ft" in raw):
        raise ModelFileError(f"{s}: has {'vt' if 'vt' in raw else 'ft'} but not {'ft' if 'vt' in raw else 'vt'}; texture coordinates need both")
    if "vt" in raw:
        vt = raw["vt"].astype(np.float64)
        check_shape(s, "vt", vt, (None, 2), "texture coordinates [T, 2]")
        ft = raw["ft"].astype(np.int64)
        check_shape(s, "ft", ft, (f.shape[0], 3), f"texture triangles [F={f.shape[0]}, 3]")
        if ft.size and (ft.min() < 0 or ft.max() >= vt.shape[0]):
            raise ModelFileError(f"{s}: key 'ft' indexes texture coordinates {ft.min()}..{ft.max()}, but vt has {vt.shape[0]}")
        out["uv"], out["face_uv"] = vt, ft
    for k in opt[2:]:
        if k in raw:
            arr = raw[k].astype(np.float64)
            check_shape(s, k, arr, (None, 45) if "components" in k else (45,), "hand pose PCA" if "components" in k else "mean hand pose [45]")
            out[k] = arr
    return out


def _xatlas_uv(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """UVs for a mesh that ships none (MANO): an xatlas atlas of the template (deterministic)."""
    import xatlas

    _, indices, uvs = xatlas.parametrize(verts.astype(np.float32), faces.astype(np.uint32))
    return uvs.astype(np.float64), indices.astype(np.int64)


# -------------------------------------------------------------------------------------- model
class _SMPLFamily(ParametricModel):
    """Shared SMPL-family machinery: blendshapes, regressed joints, pose correctives, frame."""

    def __init__(self, arrays: dict, *, kind: str, names: Sequence[str], num_betas: int, shape_start: int, shape_avail: int,
                 expr_start: int, num_expression: int, frame_rotation: np.ndarray, frame_translation: np.ndarray,
                 canonical_pose: torch.Tensor, aliases: dict, model_id: str, spec: dict, pose_correctives: bool, source: str) -> None:
        if num_betas < 1 or num_betas > shape_avail:
            raise ModelFileError(
                f"{source}: num_betas={num_betas} but the file has {shape_avail} shape components (shapedirs[:, :, "
                f"{shape_start}:{shape_start + shape_avail}]); choose 1..{shape_avail}"
            )
        sd = arrays["shapedirs"]
        q = np.asarray(frame_rotation, dtype=np.float64)
        t = np.asarray(frame_translation, dtype=np.float64)
        v_native = arrays["v_template"]
        jr = arrays["J_regressor"]
        betas_dirs = sd[:, :, shape_start:shape_start + num_betas]  # [V, 3, S]
        expr_dirs = sd[:, :, expr_start:expr_start + num_expression]  # [V, 3, K]
        j_native = jr @ v_native  # [J, 3]
        j_dirs = np.einsum("jv,vdk->jdk", jr, betas_dirs)  # [J, 3, S]

        def pts(x):
            return x @ q.T + t

        def vecs(x):  # [..., 3, K] direction fields
            return np.einsum("ed,...dk->...ek", q, x)

        f32 = torch.float32
        uv, face_uv = arrays.get("uv"), arrays.get("face_uv")
        uv_source = "file"
        if uv is None:
            uv, face_uv = _xatlas_uv(pts(v_native), arrays["faces"])
            uv_source = "xatlas"
        n_verts = v_native.shape[0]
        super().__init__(
            kind=kind,
            joint_names=names,
            parents=arrays["parents"],
            faces=torch.from_numpy(arrays["faces"]),
            uv=torch.from_numpy(uv).to(f32),
            face_uv=torch.from_numpy(face_uv),
            skin_weights=torch.from_numpy(arrays["weights"]).to(f32),
            expr_dirs=torch.from_numpy(vecs(expr_dirs)).to(f32),
            shape_names=[f"beta{i}" for i in range(num_betas)],
            shape_default=torch.zeros(num_betas),
            shape_range=SHAPE_RANGE,
            expression_names=[f"expression{i}" for i in range(num_expression)],
            canonical_pose=canonical_pose,
            model_id=model_id,
            bone_aliases=aliases,
            shape_scale=SHAPE_SCALE,
            shape_description=f"{model_id} betas, PCA coefficients in standard deviations",
            spec=spec,
        )
        self.source = source
        self.uv_source = uv_source  # "file" (vt / ft) or "xatlas" (generated: MANO ships no UVs)
        self.pose_correctives = bool(pose_correctives)
        self.register_buffer("template_vertices", torch.from_numpy(pts(v_native)).to(f32).contiguous())
        self.register_buffer("shape_dirs", torch.from_numpy(vecs(betas_dirs)).to(f32).permute(2, 0, 1).reshape(num_betas, -1).contiguous())
        self.register_buffer("template_joints", torch.from_numpy(pts(j_native)).to(f32).contiguous())
        self.register_buffer("joint_shape_dirs", torch.from_numpy(vecs(j_dirs)).to(f32).permute(2, 0, 1).reshape(num_betas, -1).contiguous())
        self.register_buffer("J_regressor", torch.from_numpy(jr).to(f32).contiguous())
        pd = arrays["posedirs"].reshape(-1, n_verts, 3) @ q.T  # output side in our frame
        self.register_buffer("pose_dirs", torch.from_numpy(pd.reshape(pd.shape[0], -1)).to(f32).contiguous())
        self.register_buffer("frame_rotation", torch.from_numpy(q).to(f32))
        self.register_buffer("frame_translation", torch.from_numpy(t).to(f32))
        self._identity_frame = bool(np.allclose(q, np.eye(3)) and np.allclose(t, 0.0))

    # ------------------------------------------------------------------ geometry
    def _rest_geometry(self, shape, expression):
        bsz = shape.shape[0]
        verts = self.template_vertices + (shape @ self.shape_dirs).reshape(bsz, -1, 3)
        joints = self.template_joints + (shape @ self.joint_shape_dirs).reshape(bsz, -1, 3)
        if expression is not None and expression.shape[0] > bsz:
            verts = verts.expand(expression.shape[0], -1, -1)
            joints = joints.expand(expression.shape[0], -1, -1)
        return self._apply_expression(verts, expression), joints

    def _pose_offsets(self, pose_bj3):
        if not self.pose_correctives:
            return None
        rot = axis_angle_to_matrix(pose_bj3[:, 1:])  # [B, J-1, 3, 3], our frame
        if not self._identity_frame:
            q = self.frame_rotation.to(rot.dtype)
            rot = q.T @ rot @ q  # the native frame the correctives were learnt in
        eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
        feat = (rot - eye).reshape(rot.shape[0], -1)
        return (feat @ self.pose_dirs.to(rot.dtype)).reshape(rot.shape[0], -1, 3)

    # ------------------------------------------------------------------ native parameters
    def _hand_pose(self, given, bsz: int, side_key: str, hand_pca: bool, flat_hand_mean: bool, fn: str, name: str) -> torch.Tensor:
        """[B, 15, 3] native axis-angle of one hand from ``given`` ([B, 45], [B, 15, 3], PCA [B, n] with
        ``hand_pca``, or None: zeros, never read as PCA); ``name`` is how a wrong shape's message calls it."""
        if given is None:
            pose = torch.zeros(bsz, 45, dtype=self.dtype, device=self.device)
            hand_pca = False
        else:
            pose = torch.as_tensor(given, dtype=self.dtype, device=self.device)
            pose = pose.reshape(pose.shape[0], -1).expand(bsz, -1)
            if not hand_pca and pose.shape[1] != 45:
                raise ValueError(f"{fn}: {name} must be [B, 45] or [B, 15, 3] (or PCA with hand_pca=True), got {tuple(pose.shape)}")
        if hand_pca:
            comps = getattr(self, f"_hands_components{side_key}", None)
            if comps is None:
                raise ValueError(f"{fn}: hand_pca=True but the model file has no hands_components{side_key}")
            if pose.shape[-1] > comps.shape[0]:
                raise ValueError(f"{fn}: {pose.shape[-1]} hand PCA coefficients but the file has {comps.shape[0]} components")
            pose = pose @ comps[: pose.shape[-1]].to(pose.dtype)
        pose = pose.reshape(pose.shape[0], 15, 3)
        if not flat_hand_mean:
            mean = getattr(self, f"_hands_mean{side_key}", None)
            if mean is None:
                raise ValueError(f"{fn}: flat_hand_mean=False adds the file's hands_mean{side_key}, which this file lacks; pass flat_hand_mean=True")
            pose = pose + mean.to(pose.dtype).reshape(1, 15, 3)
        return pose

    def _register_hand_pca(self, arrays: dict, suffixes: Sequence[tuple[str, str]]) -> None:
        for file_sfx, key in suffixes:
            for name in ("components", "mean"):
                arr = arrays.get(f"hands_{name}{file_sfx}")
                if arr is not None:
                    self.register_buffer(f"_hands_{name}{key}", torch.from_numpy(arr).float(), persistent=False)

    def _as_batch(self, fn: str, name: str, value, size: int, bsz: int) -> torch.Tensor:
        if value is None:
            return torch.zeros(bsz, size, dtype=self.dtype, device=self.device)
        t = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        t = t.reshape(t.shape[0], -1) if t.ndim >= 2 else t.reshape(1, -1)
        if t.shape[1] != size:
            raise ValueError(f"{fn}: {name} must have {size} values per batch element, got shape {tuple(torch.as_tensor(value).shape)}")
        if t.shape[0] not in (1, bsz):
            raise ValueError(f"{fn}: {name} has batch {t.shape[0]}, the other parameters {bsz}")
        return t.expand(bsz, -1)

    @staticmethod
    def _batch_of(*values) -> int:
        b = 1
        for v in values:
            if v is not None:
                t = torch.as_tensor(v)
                if t.ndim >= 2:
                    b = max(b, int(t.shape[0]))
        return b


class SMPLXModel(_SMPLFamily):
    """SMPL-X body (10,475 vertices, 55 joints) from ``SMPLX_<GENDER>.npz`` / ``.pkl``; see :mod:`havefun.body.smpl_model`.

    Shape: ``num_betas`` betas (default 10, up to 300 with the 2020 files), range [-10, 10];
    expression: ``num_expression`` PCA coefficients (default 10, up to 100). Pose: the 55 joints of
    :data:`SMPLX_JOINT_NAMES` (``pose[:, 0]`` = ``global_orient``, 1..21 the body, 22 jaw, 23/24 eyes,
    25..39 left hand, 40..54 right hand); :meth:`pose_from_params` assembles it from ``smplx``-style
    parameters (hand PCA and ``hands_mean`` included).
    """

    backend = "smplx"

    def __init__(self, path: os.PathLike, gender: str = "neutral", num_betas: int = 10, num_expression: int = 10,
                 pose_correctives: bool = True) -> None:
        path = Path(path)
        if gender not in GENDERS:
            raise ValueError(f"SMPLXModel(): gender must be one of {list(GENDERS)}, got {gender!r}")
        arrays = _read_arrays(path, 55, SMPLX_JOINT_NAMES, SMPLX_PARENTS)
        total = arrays["shapedirs"].shape[2]
        if total >= 400:
            shape_avail, expr_start, expr_avail = 300, 300, min(100, total - 300)
        else:  # the original release: 10 shape + 10 expression components
            shape_avail, expr_start, expr_avail = min(10, total), 10, max(0, min(10, total - 10))
        if num_expression < 0 or num_expression > expr_avail:
            raise ModelFileError(
                f"{path}: num_expression={num_expression} but the file has {expr_avail} expression components "
                f"(shapedirs[:, :, {expr_start}:{expr_start + expr_avail}]); choose 0..{expr_avail}"
            )
        canon = torch.zeros(55, 3)
        canon[SMPLX_JOINT_NAMES.index("left_shoulder"), 2] = -math.pi / 4
        canon[SMPLX_JOINT_NAMES.index("right_shoulder"), 2] = math.pi / 4
        canon[SMPLX_JOINT_NAMES.index("left_hip"), 2] = 0.05
        canon[SMPLX_JOINT_NAMES.index("right_hip"), 2] = -0.05
        spec = {"backend": "smplx", "kind": "body", "model_dir": str(path.resolve()), "gender": gender, "num_betas": int(num_betas),
                "num_expression": int(num_expression), "pose_correctives": bool(pose_correctives)}
        super().__init__(arrays, kind="body", names=SMPLX_JOINT_NAMES, num_betas=int(num_betas), shape_start=0, shape_avail=shape_avail,
                         expr_start=expr_start, num_expression=int(num_expression), frame_rotation=np.eye(3), frame_translation=np.zeros(3),
                         canonical_pose=canon, aliases=_smplx_aliases(), model_id=f"smplx-{gender}", spec=spec,
                         pose_correctives=pose_correctives, source=str(path))
        self.gender = gender
        self._register_hand_pca(arrays, (("l", "l"), ("r", "r")))

    def pose_from_params(self, global_orient=None, body_pose=None, jaw_pose=None, leye_pose=None, reye_pose=None,
                         left_hand_pose=None, right_hand_pose=None, transl=None, *, hand_pca: bool = False,
                         flat_hand_mean: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pose [B, 55, 3], transl [B, 3])`` from ``smplx.SMPLX``-style parameters (same vertices).

        Args:
            global_orient: [B, 3]; body_pose: [B, 63] or [B, 21, 3]; jaw_pose, leye_pose, reye_pose:
                [B, 3]; left_hand_pose, right_hand_pose: [B, 45] / [B, 15, 3], or [B, n] PCA
                coefficients with ``hand_pca=True``; transl: [B, 3]. None = zeros.
            flat_hand_mean: as in ``smplx`` (default False: the file's ``hands_mean{l,r}`` is added to
                both hand poses, PCA or not).
        """
        fn = "SMPLXModel.pose_from_params()"
        hands = [left_hand_pose, right_hand_pose]
        bsz = self._batch_of(global_orient, body_pose, jaw_pose, leye_pose, reye_pose, *hands, transl)
        parts = [self._as_batch(fn, "global_orient", global_orient, 3, bsz), self._as_batch(fn, "body_pose", body_pose, 63, bsz)]
        for name, v in (("jaw_pose", jaw_pose), ("leye_pose", leye_pose), ("reye_pose", reye_pose)):
            parts.append(self._as_batch(fn, name, v, 3, bsz))
        pose = torch.cat(parts, 1).reshape(bsz, 25, 3)
        for key, given in (("l", left_hand_pose), ("r", right_hand_pose)):
            pose = torch.cat([pose, self._hand_pose(given, bsz, key, hand_pca, flat_hand_mean, fn, "a hand pose")], 1)
        return pose, self._as_batch(fn, "transl", transl, 3, bsz)


class MANOModel(_SMPLFamily):
    """MANO hand (778 vertices, 16 joints) from ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``, in the wrist frame.

    Shape: ``num_betas`` (≤ 10) betas; no expressions. Pose: the 16 joints of :data:`MANO_JOINT_NAMES`
    (``wrist``, then index, middle, pinky, ring, thumb, 3 each) in our wrist frame;
    :meth:`pose_from_params` converts native MANO parameters. MANO ships no UVs: ``uv`` / ``face_uv``
    are an xatlas atlas of the template (deterministic).
    """

    backend = "mano"

    def __init__(self, path: os.PathLike, side: str = "right", num_betas: int = 10, pose_correctives: bool = True) -> None:
        path = Path(path)
        if side not in SIDES:
            raise ValueError(f"MANOModel(): side must be one of {list(SIDES)}, got {side!r}")
        arrays = _read_arrays(path, 16, MANO_JOINT_NAMES, MANO_PARENTS)
        q, t = self._wrist_frame(arrays, side, str(path))
        spec = {"backend": "mano", "kind": "hand", "model_dir": str(path.resolve()), "side": side, "num_betas": int(num_betas),
                "pose_correctives": bool(pose_correctives)}
        super().__init__(arrays, kind="hand", names=MANO_JOINT_NAMES, num_betas=int(num_betas), shape_start=0,
                         shape_avail=arrays["shapedirs"].shape[2], expr_start=0, num_expression=0, frame_rotation=q, frame_translation=t,
                         canonical_pose=torch.zeros(16, 3), aliases=_mano_aliases(side), model_id=f"mano-{side}", spec=spec,
                         pose_correctives=pose_correctives, source=str(path))
        self.side = side
        self._register_hand_pca(arrays, (("", ""),))

    @staticmethod
    def _wrist_frame(arrays: dict, side: str, src: str) -> tuple[np.ndarray, np.ndarray]:
        """Rotation Q and translation t (native -> ours) of the wrist frame of the mean shape."""
        j = arrays["J_regressor"] @ arrays["v_template"]
        idx = {n: i for i, n in enumerate(MANO_JOINT_NAMES)}
        origin = j[idx["wrist"]]
        y = j[idx["middle1"]] - origin
        across = j[idx["index1"]] - j[idx["pinky1"]]  # towards the thumb side
        z = np.cross(across, y) if side == "right" else np.cross(y, across)
        if np.linalg.norm(y) < 1e-6 or np.linalg.norm(z) < 1e-9:
            raise ModelFileError(f"{src}: cannot build the wrist frame: the wrist, middle1, index1 and pinky1 joints are degenerate")
        y, z = y / np.linalg.norm(y), z / np.linalg.norm(z)
        z = z - y * (z @ y)
        z = z / np.linalg.norm(z)
        x = np.cross(y, z)
        q = np.stack([x, y, z], 0)  # rows: our axes in native coordinates
        return q, -q @ origin

    def pose_from_params(self, global_orient=None, hand_pose=None, transl=None, shape=None, *, hand_pca: bool = False,
                         flat_hand_mean: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pose [B, 16, 3], transl [B, 3])`` that reproduce the native-frame vertices of ``smplx.MANO``.

        With ``global_orient`` ``R_m`` (native axis-angle [B, 3]), ``hand_pose`` ([B, 45], [B, 15, 3] or
        PCA [B, n] with ``hand_pca``; ``flat_hand_mean`` as in ``smplx``) and ``transl`` ``t_m``, our
        root rotation is ``R_m Qᵀ`` (``Q`` = :attr:`frame_rotation`), the fingers ``Q D Qᵀ``, and the
        translation ``t_m + h_m − Q h_m − t`` (``h_m`` the native wrist joint of ``shape``), so
        ``forward(pose, shape, transl=transl).vertices`` equals the native MANO vertices.
        """
        fn = "MANOModel.pose_from_params()"
        bsz = self._batch_of(global_orient, hand_pose, transl)
        go = self._as_batch(fn, "global_orient", global_orient, 3, bsz)
        fingers = self._hand_pose(hand_pose, bsz, "", hand_pca, flat_hand_mean, fn, "hand_pose")  # native [B, 15, 3]
        q = self.frame_rotation.to(self.dtype)
        root = axis_angle_to_matrix(go) @ q.T
        pose = torch.cat([_matrix_to_axis_angle(root)[:, None], fingers @ q.T], 1)
        tm = self._as_batch(fn, "transl", transl, 3, bsz)
        h_o = self.rest_joints(shape)[:, 0].expand(bsz, -1)  # our frame
        h_m = (h_o - self.frame_translation.to(self.dtype)) @ q  # native
        return pose, tm + h_m - h_o


def _matrix_to_axis_angle(rot: torch.Tensor) -> torch.Tensor:
    """Axis-angle [..., 3] of rotation matrices [..., 3, 3] (via roma, robust near 0 and π)."""
    import roma

    return roma.rotmat_to_rotvec(rot)


# -------------------------------------------------------------------------------------- loaders
def load_smplx(model_dir: Optional[os.PathLike] = None, gender: str = "neutral", num_betas: int = 10, num_expression: int = 10,
               pose_correctives: bool = True) -> SMPLXModel:
    """The SMPL-X model of ``gender`` from ``model_dir`` (a folder or the file; see :func:`find_model_file`)."""
    return SMPLXModel(find_model_file("smplx", model_dir, gender=gender), gender, num_betas, num_expression, pose_correctives)


def load_mano(model_dir: Optional[os.PathLike] = None, side: str = "right", num_betas: int = 10, pose_correctives: bool = True) -> MANOModel:
    """The MANO hand of ``side`` from ``model_dir`` (a folder or the file; see :func:`find_model_file`)."""
    return MANOModel(find_model_file("mano", model_dir, side=side), side, num_betas, pose_correctives)
