import pytest
import torch
import torch.nn.functional as F

from geom_helpers import DEVICES
from havefun.geometry import bcc_grid, laplacian_normal_loss, marching_tets, sdf_reg_loss, vertex_normals
from havefun.geometry._synthetic import icosphere
from havefun.geometry.regularizers import laplacian_normal_loss_ref, uniform_laplacian_apply


def _sdf_reg_masked(sdf, edges):
    """nvdiffrec-style formula with boolean masking (the reference)."""
    s = sdf[edges.long()]
    mask = (s[:, 0] >= 0) != (s[:, 1] >= 0)
    s = s[mask]
    if s.shape[0] == 0:
        return sdf.sum() * 0
    return (F.binary_cross_entropy_with_logits(s[:, 0], (s[:, 1] >= 0).float(), reduction="sum")
            + F.binary_cross_entropy_with_logits(s[:, 1], (s[:, 0] >= 0).float(), reduction="sum")) / s.shape[0]


def test_sdf_reg_loss_cpu_path_matches_reference():
    """The CPU path (sign-changing edges selected, then differentiated) against the masked
    reference: value and gradient to float rounding; no flip -> exactly 0 with zero gradient; an
    in-place edit of the edges is seen (the cached edge columns are keyed by tensor version)."""
    grid = bcc_grid(4, cache=False)
    gen = torch.Generator().manual_seed(1)
    sdf = (0.05 * torch.randn(grid.num_verts, generator=gen)).requires_grad_()
    edges = grid.edges.to(torch.int32).clone()
    loss = sdf_reg_loss(sdf, edges)
    ref_sdf = sdf.detach().clone().requires_grad_()
    ref = _sdf_reg_masked(ref_sdf, edges)
    torch.testing.assert_close(loss, ref)
    loss.backward()
    ref.backward()
    torch.testing.assert_close(sdf.grad, ref_sdf.grad)
    flat = torch.ones(grid.num_verts, requires_grad=True)
    zero = sdf_reg_loss(flat, edges)
    zero.backward()
    assert float(zero) == 0.0 and float(flat.grad.abs().sum()) == 0.0
    edges[:, 1] = edges[:, 0]  # no edge changes sign any more
    assert float(sdf_reg_loss(sdf.detach(), edges)) == 0.0


@pytest.mark.parametrize("device", DEVICES)
def test_sdf_reg_loss(device):
    grid = bcc_grid(3, cache=False).to(device)
    gen = torch.Generator().manual_seed(0)
    sdf = torch.randn(grid.num_verts, generator=gen).to(device).requires_grad_()
    loss = sdf_reg_loss(sdf, grid.edges)
    torch.testing.assert_close(loss, _sdf_reg_masked(sdf, grid.edges))
    loss.backward()
    assert float(sdf.grad.abs().sum()) > 0
    # no sign change -> 0; sharper crossings (larger |s|) cost more than soft ones
    assert float(sdf_reg_loss(torch.ones(grid.num_verts, device=device), grid.edges)) == 0.0
    soft = sdf_reg_loss(0.1 * sdf.detach(), grid.edges)
    sharp = sdf_reg_loss(10 * sdf.detach(), grid.edges)
    assert float(sharp) > float(soft)
    # descending the loss reduces the number of sign-changing edges' "sharpness"
    assert float(sdf_reg_loss(sdf.detach() - 0.1 * sdf.grad, grid.edges)) < float(loss.detach())


@pytest.mark.parametrize("device", DEVICES)
def test_laplacian_normal_loss(device):
    verts, faces = icosphere(3)
    verts, faces = verts.to(device), faces.to(device)
    smooth = laplacian_normal_loss(verts, faces)
    noisy_verts = verts + 0.02 * torch.randn(verts.shape, generator=torch.Generator().manual_seed(1)).to(device)
    noisy = laplacian_normal_loss(noisy_verts, faces)
    assert float(smooth) < 0.01 and float(noisy) > 10 * float(smooth)
    torch.testing.assert_close(noisy, laplacian_normal_loss_ref(noisy_verts, faces))
    v = noisy_verts.clone().requires_grad_()
    laplacian_normal_loss(v, faces).backward()
    assert torch.isfinite(v.grad).all() and float(v.grad.abs().sum()) > 0
    # smoothing along the gradient lowers it
    with torch.no_grad():
        stepped = v - 1e-4 * v.grad / v.grad.norm(dim=-1).max()
    assert float(laplacian_normal_loss(stepped, faces)) < float(noisy)


def test_laplacian_on_a_plane_is_zero():
    n = 5
    ii, jj = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    verts = torch.stack([ii.flatten().float(), jj.flatten().float(), torch.zeros(n * n)], -1)
    idx = (ii * n + jj)[:-1, :-1].flatten()
    faces = torch.cat([torch.stack([idx, idx + n, idx + 1], -1), torch.stack([idx + 1, idx + n, idx + n + 1], -1)])
    assert float(laplacian_normal_loss(verts, faces)) == pytest.approx(0.0, abs=1e-12)
    torch.testing.assert_close(vertex_normals(verts, faces), torch.tensor([0.0, 0.0, 1.0]).expand(n * n, 3))
    # the uniform Laplacian of the coordinates vanishes at interior vertices of a regular grid
    lap = uniform_laplacian_apply(verts, faces)
    interior = ((ii > 0) & (ii < n - 1) & (jj > 0) & (jj < n - 1)).flatten()
    torch.testing.assert_close(lap[interior], torch.zeros(int(interior.sum()), 3))


@pytest.mark.parametrize("device", DEVICES)
def test_on_marching_tets_mesh(device):
    grid = bcc_grid(12, cache=False).to(device)
    sdf = (grid.verts.norm(dim=-1) - 0.3).requires_grad_()
    mesh = marching_tets(grid.verts, sdf, grid)
    normals = vertex_normals(mesh.verts, mesh.faces)
    radial = mesh.verts.detach() / mesh.verts.detach().norm(dim=-1, keepdim=True)
    assert float((normals.detach() * radial).sum(-1).min()) > 0.9  # outward
    loss = laplacian_normal_loss(mesh.verts, mesh.faces)
    loss.backward()
    assert torch.isfinite(loss) and float(sdf.grad.abs().sum()) > 0
    empty = marching_tets(grid.verts, torch.ones(grid.num_verts, device=device), grid)
    assert float(laplacian_normal_loss(empty.verts, empty.faces)) == 0.0


def test_errors():
    with pytest.raises(ValueError, match=r"sdf_reg_loss\(\): sdf must be a float tensor of shape \[Nv\], got torch.float32 \(3, 1\)"):
        sdf_reg_loss(torch.zeros(3, 1), torch.zeros(2, 2, dtype=torch.int32))
    with pytest.raises(ValueError, match=r"sdf_reg_loss\(\): edges must be an integer tensor of shape \[E, 2\]"):
        sdf_reg_loss(torch.zeros(3), torch.zeros(2, 2))
    with pytest.raises(ValueError, match=r"laplacian_normal_loss\(\): faces must be an integer tensor of shape \[F, 3\]"):
        laplacian_normal_loss(torch.zeros(3, 3), torch.zeros(1, 3))
    with pytest.raises(ValueError, match=r"vertex_normals\(\): verts must be a float tensor of shape \[V, 3\]"):
        vertex_normals(torch.zeros(3, 2), torch.zeros(1, 3, dtype=torch.int64))
