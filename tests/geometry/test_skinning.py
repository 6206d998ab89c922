import pytest
import torch

from geom_helpers import DEVICES
from havefun.body import canonical_to_pose
from havefun.geometry import (
    DMTet,
    TemplateMesh,
    canonical_bone_transforms,
    closest_faces,
    lbs,
    mesh_sdf,
    require_nonempty,
    transfer_skinning,
    transfer_skinning_ref,
)
from havefun.geometry._synthetic import SyntheticLimbModel


@pytest.fixture(scope="module")
def limb():
    return SyntheticLimbModel(num_bones=3, num_expr=2)


def _near_points(verts, n, seed, spread=0.05):
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(0, verts.shape[0], (n,), generator=gen)
    return verts[idx] + spread * torch.randn(n, 3, generator=gen)


@pytest.mark.parametrize("device", DEVICES)
def test_transfer_matches_reference(device, limb):
    tv, tf = limb.template()
    tv = tv.detach()
    pts = _near_points(tv, 500, seed=0)
    tm = TemplateMesh(tv.to(device), tf.to(device))
    W, E, face, bary = transfer_skinning(pts.to(device), tm, limb.skin_weights.to(device), limb.expr_dirs.to(device))
    Wr, Er, face_r, bary_r = transfer_skinning_ref(pts, tv, tf, limb.skin_weights, limb.expr_dirs)
    assert W.shape == (500, 3) and E.shape == (500, 3, 2) and face.dtype == torch.int32 and bary.shape == (500, 3)
    # same closest points (the faces may differ only where two are equidistant)
    f = tf.long()

    def closest(face, bary):
        return (tv[f[face.long().cpu()]] * bary.cpu()[..., None]).sum(1)

    torch.testing.assert_close(closest(face, bary), closest(face_r, bary_r), atol=1e-5, rtol=0)
    torch.testing.assert_close(W.cpu(), Wr, atol=2e-5, rtol=0)
    torch.testing.assert_close(E.cpu(), Er, atol=2e-6, rtol=0)
    torch.testing.assert_close(W.sum(-1).cpu(), torch.ones(500), atol=1e-5, rtol=0)
    assert bool((bary >= -1e-6).all() and (bary.sum(-1) - 1).abs().max() < 1e-5)
    # a wp.Mesh works as the template too
    W2, E2, _, _ = transfer_skinning(pts.to(device), tm.wp_mesh(device), limb.skin_weights.to(device))
    torch.testing.assert_close(W2, W) and E2 is None


@pytest.mark.parametrize("device", DEVICES)
def test_vertex_on_template_vertex_gets_its_weights(device, limb):
    tv, tf = limb.template()
    tv = tv.detach().to(device)
    tm = TemplateMesh(tv, tf.to(device))
    W, E, face, bary = transfer_skinning(tv, tm, limb.skin_weights.to(device), limb.expr_dirs.to(device))
    torch.testing.assert_close(W, limb.skin_weights.to(device), atol=1e-6, rtol=0)
    torch.testing.assert_close(E, limb.expr_dirs.to(device), atol=1e-7, rtol=0)
    corner = tf.to(device).long()[face.long()]
    hit = torch.gather(bary, 1, (corner == torch.arange(tv.shape[0], device=device)[:, None]).float().argmax(1, keepdim=True))
    torch.testing.assert_close(hit[:, 0], torch.ones(tv.shape[0], device=device), atol=1e-6, rtol=0)


def _lbs_naive(verts, W, T, E=None, psi=None):
    b = T.shape[0]
    v = verts.expand(b, -1, -1) if verts.ndim == 3 else verts[None].expand(b, -1, -1)
    if E is not None:
        v = v + torch.einsum("vck,bk->bvc", E, psi)
    vh = torch.cat([v, torch.ones_like(v[..., :1])], -1)  # [B, V, 4]
    per_bone = torch.einsum("bjrc,bvc->bvjr", T, vh)[..., :3]  # [B, V, J, 3]
    return (W[None, :, :, None] * per_bone).sum(2)


@pytest.mark.parametrize("device", DEVICES)
def test_lbs_matches_naive_and_gradcheck(device):
    gen = torch.Generator().manual_seed(0)
    vm, j, b, k = 7, 4, 2, 3
    verts = torch.randn(vm, 3, generator=gen, dtype=torch.float64).to(device).requires_grad_()
    W = torch.softmax(torch.randn(vm, j, generator=gen, dtype=torch.float64), -1).to(device)
    T = torch.randn(b, j, 4, 4, generator=gen, dtype=torch.float64).to(device)
    T[:, :, 3] = torch.tensor([0.0, 0, 0, 1], dtype=torch.float64)
    T.requires_grad_()
    E = torch.randn(vm, 3, k, generator=gen, dtype=torch.float64).to(device)
    psi = torch.randn(b, k, generator=gen, dtype=torch.float64).to(device).requires_grad_()
    out = lbs(verts, W, T, E, psi)
    assert out.shape == (b, vm, 3) and out.dtype == torch.float64
    torch.testing.assert_close(out, _lbs_naive(verts, W, T, E, psi))
    torch.testing.assert_close(lbs(verts[None], W, T), _lbs_naive(verts, W, T))
    torch.testing.assert_close(lbs(verts[None].expand(b, -1, -1), W, T), _lbs_naive(verts, W, T))
    assert torch.autograd.gradcheck(lambda v, t, p: lbs(v, W, t, E, p), (verts, T, psi))
    eye = torch.eye(4, dtype=torch.float64, device=device).expand(1, j, 4, 4)
    torch.testing.assert_close(lbs(verts, W, eye)[0], verts)


@pytest.mark.parametrize("device", DEVICES)
def test_exact_mode_reproduces_model_and_transforms(device, limb):
    model = SyntheticLimbModel(num_bones=3, num_expr=2).to(device)
    tv, _ = model.template()
    gen = torch.Generator().manual_seed(1)
    pose = (0.5 * torch.randn(2, 3, 3, generator=gen)).to(device).requires_grad_()
    psi = torch.randn(2, 2, generator=gen).to(device)
    ref = model.forward(pose, expression=psi).vertices
    out = lbs(tv, model.skin_weights, model.forward(pose).bone_transforms, model.expr_dirs, psi,
              canonical_transforms=canonical_bone_transforms(model))
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=0)
    # canonical pose -> identity transforms; gradient reaches the pose
    T_c = canonical_to_pose(model, model.canonical_pose()[None])
    torch.testing.assert_close(T_c, torch.eye(4, device=device).expand_as(T_c), atol=1e-6, rtol=0)
    T = canonical_to_pose(model, pose)
    lbs(tv, model.skin_weights, T).square().sum().backward()
    assert pose.grad is not None and float(pose.grad.abs().sum()) > 0


def _surface_distances(a_verts, a_faces, b_verts, b_faces):
    """Vertex-to-surface distances both ways between two meshes (Warp BVH queries)."""
    d_ab = mesh_sdf(a_verts, b_verts, b_faces).abs()
    d_ba = mesh_sdf(b_verts, a_verts, a_faces).abs()
    return torch.cat([d_ab, d_ba])


def _drive_and_compare(model, grid, pose, device, expression=None, exact=True):
    """DMTet initialised from the model's canonical template, skinned to ``pose``; distances (in cells)
    between the skinned DMTet mesh and the model's own posed mesh."""
    tv, tf = model.template()
    tv, tf = tv.detach().to(device), tf.to(device)
    dm = DMTet.from_mesh(tv, tf, grid=grid, margin=0.1)
    mesh = require_nonempty(dm(), where="test")
    tm = TemplateMesh(tv, tf)
    E_t = model.expr_dirs.to(device) if expression is not None else None
    W, E, _, _ = transfer_skinning(mesh.verts, tm, model.skin_weights.to(device), E_t)
    if exact:
        T = model.forward(pose).bone_transforms
        posed = lbs(mesh.verts, W, T, E, expression, canonical_transforms=canonical_bone_transforms(model))
    else:
        posed = lbs(mesh.verts, W, canonical_to_pose(model, pose), E, expression)
    ref = model.forward(pose, expression=expression).vertices
    faces = model.faces.to(device)
    stats = []
    for b in range(pose.shape[0]):
        d = _surface_distances(posed[b].detach(), mesh.faces, ref[b].detach(), faces) / dm.cell_size
        stats.append((float(d.mean()), float(torch.quantile(d, 0.95))))
    return dm, mesh, posed, stats


@pytest.mark.parametrize("device", DEVICES)
def test_skinned_dmtet_matches_posed_model_synthetic(device):
    model = SyntheticLimbModel(num_bones=3, num_expr=2).to(device)
    pose = torch.zeros(2, 3, 3, device=device)
    pose[0, 1:, 2] = torch.tensor([0.9, -0.4])
    pose[1, 0] = torch.tensor([0.3, 0.2, -0.1])
    pose[1, 2] = torch.tensor([0.5, 0.0, 0.6])
    pose.requires_grad_()
    psi = torch.tensor([[1.0, -0.5], [0.3, 0.8]], device=device)
    dm, mesh, posed, stats = _drive_and_compare(model, "24", pose, device, expression=psi, exact=True)
    for mean, p95 in stats:
        assert mean < 0.05 and p95 < 0.15, stats
    # the paper's per-bone transforms G(θ)G(θ_c)^-1: exact for rigid parts, close near the joints
    _, _, _, stats_pb = _drive_and_compare(model, "24", pose.detach(), device, expression=None, exact=False)
    for mean, p95 in stats_pb:
        assert mean < 0.15 and p95 < 0.5, stats_pb
    # gradients reach the SDF, the displacement and the pose through skinning
    posed.square().sum().backward()
    assert float(dm.sdf.grad.abs().sum()) > 0 and float(dm.deform.grad.abs().sum()) > 0
    assert float(pose.grad.abs().sum()) > 0


def _load_hand():
    try:
        import havefun.body as body
    except ImportError as exc:  # the parametric models are built by another part of the project
        pytest.skip(f"havefun.body is not available yet ({exc})")
    if not hasattr(body, "load_model"):
        pytest.skip("havefun.body has no load_model() yet")
    try:
        return body.load_model("hand")
    except (FileNotFoundError, OSError, RuntimeError) as exc:
        pytest.skip(f"the Anny hand model could not be loaded: {exc}")


@pytest.mark.parametrize("device", DEVICES)
def test_skinned_dmtet_matches_posed_model_anny_hand(device):
    model = _load_hand().to(device)
    j = model.canonical_pose().shape[0]
    gen = torch.Generator().manual_seed(0)
    pose = model.canonical_pose()[None].detach().clone().to(device)
    pose = pose + (0.3 * torch.randn(1, j, 3, generator=gen)).to(device)
    _, _, _, stats = _drive_and_compare(model, "24", pose, device, exact=True)
    for mean, p95 in stats:
        assert mean < 0.12 and p95 < 0.35, stats


def test_errors(limb):
    tv, tf = limb.template()
    tm = TemplateMesh(tv.detach(), tf)
    W = limb.skin_weights
    with pytest.raises(ValueError, match=r"transfer_skinning\(\): mesh_verts must be a float tensor of shape \[Vm, 3\]"):
        transfer_skinning(torch.zeros(4, 2), tm, W)
    with pytest.raises(ValueError, match=r"transfer_skinning\(\): template_weights must be a float tensor of shape \[V=\d+, J\]"):
        transfer_skinning(torch.zeros(4, 3), tm, W[:5])
    with pytest.raises(ValueError, match=r"transfer_skinning\(\): template_expr must be a float tensor of shape \[V=\d+, 3, K\]"):
        transfer_skinning(torch.zeros(4, 3), tm, W, limb.expr_dirs[:, :2])
    with pytest.raises(TypeError, match=r"transfer_skinning\(\): template must be a TemplateMesh or a wp.Mesh"):
        transfer_skinning(torch.zeros(4, 3), "mesh", W)
    T = torch.eye(4).expand(1, 3, 4, 4)
    with pytest.raises(ValueError, match=r"lbs\(\): W must be a float tensor of shape \[Vm=4, J=3\], got torch.float32 \(4, 2\)"):
        lbs(torch.zeros(4, 3), torch.zeros(4, 2), T)
    with pytest.raises(ValueError, match=r"lbs\(\): transforms must be a float tensor \[B, J, 4, 4\]"):
        lbs(torch.zeros(4, 3), torch.zeros(4, 3), torch.eye(4))
    with pytest.raises(ValueError, match=r"lbs\(\): give both E and expression"):
        lbs(torch.zeros(4, 3), torch.zeros(4, 3), T, E=torch.zeros(4, 3, 2))
    with pytest.raises(ValueError, match=r"lbs\(\): expression must be a float tensor of shape \[B=1, K=2\]"):
        lbs(torch.zeros(4, 3), torch.zeros(4, 3), T, torch.zeros(4, 3, 2), torch.zeros(1, 3))
    with pytest.raises(TypeError, match=r"canonical_to_pose\(\): model must be a ParametricModel"):
        canonical_to_pose(tm, torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match=r"closest_faces\(\): points must be a float tensor of shape \[N, 3\]"):
        closest_faces(torch.zeros(3, dtype=torch.int64), tm)


def _lbs_einsum_old(verts, W, T, offset=None):
    """lbs() as it computed the product before it went through body.linear_blend_skinning."""
    b, j = T.shape[:2]
    v = verts if verts.ndim == 3 else verts[None]
    if offset is not None:
        v = v + offset
    a = torch.matmul(W, T[..., :3, :].reshape(b, j, 12)).reshape(b, W.shape[0], 3, 4)
    return torch.einsum("bvij,bvj->bvi", a[..., :3], v.expand(b, W.shape[0], 3)) + a[..., 3]


@pytest.mark.parametrize("device", DEVICES)
def test_one_lbs_formula_equals_the_old_product(device, limb):
    """lbs() and the body models' forward share body.linear_blend_skinning; on random inputs it
    equals the einsum lbs() used before (batch 1 and B vertices, with and without expressions)."""
    from havefun.body import linear_blend_skinning

    gen = torch.Generator().manual_seed(7)
    V, J, B, K = 500, 5, 3, 2
    W = torch.softmax(torch.randn(V, J, generator=gen), -1).to(device)
    T = torch.randn(B, J, 4, 4, generator=gen).to(device)
    E = torch.randn(V, 3, K, generator=gen).to(device)
    psi = torch.randn(B, K, generator=gen).to(device)
    for verts in (torch.randn(V, 3, generator=gen).to(device), torch.randn(B, V, 3, generator=gen).to(device)):
        torch.testing.assert_close(lbs(verts, W, T), _lbs_einsum_old(verts, W, T), atol=1e-6, rtol=0)
        torch.testing.assert_close(lbs(verts, W, T, E, psi), _lbs_einsum_old(verts, W, T, torch.einsum("vck,bk->bvc", E, psi)),
                                   atol=1e-6, rtol=0)
        v = verts if verts.ndim == 3 else verts[None]
        torch.testing.assert_close(lbs(verts, W, T), linear_blend_skinning(v, W, T), atol=0, rtol=0)
