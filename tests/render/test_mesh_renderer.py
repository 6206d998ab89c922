"""render_mesh: RGB / mask / depth / normal images of a mesh, from the rasterizer primitives."""

import math

import pytest
import torch

from havefun.render import Cameras, cameras_from_spherical, intrinsics_from_fov, look_at, render_mesh, vertex_normals

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _icosphere(subdiv: int = 3):
    t = (1 + 5 ** 0.5) / 2
    v = torch.tensor([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                      [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=torch.float32)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts, faces = [list(x) for x in (v / v.norm(dim=1, keepdim=True)).tolist()], f
    for _ in range(subdiv):
        cache, nf = {}, []

        def mid(a, b):
            k = (min(a, b), max(a, b))
            if k not in cache:
                m = torch.tensor(verts[a]) + torch.tensor(verts[b])
                verts.append((m / m.norm()).tolist())
                cache[k] = len(verts) - 1
            return cache[k]

        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = nf
    return torch.tensor(verts), torch.tensor(faces, dtype=torch.int32)


@pytest.mark.parametrize("device", DEVICES)
def test_sphere_mask_depth_normal(device):
    verts, faces = _icosphere(3)
    verts, faces = (verts * 0.5).to(device), faces.to(device)
    cams = cameras_from_spherical(90.0, 0.0, 3.0, fov_y_deg=30.0, width=96, height=96).to(device)
    out = render_mesh(verts, faces, cams)
    # outward faces: the sphere normals point out of the mesh
    vn = vertex_normals(verts, faces)
    assert (vn * verts).sum(-1).min() > 0
    # projected disc: radius r' = f * r / sqrt(d^2 - r^2) pixels
    f = float(cams.K[0, 0, 0])
    r_px = f * 0.5 / math.sqrt(3.0**2 - 0.5**2)
    area = float(out.mask.sum())
    assert abs(area - math.pi * r_px**2) / (math.pi * r_px**2) < 0.03
    c = 48
    # depth at the centre: camera distance minus radius (polyhedral sphere: within 1 %)
    assert abs(float(out.depth[0, c, c, 0]) - 2.5) < 0.025
    # normal at the centre faces the camera (+Z world), zero on the background
    torch.testing.assert_close(out.normal[0, c, c], torch.tensor([0.0, 0.0, 1.0], device=device), atol=0.02, rtol=0)
    assert float(out.normal[0, 0, 0].abs().sum()) == 0.0 and float(out.depth[0, 0, 0]) == 0.0
    # background is the background colour; mask in [0, 1] with soft edges only at the silhouette
    torch.testing.assert_close(out.rgb[0, 0, 0], torch.ones(3, device=device))
    soft = ((out.mask > 0.01) & (out.mask < 0.99)).float().sum()
    assert 0 < float(soft) < 4 * 2 * math.pi * r_px


@pytest.mark.parametrize("device", DEVICES)
def test_texture_and_color_fn(device):
    # a quad facing the camera, UV-mapped to a 2x2 texture (v = 0 at the bottom row)
    verts = torch.tensor([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]], device=device)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32, device=device)
    uv = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], device=device)
    tex = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]], device=device)  # rows: top, bottom
    K = intrinsics_from_fov(60.0, 64, 64)
    cams = Cameras(K=K, w2c=look_at([0.0, 0.0, 1.2], [0.0, 0.0, 0.0]), width=64, height=64).to(device)
    out = render_mesh(verts, faces, cams, uv=uv, face_uv=faces.long(), texture=tex, antialias_edges=False)
    # image top-left shows world (-x, +y) = uv (0, 1) = texture top-left (red); bottom-right = yellow
    torch.testing.assert_close(out.rgb[0, 4, 4], torch.tensor([1.0, 0.0, 0.0], device=device), atol=0.05, rtol=0)
    torch.testing.assert_close(out.rgb[0, 59, 59], torch.tensor([1.0, 1.0, 0.0], device=device), atol=0.05, rtol=0)
    torch.testing.assert_close(out.rgb[0, 4, 59], torch.tensor([0.0, 1.0, 0.0], device=device), atol=0.05, rtol=0)
    # colour field at canonical points: colour = canonical x in the red channel
    canon = verts + torch.tensor([0.0, 0.0, 5.0], device=device)
    fn = lambda p: torch.stack([(p[:, 0] + 1) / 2, torch.zeros_like(p[:, 0]), p[:, 2] / 10], -1)  # noqa: E731
    out2 = render_mesh(verts, faces, cams, color_fn=fn, canonical=canon, antialias_edges=False)
    u = cams.project_pixels(torch.tensor([[0.5, 0.0, 0.0]], device=device))[0, 0]
    px = out2.rgb[0, int(u[1]), int(u[0])]
    assert abs(float(px[0]) - 0.75) < 0.03 and abs(float(px[2]) - 0.5) < 1e-4
    with pytest.raises(ValueError, match="canonical"):
        render_mesh(verts, faces, cams, color_fn=fn)


@pytest.mark.parametrize("device", DEVICES)
def test_gradients_reach_vertices_and_colours(device):
    verts, faces = _icosphere(2)
    verts = (verts * 0.5).to(device).requires_grad_(True)
    colors = torch.rand(verts.shape[0], 3, device=device, requires_grad=True)
    cams = cameras_from_spherical([90.0, 60.0], [0.0, 120.0], 3.0, width=48, height=48).to(device)
    lights = (torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[0.8, 0.8, 0.8]]), 0.2)
    out = render_mesh(verts, faces.to(device), cams, vertex_colors=colors, lights=lights)
    (out.rgb.mean() + out.mask.mean() + out.depth.mean()).backward()
    assert torch.isfinite(verts.grad).all() and verts.grad.abs().sum() > 0
    assert colors.grad.abs().sum() > 0
    # the silhouette gradient: inflating the sphere grows the mask
    vv = (verts.detach() * 0.5 / verts.detach().norm(dim=-1, keepdim=True)).requires_grad_(True)
    s = torch.zeros((), device=device, requires_grad=True)
    m = render_mesh(vv * (1 + s), faces.to(device), cams).mask.sum()
    (g,) = torch.autograd.grad(m, s)
    assert float(g) > 0


def test_errors():
    verts, faces = _icosphere(1)
    cams = cameras_from_spherical([90.0, 0.0], [0.0, 90.0], 3.0, width=16, height=16)
    with pytest.raises(ValueError, match="verts must be"):
        render_mesh(verts[None].expand(3, -1, -1), faces, cams)
    with pytest.raises(ValueError, match="uv"):
        render_mesh(verts, faces, cams, texture=torch.rand(4, 4, 3))


@pytest.mark.parametrize("device", DEVICES)
def test_mesh_index_equals_the_gathered_meshes(device):
    """Views sharing a posed mesh through mesh_index render exactly as with the meshes repeated per view,
    forward and backward (the normals are computed once per distinct mesh)."""
    verts, faces = _icosphere(2)
    verts, faces = (verts * 0.5).to(device), faces.to(device)
    meshes = torch.stack([verts, verts * 1.1 + torch.tensor([0.05, 0.0, 0.0], device=device)])  # U = 2
    index = torch.tensor([0, 1, 1, 0, 1], device=device)
    cams = Cameras.cat([cameras_from_spherical(30.0 * k, 10.0, 3.0, fov_y_deg=30.0, width=40, height=40) for k in range(5)]).to(device)
    colors = torch.rand(verts.shape[0], 3, device=device)
    g = [torch.rand(5, 40, 40, c, device=device) for c in (3, 1, 1, 3)]

    def run(shared: bool):
        m = meshes.clone().requires_grad_(True)
        out = render_mesh(m, faces, cams, vertex_colors=colors, mesh_index=index) if shared else render_mesh(m[index], faces, cams, vertex_colors=colors)
        loss = sum((o * w).sum() for o, w in zip((out.rgb, out.mask, out.depth, out.normal), g))
        loss.backward()
        return out, m.grad

    a, ga = run(True)
    b, gb = run(False)
    for x, y in zip((a.rgb, a.mask, a.depth, a.normal, a.rast), (b.rgb, b.mask, b.depth, b.normal, b.rast)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    torch.testing.assert_close(ga, gb, rtol=1e-4, atol=1e-5)  # summation order differs
    with pytest.raises(ValueError, match="mesh_index"):
        render_mesh(meshes, faces, cams, mesh_index=index[:3])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("lead", [(), (3,), (2, 2)])
def test_vertex_normals_warp_matches_torch_twin(device, lead):
    """The Warp kernels (sum of face normals and its adjoint) against the torch twin: values and
    gradients to float rounding, any leading batch dims, int32 or int64 faces; a vertex without
    faces has normal 0 and gradient 0."""
    from havefun.render.mesh_renderer import vertex_normals_ref

    verts, faces = _icosphere(2)
    gen = torch.Generator().manual_seed(0)
    x = (verts + 0.05 * torch.randn(*lead, *verts.shape, generator=gen)).to(device)
    x = torch.cat([x, torch.zeros(*lead, 1, 3, device=device)], -2)  # an isolated vertex
    g = torch.randn(x.shape, generator=gen).to(device)
    out = []
    for backend, f in (("warp", faces), ("torch", faces), ("warp", faces.long())):  # (torch: the default)
        xi = x.clone().requires_grad_(True)
        n = vertex_normals(xi, f.to(device), backend=backend)
        (n * g).sum().backward()
        out.append((n.detach(), xi.grad))
    for n, gr in out[1:]:
        torch.testing.assert_close(out[0][0], n, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(out[0][1], gr, rtol=1e-4, atol=1e-4)
    assert float(out[0][0][..., -1, :].abs().max()) == 0.0 and float(out[0][1][..., -1, :].abs().max()) == 0.0
    torch.testing.assert_close(out[0][0], vertex_normals_ref(x, faces.to(device)), rtol=1e-5, atol=1e-5)


def test_vertex_normals_warp_gradcheck_and_errors():
    from havefun.render.mesh_renderer import _FaceNormalAccFn

    verts, faces = _icosphere(1)
    x = (verts.double() + 0.05 * torch.randn(verts.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1)))
    assert torch.autograd.gradcheck(lambda v: _FaceNormalAccFn.apply(v, faces), (x[None].requires_grad_(True),), eps=1e-6, atol=1e-6)
    assert torch.autograd.gradcheck(lambda v: vertex_normals(v, faces, backend="warp"), (x.clone().requires_grad_(True),), eps=1e-6, atol=1e-5)
    with pytest.raises(IndexError, match=r"vertex_normals\(\): face indices must be in \[0, 1\]"):
        vertex_normals(torch.zeros(2, 3), torch.tensor([[0, 1, 2]], dtype=torch.int32), backend="warp")
    with pytest.raises(ValueError, match="backend must be"):
        vertex_normals(x, faces, backend="cuda")
