"""Driving a canonical mesh: LBS per frame reproduces the model's own forward, zero pose = canonical."""

import copy

import pytest
import torch

from havefun.motion import DrivableMesh, Motion, builtin_motion, drive


def _on(model, device):
    """The model on ``device`` (a copy off the CPU: the session fixtures stay on the CPU)."""
    return model if device.type == "cpu" else copy.deepcopy(model).to(device)


def _random_motion(model, T=4, seed=0, expr=True):
    gen = torch.Generator().manual_seed(seed)
    poses = torch.randn(T, model.num_joints, 3, generator=gen) * 0.25
    transl = torch.randn(T, 3, generator=gen) * 0.1
    e = torch.rand(T, model.num_expr, generator=gen) * 0.8 if (expr and model.num_expr) else None
    return Motion("rand", 30, model.joint_names, poses, transl, e, model.expression_names if e is not None else [])


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_zero_pose_reproduces_canonical_mesh(kind, body, hand, device):
    model = _on(body if kind == "body" else hand, device)
    gen = torch.Generator().manual_seed(1)
    verts, _ = model.template()
    verts = verts + torch.randn(verts.shape, generator=gen).to(device) * 0.01  # an off-template (DMTet-like) mesh
    m = Motion("rest", 30, model.joint_names, torch.zeros(3, model.num_joints, 3), torch.zeros(3, 3))
    out = drive(verts, model.skin_weights, model, None, m, model.expr_dirs if model.num_expr else None)
    assert out.shape == (3, verts.shape[0], 3) and out.device == verts.device
    torch.testing.assert_close(out, verts[None].expand(3, -1, -1), atol=1e-6, rtol=0)


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_drive_matches_model_forward(kind, body, hand, device):
    model = _on(body if kind == "body" else hand, device)
    shape = torch.full((model.num_shape,), 0.35, device=device)
    m = _random_motion(model, T=3)
    verts, _ = model.template(shape)
    E = model.expr_dirs if model.num_expr else None
    out = drive(verts, model.skin_weights, model, shape, m, E, batch_size=2)
    pose, transl, expr = m.for_model(model)
    ref = model(pose, shape=shape[None], expression=expr, transl=transl).vertices
    torch.testing.assert_close(out, ref, atol=2e-5, rtol=0)


def test_batch_size_does_not_matter(hand):
    m = builtin_motion("fist", hand)
    verts, _ = hand.template()
    a = drive(verts, hand.skin_weights, hand, None, m, batch_size=64)
    b = drive(verts, hand.skin_weights, hand, None, m, batch_size=5)
    torch.testing.assert_close(a, b)
    assert float((a[len(a) // 3] - verts).norm(dim=-1).max()) > 0.02  # the fist moved the fingers


def test_expressions_only_move_the_face(body):
    m = _random_motion(body, T=1)
    m = Motion("e", 30, m.joint_names, torch.zeros_like(m.poses), torch.zeros_like(m.transl), m.expression, m.expression_names)
    verts, _ = body.template()
    out = drive(verts, body.skin_weights, body, None, m, body.expr_dirs)[0]
    moved = (out - verts).norm(dim=-1) > 1e-6
    assert moved.any()
    assert float(verts[moved, 1].min()) > 0.5  # only vertices of the head (y > 0.5 m) move
    no_e = drive(verts, body.skin_weights, body, None, m)[0]  # without E the face stays neutral
    torch.testing.assert_close(no_e, verts, atol=1e-6, rtol=0)


def test_drive_errors(hand):
    verts, _ = hand.template()
    m = builtin_motion("fist", hand)
    with pytest.raises(ValueError, match=r"drive\(\): verts must be a float tensor \[V, 3\]"):
        drive(verts[:, :2], hand.skin_weights, hand, None, m)
    with pytest.raises(ValueError, match=r"drive\(\): W must be a float tensor \[V=1609, J=21\], got torch.float32 \(1609, 20\)"):
        drive(verts, hand.skin_weights[:, :20], hand, None, m)
    with pytest.raises(TypeError, match="motion must be a havefun.motion.Motion"):
        drive(verts, hand.skin_weights, hand, None, m.poses)
    with pytest.raises(ValueError, match="shape must have 6 values"):
        drive(verts, hand.skin_weights, hand, torch.zeros(3), m)


def test_drivable_mesh(body, hand):
    tex = torch.zeros(8, 8, 3)
    tex[..., 0] = 1.0  # red everywhere
    mesh = DrivableMesh.from_template(hand, texture=tex)
    torch.testing.assert_close(mesh.vertex_colors(), torch.tensor([1.0, 0, 0]).expand(hand.num_verts, 3))
    assert set(mesh.render_kwargs()) == {"uv", "face_uv", "texture"}
    fn_mesh = DrivableMesh.from_template(hand, color_fn=lambda p: (p - p.min()) / (p.max() - p.min()))
    assert fn_mesh.vertex_colors().shape == (hand.num_verts, 3)
    out = fn_mesh.drive(builtin_motion("spread", hand))
    assert out.shape[1:] == (hand.num_verts, 3)
    with pytest.raises(ValueError, match=r"DrivableMesh\(\): W must be \[V=1609, J=21\]"):
        DrivableMesh(verts=mesh.verts, faces=mesh.faces, W=body.skin_weights, model=hand)
    with pytest.raises(ValueError, match="a texture needs uv"):
        DrivableMesh(verts=mesh.verts, faces=mesh.faces, W=mesh.W, model=hand, texture=tex)
    assert DrivableMesh.from_template(body).E is not None and DrivableMesh.from_template(hand).E is None
