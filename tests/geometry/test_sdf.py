import math

import pytest
import torch

from geom_helpers import DEVICES
from havefun.geometry import TemplateMesh, mesh_sdf, mesh_sdf_ref
from havefun.geometry._synthetic import capsule_mesh, icosphere
from havefun.geometry.sdf import closest_point_on_triangles_ref, winding_number_ref


def _points(n, seed, scale=0.5, centre=(0.5, 0.0, 0.0)):
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=gen) - 0.5) * 2 * scale * torch.tensor([1.4, 1.0, 1.0]) + torch.tensor(centre)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("sign", ["winding", "raycast"])
def test_matches_reference(device, sign):
    verts, faces = capsule_mesh(n_around=12, n_cap=3, n_body=6)
    pts = _points(400, seed=0, scale=0.25)
    ref = mesh_sdf_ref(pts.double(), verts.double(), faces)
    out = mesh_sdf(pts.to(device), verts.to(device), faces.to(device), sign=sign).cpu()
    assert out.dtype == torch.float32 and out.shape == (400,)
    torch.testing.assert_close(out.abs(), ref.abs().float(), atol=1e-5, rtol=1e-5)
    far = ref.abs() > 1e-3  # signs agree away from the surface
    assert torch.equal(torch.sign(out[far]), torch.sign(ref[far]).float())
    assert int((ref < 0).sum()) > 40 and int((ref > 0).sum()) > 40


@pytest.mark.parametrize("device", DEVICES)
def test_sphere_distance_and_sign(device):
    r = 0.8
    verts, faces = icosphere(3, radius=r)
    pts = torch.randn(300, 3, generator=torch.Generator().manual_seed(1)) * 0.7
    out = mesh_sdf(pts.to(device), verts.to(device), faces.to(device)).cpu()
    # the icosphere is inscribed in the sphere: chord error below 1 % of r
    torch.testing.assert_close(out, pts.norm(dim=-1) - r, atol=0.01 * r, rtol=0)
    assert float(mesh_sdf(torch.zeros(1, 3, device=device), verts.to(device), faces.to(device))) == pytest.approx(-r, abs=0.01)


@pytest.mark.parametrize("device", DEVICES)
def test_winding_tolerates_holes(device):
    """An open capsule (one cap removed, like the hand's wrist) still has a negative inside."""
    verts, faces = capsule_mesh(n_around=16, n_cap=4, n_body=8)
    keep = verts[faces].mean(1)[:, 0] > 0.08  # drop the -X cap
    faces = faces[keep]
    pts = torch.tensor([[0.5, 0.0, 0.0], [0.3, 0.05, 0.02], [0.9, 0.0, 0.0], [0.5, 0.4, 0.0], [-0.3, 0.0, 0.0]])
    out = mesh_sdf(pts.to(device), verts.to(device), faces.to(device), sign="winding").cpu()
    assert out[:3].lt(0).all() and out[3:].gt(0).all()
    w = winding_number_ref(pts.double(), verts.double(), faces)
    assert bool((w[:3] > 0.5).all() and (w[3:] < 0.5).all())


@pytest.mark.parametrize("device", DEVICES)
def test_template_mesh_cache_and_update(device):
    verts, faces = capsule_mesh(n_around=12, n_cap=3, n_body=6)
    tm = TemplateMesh(verts.to(device), faces.to(device))
    m1 = tm.wp_mesh(device)
    assert tm.wp_mesh(device) is m1  # built once
    assert tm.wp_mesh(device, winding_number=True) is not m1
    pts = _points(50, seed=2).to(device)
    before = mesh_sdf(pts, mesh=tm)
    shift = torch.tensor([0.05, -0.02, 0.01], device=device)
    tm.update(verts.to(device) + shift)
    after = mesh_sdf(pts + shift, mesh=tm)
    torch.testing.assert_close(after, before, atol=1e-5, rtol=0)
    torch.testing.assert_close(tm.verts(device), verts.to(device) + shift)
    assert tm.faces(device).dtype == torch.int32 and "TemplateMesh(verts=" in repr(tm)
    with pytest.raises(ValueError, match=r"TemplateMesh.update\(\): verts must have shape \(\d+, 3\)"):
        tm.update(verts[:10])


def test_closest_point_reference_regions():
    a, b, c = torch.tensor([[0.0, 0, 0]]), torch.tensor([[1.0, 0, 0]]), torch.tensor([[0.0, 1, 0]])
    p = torch.tensor([[0.2, 0.2, 1.0], [-1.0, -1.0, 0.0], [2.0, -0.1, 0.0], [-0.1, 3.0, 0.0], [0.5, -1.0, 0.0], [-1.0, 0.5, 0.0], [1.0, 1.0, 0.0]])
    closest, bary = closest_point_on_triangles_ref(p, a, b, c)
    expect = torch.tensor([[0.2, 0.2, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0, 0], [0, 0.5, 0], [0.5, 0.5, 0]])
    torch.testing.assert_close(closest[:, 0], expect)
    torch.testing.assert_close(bary.sum(-1), torch.ones(7, 1))
    assert math.isclose(float(bary[1, 0, 0]), 1.0)


def test_errors():
    verts, faces = capsule_mesh(n_around=8, n_cap=2, n_body=2)
    with pytest.raises(ValueError, match=r"mesh_sdf\(\): points must be a float tensor of shape \[N, 3\], got torch.float32 \(4,\)"):
        mesh_sdf(torch.zeros(4), verts, faces)
    with pytest.raises(ValueError, match=r"mesh_sdf\(\): sign must be 'winding' or 'raycast'"):
        mesh_sdf(torch.zeros(4, 3), verts, faces, sign="parity")
    with pytest.raises(ValueError, match=r"mesh_sdf\(\): give verts and faces"):
        mesh_sdf(torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"TemplateMesh\(\): faces must be an int32/int64 tensor of shape \[F, 3\], got torch.float32"):
        TemplateMesh(verts, faces.float())
    with pytest.raises(ValueError, match=r"TemplateMesh\(\): verts must be a float tensor of shape \[V, 3\]"):
        TemplateMesh(verts[:, :2], faces)
    with pytest.raises(TypeError, match=r"mesh_sdf\(\): mesh must be a TemplateMesh"):
        mesh_sdf(torch.zeros(4, 3), mesh="capsule")
