"""Avatar.render: views that share a pose share one posed mesh (and cached bone transforms), with the
same images and gradients as posing every view on its own."""

import torch

from havefun.avatar import Avatar, AvatarConfig, TextureConfig
from havefun.body import load_model
from havefun.render import cameras_from_spherical, Cameras, render_mesh


def test_shared_poses_render_as_separate_views():
    model = load_model("body")
    torch.manual_seed(0)
    avatar = Avatar(model, torch.zeros(model.num_shape), AvatarConfig(grid="24", texture=TextureConfig(log2_hashmap_size=12, max_res=64)))
    J = model.num_joints
    poses = 0.2 * torch.randn(2, J, 3)
    index = torch.tensor([0, 1, 0, 1, 1])
    pose = poses[index]  # 5 views, 2 distinct poses
    expr = torch.zeros(5, model.num_expr) if model.num_expr else None
    transl = torch.tensor([[0.0, 0.0, 0.1]]).expand(5, 3).contiguous()
    cams = Cameras.cat([cameras_from_spherical(72.0 * k, 0.0, 3.5, fov_y_deg=40.0, width=32, height=32) for k in range(5)])
    mesh = avatar.extract()

    def images(out):
        return (out.rgb, out.mask, out.depth, out.normal)

    shared = images(avatar.render(cams, pose, expr, transl, mesh=mesh))
    assert float(shared[1].sum()) > 20  # the body is in view
    transforms, _, idx = avatar._view_transforms(pose, expr, transl)
    assert transforms.shape[0] == 2 and idx.tolist() == index.tolist()
    assert avatar._view_transforms(pose, expr, transl)[0] is transforms  # cached for unchanged inputs
    posed = avatar.pose_vertices(mesh, pose, expr, transl)  # every view posed on its own
    separate = images(render_mesh(posed, mesh.faces, cams, color_fn=avatar.texture, canonical=mesh.verts))
    for a, b in zip(shared, separate):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    g = [torch.rand_like(a) for a in shared]
    grads = []
    for imgs in (shared, separate):
        loss = sum((a * w).sum() for a, w in zip(imgs, g))
        grads.append(torch.autograd.grad(loss, [avatar.dmtet.sdf, avatar.dmtet.deform, avatar.texture.table], retain_graph=True))
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    # a pose that needs a gradient is never cached
    p = pose.clone().requires_grad_(True)
    avatar.render(cams, p, expr, transl, mesh=mesh)
    assert all(ref[0][0]() is not p for ref in avatar._transform_cache.values())


def test_render_calls_in_the_same_poses_share_the_posed_mesh():
    """A second render call on the same extracted mesh in equal poses (the body's head and hand
    crops after its views) reuses the first call's posed mesh and normals: images bit-identical,
    gradients to float rounding; other poses, no_grad calls and a new mesh pose afresh."""
    model = load_model("body")
    torch.manual_seed(0)
    avatar = Avatar(model, torch.zeros(model.num_shape), AvatarConfig(grid="24", texture=TextureConfig(log2_hashmap_size=12, max_res=64)))
    J = model.num_joints
    pose = 0.2 * torch.randn(2, J, 3)
    expr = torch.zeros(2, model.num_expr) if model.num_expr else None
    transl = torch.tensor([[0.0, 0.0, 0.1]]).expand(2, 3).contiguous()
    crop_idx = torch.tensor([0, 0, 1, 1])
    cams = Cameras.cat([cameras_from_spherical(90.0 * k, 0.0, 3.5, fov_y_deg=40.0, width=32, height=32) for k in range(2)])
    crops = Cameras.cat([cameras_from_spherical(90.0 * k, 0.0, 2.0, fov_y_deg=20.0, width=16, height=16) for k in (0, 0, 1, 1)])

    def run(share: bool):
        mesh = avatar.extract()
        a = avatar.render(cams, pose, expr, transl, mesh=mesh)
        if not share:
            mesh._posed.clear()
        b = avatar.render(crops, pose[crop_idx], None if expr is None else expr[crop_idx], transl[crop_idx], mesh=mesh)
        assert len(mesh._posed) == 1 if share else True
        imgs = [a.rgb, a.mask, a.depth, a.normal, b.rgb, b.mask, b.depth, b.normal]
        loss = sum((t * (k + 1)).sum() for k, t in enumerate(imgs))
        return imgs, torch.autograd.grad(loss, [avatar.dmtet.sdf, avatar.dmtet.deform, avatar.texture.table])

    shared, g_shared = run(True)
    alone, g_alone = run(False)
    for s, t in zip(shared, alone):
        assert torch.equal(s, t)
    for s, t in zip(g_shared, g_alone):
        torch.testing.assert_close(s, t, rtol=1e-4, atol=1e-6)
    mesh = avatar.extract()
    avatar.render(cams, pose, expr, transl, mesh=mesh)
    avatar.render(cams, pose + 0.1, expr, transl, mesh=mesh)  # other poses: posed afresh
    with torch.no_grad():
        avatar.render(cams, pose, expr, transl, mesh=mesh)  # no_grad: not the graph-carrying copy
    assert len(mesh._posed) == 3
    assert len(avatar.extract()._posed) == 0


def test_from_state_loads_the_geometry_without_recomputing_the_template_sdf(monkeypatch):
    """A checkpointed avatar is rebuilt without the template's signed distance (its SDF comes from
    the checkpoint): the same parameters and the same render as the avatar it was saved from."""
    import havefun.geometry.sdf as sdf_mod

    model = load_model("hand")
    torch.manual_seed(0)
    avatar = Avatar(model, torch.zeros(model.num_shape), AvatarConfig(grid="16", texture=TextureConfig(log2_hashmap_size=10, max_res=32)))
    with torch.no_grad():
        avatar.dmtet.sdf.add_(0.003 * torch.randn_like(avatar.dmtet.sdf))
    state = avatar.state()
    monkeypatch.setattr(sdf_mod, "mesh_sdf", lambda *a, **k: (_ for _ in ()).throw(AssertionError("template SDF recomputed")))
    back = Avatar.from_state(state, model=model)
    for k, v in avatar.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k
    cams = cameras_from_spherical(30.0, 10.0, 1.0, fov_y_deg=40.0, width=24, height=24)
    pose = torch.zeros(model.num_joints, 3)
    a, b = avatar.render(cams, pose), back.render(cams, pose)
    assert torch.equal(a.rgb, b.rgb) and torch.equal(a.mask, b.mask)


def test_enclosed_voids_are_filled_in_the_outputs_and_change_no_pixel():
    """A pocket of outside grid vertices inside the surface (model.fill_voids): the training loop's extraction
    carries its wall as a second shell, the outputs' extraction does not, and every view renders the same."""
    from havefun.geometry.meshstats import mesh_topology

    model = load_model("body")
    torch.manual_seed(0)
    avatar = Avatar(model, torch.zeros(model.num_shape), AvatarConfig(grid="24", texture=TextureConfig(log2_hashmap_size=12, max_res=64)))
    dm = avatar.dmtet
    with torch.no_grad():
        deep = int(torch.argmin(dm.sdf))  # the grid vertex deepest inside (the trunk)
        assert float(dm.sdf[deep]) < -1.5 * dm.cell_size
        dm.sdf[deep] = 0.5 * dm.cell_size
    assert int(dm.enclosed_voids().sum()) == 1
    trained, out = avatar.extract(training=True), avatar.extract()
    assert mesh_topology(trained.verts, trained.faces)["components"] == mesh_topology(out.verts, out.faces)["components"] + 1
    assert out.faces.shape[0] < trained.faces.shape[0]
    cams = Cameras.cat([cameras_from_spherical(90.0 * k, 10.0, 2.5, fov_y_deg=40.0, width=64, height=64) for k in range(4)])
    pose = torch.zeros(4, model.num_joints, 3)
    with torch.no_grad():
        a = avatar.render(cams, pose, mesh=trained)
        b = avatar.render(cams, pose, mesh=out)
    assert float(b.mask.sum()) > 100
    for x, y in ((a.rgb, b.rgb), (a.mask, b.mask), (a.normal, b.normal)):
        torch.testing.assert_close(x, y, rtol=0, atol=1e-6)
    # off: the outputs keep the pocket's wall
    avatar.cfg.fill_voids = False
    assert avatar.extract().faces.shape[0] == trained.faces.shape[0]
