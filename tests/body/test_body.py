"""Tests of havefun.body: the Anny body/hand models behind ParametricModel.

The models load from the cached assets (HAVEFUN_CACHE_DIR, default ~/.cache/havefun); a missing
asset is exported once per session (needs anny; ~1 min per model on a cold ANNY_CACHE_DIR). Tests
marked ``anny`` also build Anny itself (once per kind per session, from ANNY_CACHE_DIR) to compare
against its own forward.
"""

from __future__ import annotations

import math

import pytest
import torch

from havefun.body import (
    AssetError,
    ModelOutput,
    ParametricModel,
    axis_angle_to_matrix,
    canonical_to_pose,
    linear_blend_skinning,
    load_model,
    relative_transforms,
    rigid_inverse,
)
from havefun.body import anny_model as am

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
KINDS = ["body", "hand"]
EXPECTED = {  # verts, faces, joints, shape params, expressions
    "body": (13718, 27420, 104, 6, 52),
    "hand": (1609, 3196, 21, 6, 0),
}


@pytest.fixture(scope="session")
def models():
    return {kind: load_model(kind) for kind in KINDS}


@pytest.fixture(scope="session")
def models64(models):
    return {kind: am.AnnyModel(am.ensure_asset(kind)).double() for kind in KINDS}


_ANNY_CACHE: dict = {}


@pytest.fixture(scope="session")
def anny_reference():
    """Builds an Anny model of a kind on first use (once per session)."""
    pytest.importorskip("anny")

    def get(kind):
        if kind not in _ANNY_CACHE:
            _ANNY_CACHE[kind] = am.build_anny(kind)
        return _ANNY_CACHE[kind]

    return get


def _random_inputs(model, batch, seed=0, scale=0.4, dtype=torch.float32, device="cpu"):
    g = torch.Generator().manual_seed(seed)
    pose = scale * torch.randn(batch, model.num_joints, 3, generator=g, dtype=dtype)
    shape = torch.rand(batch, model.num_shape, generator=g, dtype=dtype)
    expr = torch.rand(batch, model.num_expr, generator=g, dtype=dtype)
    transl = 0.2 * torch.randn(batch, 3, generator=g, dtype=dtype)
    return [t.to(device) for t in (pose, shape, expr, transl)]


def _joint(model, name):
    return model.joint_names.index(name)


# ------------------------------------------------------------------------------------ structure
@pytest.mark.parametrize("kind", KINDS)
def test_sizes_and_dtypes(models, kind):
    m = models[kind]
    n_v, n_f, n_j, n_s, n_k = EXPECTED[kind]
    assert isinstance(m, ParametricModel) and m.kind == kind
    assert (m.num_verts, m.num_joints, m.num_shape, m.num_expr) == (n_v, n_j, n_s, n_k)
    assert m.faces.shape == (n_f, 3) and m.faces.dtype == torch.int64
    assert int(m.faces.min()) == 0 and int(m.faces.max()) == n_v - 1
    assert m.face_uv.shape == (n_f, 3) and m.face_uv.dtype == torch.int64
    assert m.uv.dtype == torch.float32 and m.uv.ndim == 2 and m.uv.shape[1] == 2
    assert int(m.face_uv.max()) == m.uv.shape[0] - 1 and int(m.face_uv.min()) == 0
    assert float(m.uv.min()) >= 0.0 and float(m.uv.max()) <= 1.0
    assert m.skin_weights.shape == (n_v, n_j) and m.skin_weights.dtype == torch.float32
    assert m.expr_dirs.shape == (n_v, 3, n_k) and m.expr_dirs.dtype == torch.float32
    assert m.parents.dtype == torch.int64 and m.parents.shape == (n_j,)
    assert int(m.parents[0]) == -1
    assert all(0 <= int(p) < b for b, p in enumerate(m.parents.tolist()) if b > 0)
    assert len(m.joint_names) == n_j == len(set(m.joint_names))
    assert m.shape_names == ["gender", "age", "muscle", "weight", "height", "proportions"]
    torch.testing.assert_close(m.shape_default, torch.full((6,), 0.5))
    assert len(m.expression_names) == n_k
    if kind == "body":
        assert {"jawOpen", "eyeBlinkLeft", "mouthSmileRight", "tongueOut"} <= set(m.expression_names)
        assert {"upperarm01.L", "lowerarm01.R", "wrist.L", "head", "finger2-3.R"} <= set(m.joint_names)
    else:
        assert m.joint_names[:2] == ["root", "wrist.R"]
    out = m(torch.zeros(2, n_j, 3))
    assert isinstance(out, ModelOutput)
    assert out.vertices.shape == (2, n_v, 3) and out.vertices.dtype == torch.float32
    assert out.bone_transforms.shape == (2, n_j, 4, 4)
    assert out.joints.shape == (2, n_j, 3)
    assert out.rest_vertices.shape == (2, n_v, 3)
    verts, faces = m.template()
    assert verts.shape == (n_v, 3) and faces is m.faces


@pytest.mark.parametrize("kind", KINDS)
def test_skin_weights_are_a_partition_of_unity(models, kind):
    w = models[kind].skin_weights
    assert float(w.min()) >= 0.0
    torch.testing.assert_close(w.sum(1), torch.ones(w.shape[0]), atol=1e-6, rtol=0)
    # every bone but the body's root moves some vertex
    used = (w > 0).any(0)
    assert int(used.sum()) >= w.shape[1] - 1


@pytest.mark.parametrize("kind", KINDS)
def test_faces_are_outward_oriented(models, kind):
    m = models[kind]
    v = m.rest_vertices()[0].double()
    v = v - v.mean(0)
    f = m.faces
    signed_volume = torch.einsum("fi,fi->f", v[f[:, 0]], torch.linalg.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert float(signed_volume) > 0
    if kind == "body":  # a 1.6-1.8 m adult is some 50-90 litres
        assert 0.03 < float(signed_volume) < 0.12


def test_world_frame_follows_conventions(models):
    """+Y up, facing +Z, +X = the body's left (docs/conventions.md)."""
    m = models["body"]
    j = m.rest_joints()[0]
    assert float(j[_joint(m, "head"), 1]) > float(j[_joint(m, "root"), 1]) + 0.4
    assert float(j[_joint(m, "upperarm01.L"), 0]) > 0.1 > -0.1 > float(j[_joint(m, "upperarm01.R"), 0])
    assert float(j[_joint(m, "toe3-1.L"), 2]) > float(j[_joint(m, "foot.L"), 2]) + 0.05
    v = m.rest_vertices()[0]
    height = float(v[:, 1].max() - v[:, 1].min())
    assert 1.4 < height < 2.0


# ------------------------------------------------------------------------------------ forward
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", KINDS)
def test_zero_pose_gives_rest_and_identity(models, kind, device):
    m = models[kind].to(device)
    _, shape, expr, _ = _random_inputs(m, 2, device=device)
    out = m(torch.zeros(2, m.num_joints, 3, device=device), shape, expr)
    eye = torch.eye(4, device=device).expand(2, m.num_joints, 4, 4)
    torch.testing.assert_close(out.bone_transforms, eye, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.vertices, out.rest_vertices, atol=1e-6, rtol=0)
    torch.testing.assert_close(out.rest_vertices, m.rest_vertices(shape, expr))
    torch.testing.assert_close(out.joints, m.rest_joints(shape), atol=1e-6, rtol=0)
    models[kind].to("cpu")


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("kind", KINDS)
def test_vertices_are_lbs_of_returned_transforms(models64, kind, device):
    m = models64[kind].to(device)
    pose, shape, expr, transl = _random_inputs(m, 3, seed=1, dtype=torch.float64, device=device)
    out = m(pose, shape, expr, transl)
    t = out.bone_transforms
    # rigid transforms
    rot = t[..., :3, :3]
    eye3 = torch.eye(3, dtype=torch.float64, device=device).expand_as(rot)
    torch.testing.assert_close(rot @ rot.transpose(-1, -2), eye3, atol=1e-10, rtol=0)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64, device=device).expand_as(t[..., 3, :])
    torch.testing.assert_close(t[..., 3, :], bottom)
    rest_h = torch.cat([out.rest_vertices, torch.ones_like(out.rest_vertices[..., :1])], -1)
    expected = torch.einsum("vj,bjik,bvk->bvi", m.skin_weights, t[..., :3, :], rest_h)
    torch.testing.assert_close(out.vertices, expected, atol=1e-10, rtol=0)
    joints_rest = m.rest_joints(shape)
    expected_j = (t[..., :3, :3] @ joints_rest[..., None])[..., 0] + t[..., :3, 3]
    torch.testing.assert_close(out.joints, expected_j, atol=1e-10, rtol=0)
    # transl is a pure global translation (weights sum to one to float32 precision)
    out0 = m(pose, shape, expr)
    torch.testing.assert_close(out.vertices, out0.vertices + transl[:, None], atol=1e-6, rtol=0)
    models64[kind].to("cpu")


def test_pose_convention_rotates_subtree_about_bone_head_in_world_axes(models64):
    """A single θ_b turns bone b's subtree rigidly about world axis θ_b/|θ_b| through h_b."""
    m = models64["body"]
    b = _joint(m, "lowerarm01.L")
    axis_angle = torch.tensor([0.0, 0.0, 0.9], dtype=torch.float64)
    pose = torch.zeros(1, m.num_joints, 3, dtype=torch.float64)
    pose[0, b] = axis_angle
    out = m(pose)
    h = m.rest_joints()[0]
    rot = axis_angle_to_matrix(axis_angle)
    descendants = {b}
    for c, p in enumerate(m.parents.tolist()):
        if p in descendants:
            descendants.add(c)
    idx = sorted(descendants)
    others = sorted(set(range(m.num_joints)) - descendants)
    torch.testing.assert_close(out.joints[0, idx], (h[idx] - h[b]) @ rot.T + h[b])
    torch.testing.assert_close(out.joints[0, others], h[others])
    # vertices skinned only to bones outside the subtree stay put
    still = m.skin_weights[:, idx].sum(1) == 0
    torch.testing.assert_close(out.vertices[0, still], out.rest_vertices[0, still])
    # the root's rotation is global, about the root bone's head
    pose = torch.zeros(1, m.num_joints, 3, dtype=torch.float64)
    pose[0, 0] = torch.tensor([0.0, 1.2, 0.0], dtype=torch.float64)
    out = m(pose)
    rot = axis_angle_to_matrix(pose[0, 0])
    torch.testing.assert_close(out.vertices[0], (out.rest_vertices[0] - h[0]) @ rot.T + h[0])


def test_batch_broadcasting(models):
    m = models["body"]
    pose, shape, expr, transl = _random_inputs(m, 3, seed=2)
    ref = m(pose, shape[:1].expand(3, -1), expr[:1].expand(3, -1), transl[:1].expand(3, -1)).vertices
    torch.testing.assert_close(m(pose, shape[0], expr[0], transl[0]).vertices, ref)
    torch.testing.assert_close(m(pose, shape[:1], expr[:1], transl[:1]).vertices, ref)
    assert m.rest_vertices(expression=expr).shape == (3, m.num_verts, 3)


def test_shape_and_expression_change_geometry(models):
    m = models["body"]
    default = m.rest_vertices()[0]
    tall = m.rest_vertices(torch.tensor([0.5, 0.5, 0.5, 0.5, 1.0, 0.5]))[0]
    assert float(tall[:, 1].max() - tall[:, 1].min()) > float(default[:, 1].max() - default[:, 1].min()) + 0.05
    jaw = torch.zeros(m.num_expr)
    jaw[m.expression_names.index("jawOpen")] = 1.0
    opened = m.rest_vertices(expression=jaw)[0]
    moved = (opened - default).norm(dim=-1) > 1e-3
    assert int(moved.sum()) > 50
    head = torch.tensor([m.part_names.index(n) for n in m.part_names if n in ("head", "mouth_cavity", "tongue")])
    assert float(torch.isin(m.part_labels[moved], head).float().mean()) > 0.98
    neck = m.rest_joints()[0, _joint(m, "neck01")]
    assert float(default[moved, 1].min()) > float(neck[1])  # the face units move the face only
    assert float((opened - default).norm(dim=-1).max()) > 0.01  # the jaw drops by centimetres


def test_part_labels(models):
    body, hand = models["body"], models["hand"]
    for m in (body, hand):
        assert m.part_labels.shape == (m.num_verts,) and m.face_part_labels.shape == (m.faces.shape[0],)
        assert int(m.part_labels.min()) >= 0 and int(m.part_labels.max()) < len(m.part_names)
    counts = torch.bincount(body.part_labels, minlength=len(body.part_names))
    for name in ("body", "head", "hand.L", "hand.R", "foot.L", "foot.R"):
        assert int(counts[body.part_names.index(name)]) > 100, name
    # left hand vertices are on the body's left (+X)
    left = body.rest_vertices()[0][body.part_labels == body.part_names.index("hand.L")]
    assert float(left[:, 0].min()) > 0.25
    assert float((hand.part_labels == hand.part_names.index("hand.R")).float().mean()) > 0.95


# ------------------------------------------------------------------------------------ canonical pose
def test_body_canonical_pose_is_an_a_pose(models):
    m = models["body"]
    verts, _ = m.template()
    out = m(m.canonical_pose()[None])
    torch.testing.assert_close(verts, out.vertices[0])
    j = out.joints[0]
    for side in "LR":
        shoulder, wrist = j[_joint(m, f"upperarm01.{side}")], j[_joint(m, f"wrist.{side}")]
        hip = j[_joint(m, f"upperleg01.{side}")]
        d = wrist - shoulder
        below = math.degrees(math.atan2(-float(d[1]), math.hypot(float(d[0]), float(d[2]))))
        assert 30.0 < below < 60.0, below  # ~45° down from a T-pose
        assert float(wrist[1]) < float(shoulder[1]) - 0.2
        assert abs(float(wrist[0])) > abs(float(hip[0])) + 0.2  # hands away from the hips
        ankle = j[_joint(m, f"foot.{side}")]
        assert abs(float(ankle[0])) > 0.05  # legs slightly apart
    # documented example: +-0.82 rad about +-Z on upperarm01.L/R lifts the arms to a T-pose
    pose = torch.zeros(1, m.num_joints, 3)
    pose[0, _joint(m, "upperarm01.L"), 2] = 0.82
    pose[0, _joint(m, "upperarm01.R"), 2] = -0.82
    t_pose = m(pose).joints[0]
    for side in "LR":
        shoulder, wrist = t_pose[_joint(m, f"upperarm01.{side}")], t_pose[_joint(m, f"wrist.{side}")]
        assert abs(float(wrist[1] - shoulder[1])) < 0.02 and abs(float(wrist[0])) > 0.55
    # the canonical vertices of the hand parts are well separated from the thighs
    v = verts
    hand_l = v[m.part_labels == m.part_names.index("hand.L")]
    assert float(hand_l[:, 0].min()) > 0.3


def test_hand_canonical_pose_is_the_open_rest_hand(models):
    m = models["hand"]
    torch.testing.assert_close(m.canonical_pose(), torch.zeros(m.num_joints, 3))
    torch.testing.assert_close(m.template()[0], m.rest_vertices()[0])
    j = m.rest_joints()[0]
    # wrist frame: wrist at the origin, fingers along +Y, thumb towards +X
    assert float(j[_joint(m, "wrist.R")].norm()) < 1e-3
    assert float(j[_joint(m, "finger3-1.R"), 1]) > 0.05
    assert float(j[_joint(m, "finger1-3.R"), 0]) > 0.02
    for f in (2, 3, 4, 5):
        knuckle, tip = j[_joint(m, f"finger{f}-1.R")], j[_joint(m, f"finger{f}-3.R")]
        d = tip - knuckle
        assert float(d[1]) > 0.8 * float(d.norm()), f  # open hand: fingers extended along +Y
        # the relaxed fingers curl (slightly) towards the palm, i.e. towards +Z
        assert float(d[2]) > 0.1 * float(d.norm()), f
    with pytest.raises(ValueError, match="only the hand model"):
        models["body"].flat_hand_pose()


def test_hand_flat_pose_straightens_the_fingers(models):
    m = models["hand"]
    flat = m(m.flat_hand_pose()[None])
    j = flat.joints[0]
    for f in (2, 3, 4, 5):
        base = j[_joint(m, f"finger{f}-1.R")]
        for k in (2, 3):
            d = j[_joint(m, f"finger{f}-{k}.R")] - base
            assert abs(float(d[2])) < 0.1 * float(d.norm()), (f, k)  # in the palm plane
    v = flat.vertices[0]
    tips = v[v[:, 1] > 0.6 * float(v[:, 1].max())]
    assert float(tips[:, 2].abs().max()) < 0.03


@pytest.mark.parametrize("kind", KINDS)
def test_canonical_to_pose(models64, kind):
    m = models64[kind]
    pose, shape, expr, transl = _random_inputs(m, 2, seed=3, dtype=torch.float64)
    canonical = m(m.canonical_pose()[None], shape, expr)
    posed = m(pose, shape, expr, transl)
    t = canonical_to_pose(m, pose, shape, transl)
    torch.testing.assert_close(linear_blend_skinning(canonical.vertices, m.skin_weights, t), posed.vertices)
    torch.testing.assert_close(t, relative_transforms(canonical.bone_transforms, posed.bone_transforms))
    eye = torch.eye(4, dtype=torch.float64).expand(2, m.num_joints, 4, 4)
    torch.testing.assert_close(canonical_to_pose(m, m.canonical_pose()[None].expand(2, -1, -1), shape), eye)
    torch.testing.assert_close(rigid_inverse(t) @ t, eye)


# ------------------------------------------------------------------------------------ gradients
def test_axis_angle_to_matrix():
    roma = pytest.importorskip("roma")
    g = torch.Generator().manual_seed(4)
    rv = torch.randn(64, 3, generator=g, dtype=torch.float64) * 2
    rv[:4] *= 1e-6
    rv[4] = 0.0
    torch.testing.assert_close(axis_angle_to_matrix(rv), roma.rotvec_to_rotmat(rv))
    for x in (torch.randn(2, 3, generator=g, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64)):
        assert torch.autograd.gradcheck(axis_angle_to_matrix, (x.requires_grad_(True),))


def test_gradients_match_finite_differences(models64):
    m = models64["body"]
    pose, shape, expr, transl = _random_inputs(m, 1, seed=5, dtype=torch.float64)
    shape = shape.clamp(0.05, 0.95)  # away from the kinks of the piecewise-linear phenotypes
    cot = torch.randn(1, m.num_verts, 3, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    jcot = torch.randn(1, m.num_joints, 3, generator=torch.Generator().manual_seed(7), dtype=torch.float64)

    def loss(p, s, e, t):
        out = m(p, s, e, t)
        return (out.vertices * cot).sum() + (out.joints * jcot).sum()

    inputs = [x.clone().requires_grad_(True) for x in (pose, shape, expr, transl)]
    grads = torch.autograd.grad(loss(*inputs), inputs)
    probes = {
        0: [(0, _joint(m, "upperarm01.L"), 2), (0, 0, 1)],
        1: [(0, 4), (0, 0)],
        2: [(0, m.expression_names.index("jawOpen")), (0, 3)],
        3: [(0, 0), (0, 2)],
    }
    eps = 1e-6
    for k, entries in probes.items():
        for entry in entries:
            plus = [x.detach().clone() for x in (pose, shape, expr, transl)]
            minus = [x.detach().clone() for x in (pose, shape, expr, transl)]
            plus[k][entry] += eps
            minus[k][entry] -= eps
            fd = (loss(*plus) - loss(*minus)) / (2 * eps)
            assert abs(float(fd)) > 1e-6, (k, entry)  # the probe matters
            torch.testing.assert_close(grads[k][entry], fd, rtol=1e-5, atol=1e-7)
    # the default shape (0.5, at an anchor) keeps a non-zero gradient
    s = m.shape_default[None].clone().requires_grad_(True)
    (g,) = torch.autograd.grad((m(pose, s).vertices * cot).sum(), s)
    assert bool((g.abs() > 0).all())


# ------------------------------------------------------------------------------------ bad inputs
def test_bad_inputs_raise_clear_errors(models):
    m = models["body"]
    j = m.num_joints
    with pytest.raises(ValueError, match=r"pose must be axis-angle \[B, J=104, 3\].*got \(1, 21, 3\)"):
        m(torch.zeros(1, 21, 3))
    with pytest.raises(ValueError, match=r"pose must be axis-angle"):
        m(torch.zeros(j, 3))
    with pytest.raises(TypeError, match=r"pose must be a floating-point tensor, got torch.int64"):
        m(torch.zeros(1, j, 3, dtype=torch.int64))
    with pytest.raises(TypeError, match=r"pose is required"):
        m(None)
    with pytest.raises(TypeError, match=r"pose must be a torch.Tensor"):
        m([[0.0, 0.0, 0.0]] * j)
    nan_pose = torch.zeros(1, j, 3)
    nan_pose[0, 5, 1] = float("nan")
    with pytest.raises(ValueError, match=r"pose contains NaN or Inf"):
        m(nan_pose)
    with pytest.raises(ValueError, match=r"shape values must lie in \[0.0, 1.0\].*'height'"):
        m(torch.zeros(1, j, 3), torch.tensor([0.5, 0.5, 0.5, 0.5, 1.2, 0.5]))
    with pytest.raises(ValueError, match=r"shape must have shape"):
        m(torch.zeros(1, j, 3), torch.full((1, 5), 0.5))
    with pytest.raises(ValueError, match=r"batch sizes must be equal or 1, got pose 2, shape 3"):
        m(torch.zeros(2, j, 3), torch.full((3, 6), 0.5))
    with pytest.raises(ValueError, match=r"expression must have shape \[52\]"):
        m(torch.zeros(1, j, 3), expression=torch.zeros(1, 10))
    with pytest.raises(ValueError, match=r"transl contains NaN"):
        m(torch.zeros(1, j, 3), transl=torch.tensor([0.0, float("inf"), 0.0]))
    with pytest.raises(ValueError, match=r"rest_vertices\(\): shape values must lie in"):
        m.rest_vertices(torch.full((6,), -0.1))
    with pytest.raises(ValueError, match=r"kind must be one of \['body', 'hand'\], got 'foot'"):
        load_model("foot")
    with pytest.raises(ValueError, match=r"expression must have shape \[0\]"):
        load_model("hand")(torch.zeros(1, 21, 3), expression=torch.zeros(1, 52))


def test_asset_errors(tmp_path):
    path = tmp_path / "anny_hand_v1.pt"
    with pytest.raises(AssetError, match="no asset"):
        am.load_asset(path, "hand")
    path.write_bytes(b"not a torch file")
    with pytest.raises(AssetError, match="corrupt asset"):
        am.load_asset(path, "hand")
    asset = dict(am.ensure_asset("hand"))
    am.save_asset(dict(asset, format_version=0), path)
    with pytest.raises(AssetError, match="format version 0"):
        am.load_asset(path, "hand")
    am.save_asset(dict(asset, anny_version="0.0.1"), path)
    if am._installed_anny_version() is not None:  # stale only where anny can rebuild it
        with pytest.raises(AssetError, match="exported from anny 0.0.1"):
            am.load_asset(path, "hand")
    am.save_asset(asset, path)
    with pytest.raises(AssetError, match="holds a 'hand' model"):
        am.load_asset(path, "body")
    assert am.load_asset(path, "hand")["kind"] == "hand"
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporaries


# ------------------------------------------------------------------------------------ against Anny
@pytest.mark.anny
@pytest.mark.parametrize("kind", KINDS)
def test_matches_anny_forward(models64, anny_reference, kind):
    """Our float32-asset forward reproduces Anny's (float64) forward to ~1e-6 m."""
    import anny.utils.kinematics as kinematics

    a = anny_reference(kind)
    m32 = load_model(kind)
    m = models64[kind]
    pose, shape, expr, transl = _random_inputs(m32, 3, seed=8, scale=0.5)
    out = m32(pose, shape, expr, transl)
    f64 = torch.float64
    expr64 = expr.to(f64)
    coeffs = a._get_phenotype_blendshape_coefficients(shape.to(f64), torch.zeros(3, 0, dtype=f64), expr64)
    rest = a.get_rest_model(coeffs)
    rot, trans = m.frame_rotation, m.frame_translation
    # 1) geometry + skinning: our transforms as Anny 'world' bone poses
    world = am.anny_world_bone_poses(m, out.bone_transforms.to(f64), rest["rest_bone_poses"])
    ref = a(
        pose_parameters=world,
        phenotype_kwargs=shape.to(f64),
        facial_actions=expr64 if m.num_expr else None,
        pose_parameterization="world",
    )
    torch.testing.assert_close(out.rest_vertices.to(f64), ref["rest_vertices"] @ rot.T + trans, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.vertices.to(f64), ref["vertices"] @ rot.T + trans, atol=1e-5, rtol=0)
    torch.testing.assert_close(m32.rest_joints(shape).to(f64), rest["rest_bone_heads"] @ rot.T + trans, atol=1e-5, rtol=0)
    # 2) kinematics: Anny's 'local-ref' chain with reference orientations = rest orientations
    p_rest = rest["rest_bone_poses"]
    delta = torch.eye(4, dtype=f64).repeat(3, m.num_joints, 1, 1)
    d_anny = rot.T @ axis_angle_to_matrix(pose.to(f64)) @ rot  # our world axes -> Anny's
    delta[:, :, :3, :3] = d_anny
    r0, h0 = p_rest[:, 0, :3, :3], p_rest[:, 0, :3, 3]
    delta[:, 0, :3, :3] = r0 @ d_anny[:, 0]
    delta[:, 0, :3, 3] = (r0 @ (h0 + transl.to(f64) @ rot)[..., None])[..., 0]
    chain = (a.kinematic_chain_levels, a.kinematic_chain_indices)
    t_anny, _ = kinematics.forward_kinematic(chain, p_rest, delta, "local-ref", None)
    c = torch.eye(4, dtype=f64)
    c[:3, :3], c[:3, 3] = rot, trans
    torch.testing.assert_close(out.bone_transforms.to(f64), c @ t_anny @ torch.linalg.inv(c), atol=1e-5, rtol=0)
    # 3) metadata and mesh as in Anny
    assert m.joint_names == list(a.bone_labels)
    assert m.parents.tolist() == [int(p) for p in a.bone_parents]
    assert m.expression_names == list(a.facial_action_labels)
    torch.testing.assert_close(m.faces, a.faces)
    torch.testing.assert_close(m.uv[m.face_uv].to(f64), a.texture_coordinates[a.face_texture_coordinate_indices])


@pytest.mark.anny
def test_corrupt_asset_is_rebuilt(tmp_path, anny_reference):
    anny_reference("hand")  # make sure Anny's cache is warm (cheap when it is)
    path = am.asset_path("hand", tmp_path)
    path.write_bytes(b"\x00garbage")
    asset = am.ensure_asset("hand", tmp_path)
    assert asset["kind"] == "hand" and asset["format_version"] == am.FORMAT_VERSION
    m = load_model("hand", cache_dir=tmp_path)
    torch.testing.assert_close(m.template()[0], load_model("hand").template()[0])
