"""One posing: the avatar, motion driving and the benchmark generator pose through
havefun.geometry.pose_mesh, and get what the four hand-written copies computed before (the bone
transforms G(θ)G(θ_c)^-1 of the model, then LBS with the expression term where both exist)."""

import pytest
import torch

from havefun.avatar import Avatar, AvatarConfig
from havefun.body import canonical_to_pose
from havefun.data import benchmark as bm
from havefun.geometry import DrivableMesh, lbs, pose_mesh
from havefun.motion import Motion, drive


def _old_posing(verts, W, model, pose, shape, transl, E, expression):
    """The posing as avatar.py, motion/drive.py and data/benchmark.py each wrote it (before one pose_mesh)."""
    T = canonical_to_pose(model, pose, shape=shape, transl=transl)
    if E is not None and expression is not None and expression.shape[-1] > 0:
        return lbs(verts, W, T, E=E, expression=expression)
    return lbs(verts, W, T)


def _inputs(model, seed=3, B=3):
    g = torch.Generator().manual_seed(seed)
    shape = torch.rand(model.num_shape, generator=g) * 0.6 + 0.2
    pose = torch.randn(B, model.num_joints, 3, generator=g) * 0.25
    transl = torch.randn(B, 3, generator=g) * 0.05
    expr = torch.rand(B, model.num_expr, generator=g) * 0.5 if model.num_expr else None
    return shape, pose, transl, expr


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_pose_mesh_equals_the_old_posing(kind, body, hand):
    model = body if kind == "body" else hand
    shape, pose, transl, expr = _inputs(model)
    verts, _ = model.template(shape)
    verts = verts + 0.003 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(0))  # off the template
    E = model.expr_dirs if model.num_expr else None
    for e in (expr, None):
        new = pose_mesh(verts, model.skin_weights, model, pose, shape=shape, transl=transl, E=E, expression=e)
        old = _old_posing(verts, model.skin_weights, model, pose, shape, transl, E, e)
        torch.testing.assert_close(new, old, atol=1e-6, rtol=0)
    T = canonical_to_pose(model, pose, shape=shape, transl=transl)
    torch.testing.assert_close(pose_mesh(verts, model.skin_weights, transforms=T, E=E, expression=expr),
                               _old_posing(verts, model.skin_weights, model, pose, shape, transl, E, expr), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"pose_mesh\(\): give model and pose, or transforms"):
        pose_mesh(verts, model.skin_weights)


@pytest.mark.parametrize("kind", ["body", "hand"])
@pytest.mark.parametrize("method", ["template", "havefun"])
def test_avatar_drive_and_benchmark_pose_as_before(kind, method, body, hand):
    model = body if kind == "body" else hand
    shape, pose, transl, expr = _inputs(model, seed=5)
    torch.manual_seed(0)
    avatar = Avatar(model, shape, AvatarConfig(method=method, grid="16"))
    with torch.no_grad():
        mesh = avatar.extract()
        E = mesh.E
        ref = _old_posing(mesh.verts, mesh.W, model, pose, avatar.shape, transl, E, expr)
        torch.testing.assert_close(avatar.pose_vertices(mesh, pose, expr, transl), ref, atol=1e-6, rtol=0)
        T, expr_u, _ = avatar._view_transforms(pose, expr, transl)
        torch.testing.assert_close(avatar._posed_mesh(mesh, T, expr_u)[0], ref, atol=1e-6, rtol=0)
        # motion driving: the same posing per frame
        m = Motion("m", 30, model.joint_names, pose, transl, expr, model.expression_names if expr is not None else [])
        out = drive(mesh.verts, mesh.W, model, shape, m, E, batch_size=2)
        p, t, e = m.for_model(model)
        torch.testing.assert_close(out, _old_posing(mesh.verts, mesh.W, model, p, shape[None], t, E, e), atol=1e-6, rtol=0)
        # the benchmark generator's identity, posed without expressions
        ident = bm.make_identity(model, kind, 0, 64)
        got = bm.posed_vertices(model, ident, pose[0])
        old = _old_posing(ident.canonical_verts, model.skin_weights, model, pose[:1], ident.shape[None], None, None, None)[0]
        torch.testing.assert_close(got, old, atol=1e-6, rtol=0)


def test_one_drivable_mesh(hand):
    """The avatar's extraction and the mesh the animate app drives are one class: positional
    (verts, faces, W, E) as the avatar builds it, faces kept in their dtype, K = 0 blendshapes
    dropped; per_pixel renders the colour field at the canonical points."""
    verts, faces = hand.template()
    m = DrivableMesh(verts, faces.to(torch.int32), hand.skin_weights, torch.zeros(verts.shape[0], 3, 0))
    assert m.faces.dtype == torch.int32 and m.E is None and m.model is None
    torch.testing.assert_close(m.pose(hand.canonical_pose()[None], model=hand)[0], verts, atol=1e-6, rtol=0)
    field = DrivableMesh.from_template(hand, color_fn=lambda p: p.clamp(0, 1))
    field.per_pixel = True
    kw = field.render_kwargs()
    assert set(kw) == {"color_fn", "canonical"} and kw["canonical"] is field.verts
    with pytest.raises(ValueError, match=r"DrivableMesh\(\): per_pixel needs a color_fn"):
        DrivableMesh(verts, faces, hand.skin_weights, per_pixel=True)
    with pytest.raises(ValueError, match=r"DrivableMesh\(\): faces index vertices outside"):
        DrivableMesh(verts, faces + verts.shape[0], hand.skin_weights)
