"""Tests of the SMPL-X and MANO backends (havefun.body.smpl_model, smpl_files) on synthetic model files
written in the exact formats of the licensed ones (``synthetic_model_dir``, tests/conftest.py).

The reference for the forward pass is an independent float64 numpy implementation of the SMPL-family
formula (as the ``smplx`` package computes it) from the raw arrays the files were written from.
"""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from havefun.body import MANOModel, ModelFileError, ParametricModel, SMPLXModel, canonical_to_pose, linear_blend_skinning, load_model
from havefun.body import _synthetic_smpl as syn
from havefun.body.smpl_files import read_model_file
from havefun.body.smpl_model import MANO_JOINT_NAMES, MANO_PARENTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS, find_model_file

ROOT = Path(__file__).resolve().parents[2]
CASES = {  # name: (load_model kwargs, raw arrays of the file)
    "smplx-2020-npz": (dict(kind="body", backend="smplx"), lambda: syn._smplx_arrays("2020", 0)),
    "smplx-v1-pkl": (dict(kind="body", backend="smplx", gender="male"), lambda: syn._smplx_arrays("v1", 1)),
    "mano-right": (dict(kind="hand", backend="mano"), lambda: syn._mano_arrays(2, "right")),
    "mano-left": (dict(kind="hand", backend="mano", side="left"), lambda: syn._mano_arrays(3, "left")),
}


@pytest.fixture(scope="module")
def models(synthetic_model_dir):
    out = {}
    for name, (kw, _) in CASES.items():
        kw = dict(kw)
        out[name] = load_model(kw.pop("kind"), model_dir=synthetic_model_dir, **kw)
    return out


@pytest.fixture(scope="module")
def models64(models):
    import copy

    return {k: copy.deepcopy(m).double() for k, m in models.items()}


def _rodrigues(v):
    th = np.linalg.norm(v)
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def smpl_reference(a: dict, pose, betas, transl):
    """The SMPL-family forward (smplx's ``lbs``) in float64 numpy, native frame, zero expression."""
    v_t, sd, jr, w = a["v_template"], a["shapedirs"], a["J_regressor"], a["weights"]
    V = v_t.shape[0]
    parents = list(a["kintree_table"][0])
    parents[0] = -1
    pd = a["posedirs"]
    pd = pd.reshape(V * 3, -1).T if pd.ndim == 3 else pd
    v_shaped = v_t + sd[:, :, : len(betas)] @ betas
    J = jr @ v_shaped
    R = np.stack([_rodrigues(p) for p in pose])
    feat = (R[1:] - np.eye(3)).reshape(-1)
    v_posed = v_shaped + (feat @ pd).reshape(V, 3)
    G = np.zeros((len(parents), 4, 4))
    for j, p in enumerate(parents):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = J[j] - (J[p] if p >= 0 else 0.0)
        G[j] = local if p < 0 else G[p] @ local
    A = G.copy()
    A[:, :3, 3] -= np.einsum("jab,jb->ja", G[:, :3, :3], J)
    T = np.einsum("vj,jab->vab", w / w.sum(1, keepdims=True), A)
    return np.einsum("vab,vb->va", T[:, :3, :3], v_posed) + T[:, :3, 3] + transl, J


# ------------------------------------------------------------------------------------ the files
def test_synthetic_files_have_the_real_layout(synthetic_model_dir):
    z = np.load(synthetic_model_dir / "SMPLX_NEUTRAL.npz", allow_pickle=False)
    V = z["v_template"].shape[0]
    assert 200 <= V <= 1000  # a few hundred vertices
    assert z["shapedirs"].shape == (V, 3, 400) and z["posedirs"].shape == (V, 3, 486)
    assert z["J_regressor"].shape == (55, V) and z["weights"].shape == (V, 55) and z["kintree_table"].shape == (2, 55)
    assert z["vt"].shape[1] == 2 and z["ft"].shape == z["f"].shape and z["hands_componentsl"].shape == (45, 45)
    assert "joint2num" in z.files  # a pickled entry, as in the real file: never decoded
    raw = (synthetic_model_dir / "MANO_RIGHT.pkl").read_bytes()
    assert raw[:2] == b"\x80\x02"  # protocol 2, as Python 2 wrote it
    for ref in (b"cchumpy.ch\nCh\n", b"cscipy.sparse.csc\ncsc_matrix\n", b"cnumpy.core.multiarray\n_reconstruct\n", b"c__builtin__\nset\n"):
        assert ref in raw, ref
    assert "chumpy" not in sys.modules  # the writer's stand-in module is gone again


def test_loading_needs_neither_smplx_nor_chumpy_nor_scipy(synthetic_model_dir):
    code = (
        "import sys\n"
        "for m in ('chumpy', 'smplx', 'scipy'): sys.modules[m] = None  # any import of them fails\n"
        "from havefun.body import load_model\n"
        f"b = load_model('body', backend='smplx', model_dir={str(synthetic_model_dir)!r}, gender='male')\n"
        f"h = load_model('hand', backend='mano', model_dir={str(synthetic_model_dir)!r})\n"
        "print(b.num_joints, h.num_joints)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["55", "16"]


@pytest.mark.parametrize("name", ["smplx-v1-pkl", "mano-right"])
def test_pickles_read_back_the_written_arrays(synthetic_model_dir, name):
    path = synthetic_model_dir / ("SMPLX_MALE.pkl" if name.startswith("smplx") else "MANO_RIGHT.pkl")
    ref = CASES[name][1]()
    keys = ["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f"]
    got = read_model_file(path, keys)
    for k in keys:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)  # chumpy values and sparse matrices included


# ------------------------------------------------------------------------------------ structure
@pytest.mark.parametrize("name", list(CASES))
def test_sizes_names_tree(models, name):
    m = models[name]
    ref = CASES[name][1]()
    V = ref["v_template"].shape[0]
    assert isinstance(m, ParametricModel) and m.num_verts == V and m.faces.shape == ref["f"].shape
    if name.startswith("smplx"):
        assert isinstance(m, SMPLXModel) and m.kind == "body" and m.backend == "smplx"
        assert m.joint_names == SMPLX_JOINT_NAMES and m.parents.tolist() == SMPLX_PARENTS
        assert (m.num_shape, m.num_expr) == (10, 10) and m.uv_source == "file"
        assert m.model_id == ("smplx-neutral" if "2020" in name else "smplx-male")
    else:
        assert isinstance(m, MANOModel) and m.kind == "hand" and m.num_expr == 0 and m.expr_dirs.shape == (V, 3, 0)
        assert m.joint_names == MANO_JOINT_NAMES and m.parents.tolist() == MANO_PARENTS
        assert m.uv_source == "xatlas" and m.face_uv.shape == m.faces.shape  # MANO ships no UVs
    assert 0 <= float(m.uv.min()) and float(m.uv.max()) <= 1 and int(m.face_uv.max()) < m.uv.shape[0]
    assert m.skin_weights.dtype == torch.float32 and m.shape_range == (-10.0, 10.0)


@pytest.mark.parametrize("name", list(CASES))
def test_weights_are_a_partition_of_unity_and_faces_outward(models, name):
    m = models[name]
    w = m.skin_weights
    assert float(w.min()) >= 0
    torch.testing.assert_close(w.sum(1), torch.ones(m.num_verts), atol=1e-6, rtol=0)
    v, f = m.template_vertices.double(), m.faces
    vol = (v[f[:, 0]] * torch.linalg.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert float(vol) > 0  # outward (right-hand rule), also after MANO's frame change


@pytest.mark.parametrize("name", list(CASES))
def test_rest_pose_returns_the_template(models, name):
    m = models[name]
    out = m(torch.zeros(1, m.num_joints, 3))
    torch.testing.assert_close(out.vertices[0], m.template_vertices, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.rest_vertices[0], m.template_vertices)
    torch.testing.assert_close(out.bone_transforms, torch.eye(4).expand(1, m.num_joints, 4, 4), atol=1e-6, rtol=0)
    # the joints are the regressor applied to the template (in the model's frame)
    ref = CASES[name][1]()
    j_native = torch.from_numpy(ref["J_regressor"] @ ref["v_template"]).float()
    q, t = m.frame_rotation, m.frame_translation
    torch.testing.assert_close(out.joints[0], j_native @ q.T + t, atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", list(CASES))
def test_matches_the_smpl_formula(models64, name):
    """Random pose, betas, translation (and PCA hand poses): our vertices equal the reference SMPL
    formula in the file's native frame (for MANO through pose_from_params)."""
    m = models64[name]
    ref = CASES[name][1]()
    g = torch.Generator().manual_seed(1)
    betas = 0.8 * torch.randn(m.num_shape, generator=g, dtype=torch.float64)
    transl = 0.1 * torch.randn(3, generator=g, dtype=torch.float64)
    if name.startswith("smplx"):
        body = 0.3 * torch.randn(1, 21, 3, generator=g, dtype=torch.float64)
        go, jaw, eyes = (0.4 * torch.randn(1, 3, generator=g, dtype=torch.float64) for _ in range(3))
        pca = 0.8 * torch.randn(2, 6, generator=g, dtype=torch.float64)
        pose, tr = m.pose_from_params(go, body, jaw, eyes, -eyes, pca[:1], pca[1:], transl[None], hand_pca=True)
        hands = [pca[i].numpy() @ ref[f"hands_components{s}"][:6] + ref[f"hands_mean{s}"] for i, s in enumerate("lr")]
        native = np.concatenate([go.numpy(), body.numpy().reshape(1, -1), jaw.numpy(), eyes.numpy(), -eyes.numpy(), hands[0][None], hands[1][None]], 1)
    else:
        go = 0.6 * torch.randn(1, 3, generator=g, dtype=torch.float64)
        hp = 0.3 * torch.randn(1, 45, generator=g, dtype=torch.float64)
        pose, tr = m.pose_from_params(go, hp, transl[None], betas[None])
        native = np.concatenate([go.numpy(), hp.numpy() + ref["hands_mean"][None]], 1)  # flat_hand_mean=False
    assert pose.shape == (1, m.num_joints, 3)
    out = m(pose, betas, transl=tr)
    want, _ = smpl_reference(ref, native.reshape(-1, 3), betas.numpy(), transl.numpy())
    np.testing.assert_allclose(out.vertices[0].detach().numpy(), want, atol=1e-6, rtol=0)  # float32 data


def test_smplx_frame_is_the_files(models):
    m = models["smplx-2020-npz"]
    assert torch.equal(m.frame_rotation, torch.eye(3)) and not m.frame_translation.any()
    ref = CASES["smplx-2020-npz"][1]()
    torch.testing.assert_close(m.template_vertices, torch.from_numpy(ref["v_template"]).float())


@pytest.mark.parametrize("name", ["mano-right", "mano-left"])
def test_mano_is_in_the_wrist_frame(models, name):
    m = models[name]
    j = m.rest_joints()[0]
    ix = {n: i for i, n in enumerate(m.joint_names)}
    torch.testing.assert_close(j[ix["wrist"]], torch.zeros(3), atol=1e-6, rtol=0)
    mid = j[ix["middle1"]] / j[ix["middle1"]].norm()
    torch.testing.assert_close(mid, torch.tensor([0.0, 1.0, 0.0]), atol=1e-6, rtol=0)  # fingers along +Y
    thumb_x = float(j[ix["thumb1"], 0])
    assert thumb_x > 0 if name == "mano-right" else thumb_x < 0  # thumb towards +X for the right hand
    assert float(j[ix["index1"], 2]) == pytest.approx(float(j[ix["pinky1"], 2]), abs=1e-6)  # knuckles in the palm plane
    # the synthetic hand was built in (nearly) this frame and moved by a known rigid transform: the
    # recovered frame undoes it up to a small turn in the palm plane (its middle knuckle is 2° off +Y)
    r = m.frame_rotation.double() @ torch.from_numpy(syn.MANO_NATIVE_ROTATION)
    torch.testing.assert_close(r[2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-6, rtol=0)  # palm normal kept
    assert math.degrees(math.acos(float(r[1, 1]))) < 3.0


def test_canonical_poses(models):
    b = models["smplx-2020-npz"]
    verts, faces = b.template()
    torch.testing.assert_close(verts, b(b.canonical_pose()[None]).vertices[0])
    j = b(b.canonical_pose()[None]).joints[0]
    ix = {n: i for i, n in enumerate(b.joint_names)}
    for side, sgn in (("left", 1), ("right", -1)):
        d = j[ix[f"{side}_elbow"]] - j[ix[f"{side}_shoulder"]]
        below = math.degrees(math.atan2(-float(d[1]), sgn * float(d[0])))
        rest = b.rest_joints()[0]
        d0 = rest[ix[f"{side}_elbow"]] - rest[ix[f"{side}_shoulder"]]
        below0 = math.degrees(math.atan2(-float(d0[1]), sgn * float(d0[0])))
        assert below - below0 == pytest.approx(45.0, abs=1e-3)  # arms turned 45° down from the T-pose
    h = models["mano-right"]
    assert not h.canonical_pose().any()  # MANO: the flat template hand
    torch.testing.assert_close(h.template()[0], h.template_vertices, atol=1e-6, rtol=0)


# ------------------------------------------------------------------------------------ behaviour
@pytest.mark.parametrize("name", ["smplx-2020-npz", "mano-right"])
def test_gradients_flow_and_match_finite_differences(models64, name):
    m = models64[name]
    g = torch.Generator().manual_seed(0)
    pose = (0.3 * torch.randn(1, m.num_joints, 3, generator=g, dtype=torch.float64)).requires_grad_()
    shape = (0.5 * torch.randn(1, m.num_shape, generator=g, dtype=torch.float64)).requires_grad_()
    expr = (0.5 * torch.randn(1, m.num_expr, generator=g, dtype=torch.float64)).requires_grad_()
    transl = (0.1 * torch.randn(1, 3, generator=g, dtype=torch.float64)).requires_grad_()
    out = m(pose, shape, expr if m.num_expr else None, transl)
    out.vertices.square().sum().backward()
    for t in (pose, shape, transl) + ((expr,) if m.num_expr else ()):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0

    def f(p, s, tr):
        return m(p, s, transl=tr).vertices[:, ::7]

    assert torch.autograd.gradcheck(f, (pose.detach().requires_grad_(), shape.detach().requires_grad_(), transl.detach().requires_grad_()),
                                    fast_mode=True, atol=1e-6)


def test_pose_correctives_and_expressions(synthetic_model_dir, models):
    m = models["smplx-2020-npz"]
    plain = load_model("body", backend="smplx", model_dir=synthetic_model_dir, pose_correctives=False)
    pose = 0.4 * torch.randn(2, 55, 3, generator=torch.Generator().manual_seed(3))
    a, b = m(pose), plain(pose)
    assert float((a.vertices - b.vertices).abs().max()) > 1e-4  # correctives move the vertices
    # without correctives the vertices are exactly LBS of the rest mesh with the returned transforms
    torch.testing.assert_close(b.vertices, linear_blend_skinning(b.rest_vertices, plain.skin_weights, b.bone_transforms), atol=1e-6, rtol=0)
    torch.testing.assert_close(a.bone_transforms, b.bone_transforms)
    e = torch.zeros(10)
    e[2] = 2.0
    r0, r1 = m.rest_vertices(), m.rest_vertices(expression=e)
    moved = (r1 - r0).norm(dim=-1)[0] > 1e-6
    assert 0 < int(moved.sum()) < m.num_verts  # the face moves, the rest does not (synthetic: head boxes)
    torch.testing.assert_close(m(pose, expression=e).joints, a.joints)  # expressions do not move bones
    # canonical-to-pose skinning of the canonical template (the avatar's path) is close to forward()
    T = canonical_to_pose(plain, pose[:1])
    posed = linear_blend_skinning(plain.template()[0][None], plain.skin_weights, T)
    assert float((posed - b.vertices[:1]).norm(dim=-1).max()) < 0.05


def test_bone_aliases(models):
    b, h = models["smplx-2020-npz"], models["mano-right"]
    ix = b.joint_names.index
    assert b.find_bone("upperarm01.L") == ix("left_shoulder") == b.find_bone("upperarm02.L") == b.find_bone("left_shoulder")
    assert b.find_bone("finger2-3.R") == ix("right_index3") and b.find_bone("finger1-1.L") == ix("left_thumb1")
    assert b.find_bone("neck03") is None and b.find_bone("metacarpal1.L") is None
    ref = b.reference_names()
    assert ref[ix("pelvis")] == "root" and ref[ix("left_elbow")] == "lowerarm01.L" and ref[ix("jaw")] == "jaw"
    assert ref[ix("spine3")] == "spine01" and ref[ix("left_eye_smplhf")] == "eye.L"
    assert h.find_bone("wrist.R") == 0 and h.find_bone("finger5-1.R") == h.joint_names.index("pinky1")
    assert models["mano-left"].find_bone("finger2-1.L") == 1 and models["mano-left"].find_bone("finger2-1.R") is None


def test_builtin_motions_and_samplers_run_on_both(models):
    from havefun.data.benchmark.poses import sample_body_pose, sample_hand_pose
    from havefun.motion import builtin_motion, list_motions

    b, h = models["smplx-2020-npz"], models["mano-right"]
    rng = np.random.default_rng(0)
    for name in list_motions("body"):
        mo = builtin_motion(name, b, fps=5)
        assert mo.joint_names == b.joint_names and torch.isfinite(mo.poses).all()
    for name in list_motions("hand"):
        mo = builtin_motion(name, h, fps=5)
        assert mo.poses.shape[1:] == (16, 3) and float(mo.poses.abs().max()) > 0.1
    p, _ = sample_body_pose(b, rng, archetype="wave")
    assert p.shape == (55, 3)
    hp = sample_hand_pose(h, rng, torch.tensor([0.0, 0.0, 1.0]))
    assert float(hp.abs().max()) > 0.05
    # the motions start from the canonical A-pose: the talk motion's jaw opens on SMPL-X (no named face units)
    talk = builtin_motion("talk", b, fps=10)
    assert float(talk.poses[:, b.joint_names.index("jaw")].norm(dim=-1).max()) > 0.05


def test_bend_is_relative_to_the_canonical_pose(models):
    """A bend composed on SMPL-X's canonical A-pose turns the subtree about the requested world
    axis of the canonical configuration (compose_on_canonical)."""
    from havefun.motion.library import PoseBuilder

    b = models["smplx-2020-npz"]
    pb = PoseBuilder(b)
    axis = np.array([0.0, 0.0, 1.0])
    pb.rotate("lowerarm01.L", axis, 0.7)  # the left elbow
    with torch.no_grad():
        j_c = b(b.canonical_pose()[None]).joints[0].double().numpy()
        j = b(pb.pose()[None]).joints[0].double().numpy()
    ix = b.joint_names.index
    e, w = ix("left_elbow"), ix("left_wrist")
    want = _rodrigues(axis * 0.7) @ (j_c[w] - j_c[e]) + j_c[e]
    np.testing.assert_allclose(j[w], want, atol=1e-5)
    np.testing.assert_allclose(j[ix("right_wrist")], j_c[ix("right_wrist")], atol=1e-6)


# ------------------------------------------------------------------------------------ errors
def _write_npz(path, arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def test_bad_files_give_clear_errors(tmp_path, synthetic_model_dir):
    base = syn._smplx_arrays("v1", 1)
    V = base["v_template"].shape[0]

    def broken(**changes):
        a = {k: v for k, v in base.items() if changes.get(k, 0) is not None}
        a.update({k: v for k, v in changes.items() if v is not None})
        return _write_npz(tmp_path / "SMPLX_NEUTRAL.npz", a)

    cases = [
        (dict(weights=None), r"missing key\(s\) \['weights'\]; the file has \["),
        (dict(posedirs=np.zeros((V, 3, 480))), rf"key 'posedirs' \(pose correctives\) has shape \({V}, 3, 480\), expected \({V}, 3, 486\)"),
        (dict(J_regressor=np.zeros((54, V))), rf"key 'J_regressor' \(joint regressor \[J=55, V\]\) has shape \(54, {V}\), expected \(55, {V}\)"),
        (dict(shapedirs=np.zeros((V + 1, 3, 20))), rf"key 'shapedirs' .* has shape \({V + 1}, 3, 20\), expected \({V}, 3, \*\)"),
        (dict(kintree_table=np.array([[0] + SMPLX_PARENTS[1:5] + [1] + SMPLX_PARENTS[6:], list(range(55))])),
         r"key 'kintree_table' gives joint 5 \(right_knee\) the parent 1, the standard tree has 2 \(right_hip\)"),
        (dict(weights=np.zeros((V, 55))), r"key 'weights' gives vertex 0 no skinning weight"),
        (dict(f=np.full((4, 3), V)), rf"key 'f' indexes vertices {V}\.\.{V}, but v_template has {V}"),
        (dict(ft=None), r"has vt but not ft"),
        (dict(v_template=np.full((V, 3), np.nan)), r"key 'v_template' contains NaN"),
    ]
    for changes, pattern in cases:
        path = broken(**changes)
        with pytest.raises(ModelFileError, match=pattern):
            load_model("body", backend="smplx", model_dir=tmp_path)
        path.unlink()
    with pytest.raises(ModelFileError, match=r"num_betas=11 but the file has 10 shape components"):
        load_model("body", backend="smplx", model_dir=synthetic_model_dir, gender="male", num_betas=11)
    with pytest.raises(ModelFileError, match=r"num_expression=11 but the file has 10 expression components"):
        load_model("body", backend="smplx", model_dir=synthetic_model_dir, gender="male", num_expression=11)
    load_model("body", backend="smplx", model_dir=synthetic_model_dir, num_betas=300, num_expression=100)  # the 2020 layout allows them
    with pytest.raises(ModelFileError, match=r"no SMPL-X model file found; tried .*SMPLX_FEMALE.npz.*smplx/SMPLX_FEMALE.pkl"):
        load_model("body", backend="smplx", model_dir=synthetic_model_dir, gender="female")
    with pytest.raises(ValueError, match=r"the body backend must be one of \['anny', 'smplx'\], got 'mano'"):
        load_model("body", backend="mano")
    with pytest.raises(ValueError, match=r"gender must be one of"):
        find_model_file("smplx", synthetic_model_dir, gender="other")


def test_bad_pickles_give_clear_errors(tmp_path):
    import os

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    p = tmp_path / "MANO_RIGHT.pkl"
    p.write_bytes(pickle.dumps({"v_template": Evil()}, protocol=2))
    with pytest.raises(ModelFileError, match=r"refusing to unpickle (posix|os|nt)\.system"):
        load_model("hand", backend="mano", model_dir=tmp_path)
    p.write_bytes(b"\x80\x02}q\x00(X")  # truncated
    with pytest.raises(ModelFileError, match=r"MANO_RIGHT.pkl: not a readable pickle"):
        load_model("hand", backend="mano", model_dir=tmp_path)
    # a chumpy expression (another chumpy class, no stored value) cannot be evaluated without chumpy
    import types

    mod = types.ModuleType("chumpy.ch_ops")
    add = type("add", (), {"__module__": "chumpy.ch_ops", "__qualname__": "add"})
    mod.add = add
    with syn.stand_in_modules({"chumpy": types.ModuleType("chumpy"), "chumpy.ch_ops": mod}):
        expr = add()
        expr.__dict__.update(a=np.zeros(3), b=np.ones(3))
        p.write_bytes(pickle.dumps({**syn._mano_arrays(2, "right"), "shapedirs": expr}, protocol=2))
    with pytest.raises(ModelFileError, match=r"key 'shapedirs' is a chumpy expression \(chumpy.ch_ops.add\) without a stored value"):
        load_model("hand", backend="mano", model_dir=tmp_path)
    p.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    with pytest.raises(ModelFileError, match=r"expected a pickled dict of arrays, got list"):
        load_model("hand", backend="mano", model_dir=tmp_path)


def test_bad_inputs_name_the_backend(models):
    m = models["smplx-2020-npz"]
    with pytest.raises(ValueError, match=r"pose must be axis-angle \[B, J=55, 3\] \(body model\), got \(1, 104, 3\)"):
        m(torch.zeros(1, 104, 3))
    with pytest.raises(ValueError, match=r"shape values must lie in \[-10.0, 10.0\] \(smplx-neutral betas.*'beta3'.*shape.clamp\(-10, 10\)"):
        m(torch.zeros(1, 55, 3), torch.tensor([0.0, 0, 0, 12.0, 0, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"46 hand PCA coefficients but the file has 45 components"):
        m.pose_from_params(left_hand_pose=torch.zeros(1, 46), hand_pca=True)
    with pytest.raises(ValueError, match=r"body_pose must have 63 values per batch element"):
        m.pose_from_params(body_pose=torch.zeros(1, 60))
