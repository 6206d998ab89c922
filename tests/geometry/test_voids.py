"""Enclosed voids and detached inside regions of a tet grid's SDF (havefun.geometry.voids), and the DMTet's
extraction without them."""

import pytest
import torch

from geom_helpers import DEVICES
from havefun.geometry import DMTet, bcc_grid, fit_grid, grid_boundary, marching_tets, tet_grid
from havefun.geometry.voids import detached_inside, enclosed_outside
from havefun.geometry.meshstats import mesh_topology


def _reference(sdf, edges, boundary):
    """scipy's connected components of the outside vertices; those in no component with a boundary vertex."""
    import numpy as np
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    out = (sdf >= 0).cpu().numpy()
    e = edges.long().cpu().numpy()
    e = e[out[e[:, 0]] & out[e[:, 1]]]
    n = out.shape[0]
    _, lab = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
    exterior = np.unique(lab[boundary.cpu().numpy() & out])
    return torch.from_numpy(out & ~np.isin(lab, exterior))


def _shell(grid, r_in=0.25, r_out=0.6):
    """The SDF of a hollow ball: solid between r_in and r_out, a void inside r_in."""
    r = grid.verts.norm(dim=-1)
    return torch.maximum(r - r_out, r_in - r)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_scipy_on_random_fields(device, seed):
    gen = torch.Generator().manual_seed(seed)
    grid = fit_grid(bcc_grid(12, cache=False), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    # mostly inside with outside specks: many small enclosed regions, and the exterior around them
    sdf = (torch.rand(grid.num_verts, generator=gen) - 0.85).to(device)
    sdf[grid_boundary(grid.verts)] = 1.0
    boundary = grid_boundary(grid.verts)
    got = enclosed_outside(sdf, grid.edges, boundary)
    want = _reference(sdf, grid.edges, boundary)
    assert got.device == sdf.device and got.dtype == torch.bool
    assert int(want.sum()) > 10, "the field should have enclosed outside vertices"
    assert torch.equal(got.cpu(), want)


def _reference_islands(sdf, edges):
    """scipy's connected components of the inside vertices; those outside the one with the most vertices."""
    import numpy as np
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    ins = (sdf < 0).cpu().numpy()
    e = edges.long().cpu().numpy()
    e = e[ins[e[:, 0]] & ins[e[:, 1]]]
    n = ins.shape[0]
    _, lab = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False)
    largest = np.bincount(lab[ins]).argmax()
    return torch.from_numpy(ins & (lab != largest))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detached_inside_matches_scipy_on_random_fields(device, seed):
    gen = torch.Generator().manual_seed(seed)
    grid = fit_grid(bcc_grid(12, cache=False), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    # one solid ball with inside specks scattered around it: many small islands
    sdf = torch.where(torch.rand(grid.num_verts, generator=gen) < 0.12, -1.0, 1.0).to(device)
    sdf = torch.minimum(sdf, grid.verts.norm(dim=-1) - 0.5)
    got = detached_inside(sdf, grid.edges)
    want = _reference_islands(sdf, grid.edges)
    assert got.device == sdf.device and got.dtype == torch.bool
    assert int(want.sum()) > 10, "the field should have detached inside vertices"
    assert torch.equal(got.cpu(), want)
    # nothing inside, or one region: nothing detached
    assert not bool(detached_inside(torch.ones_like(sdf), grid.edges).any())
    assert not bool(detached_inside(grid.verts.norm(dim=-1) - 0.5, grid.edges).any())


@pytest.mark.parametrize("device", DEVICES)
def test_dmtet_drops_islands_on_request(device):
    grid = fit_grid(tet_grid("24"), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    dm = DMTet(grid).to(device)
    big = grid.verts.norm(dim=-1) - 0.5
    speck = (grid.verts - torch.tensor([0.8, 0.0, 0.0], device=device)).norm(dim=-1) - 0.12  # a blob beside the ball
    with torch.no_grad():
        dm.sdf.copy_(torch.minimum(big, speck))
    plain, dropped = dm(), dm(drop_islands=True)
    assert mesh_topology(plain.verts, plain.faces)["components"] == 2
    top = mesh_topology(dropped.verts, dropped.faces)
    assert top["components"] == 1 and top["watertight"]
    assert float(dropped.verts[:, 0].detach().max()) < 0.6  # the blob (x 0.68-0.92) is gone, the ball (r 0.5) stays
    # the ball is the plain extraction's: the same vertices, less the blob's
    keep = plain.verts[:, 0].detach() < 0.6
    torch.testing.assert_close(torch.sort(dropped.verts[:, 0]).values, torch.sort(plain.verts[keep, 0]).values)
    dropped.verts.square().sum().backward()
    assert float(dm.sdf.grad.abs().sum()) > 0
    # with the ball alone both extractions are the same mesh
    with torch.no_grad():
        dm.sdf.copy_(big)
    a, b = dm(), dm(drop_islands=True, fill_voids=True)
    assert torch.equal(a.faces, b.faces) and torch.equal(a.verts, b.verts)


def test_grid_boundary_is_the_box_faces():
    grid = fit_grid(bcc_grid(4, cache=False), [-1, -1, -1], [1, 1, 1], margin=0.0)
    b = grid_boundary(grid.verts)
    lo, hi = grid.verts.min(0).values, grid.verts.max(0).values
    on_face = ((grid.verts - lo).abs() < 1e-6).any(1) | ((grid.verts - hi).abs() < 1e-6).any(1)
    assert torch.equal(b, on_face)
    # a 4-cell BCC box: 5^3 corners, of which 3^3 are interior; the cell centres are all interior, and the 6 * 4^2
    # boundary face centres are on it
    assert int(b.sum()) == 5**3 - 3**3 + 6 * 4**2


@pytest.mark.parametrize("device", DEVICES)
def test_hollow_ball(device):
    grid = fit_grid(tet_grid("24"), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    sdf = _shell(grid)
    void = enclosed_outside(sdf, grid.edges, grid_boundary(grid.verts))
    inner = grid.verts.norm(dim=-1) <= 0.25
    assert torch.equal(void, inner & (sdf >= 0))
    # no void in a solid ball, and none when the shell has a hole to the outside
    assert not bool(enclosed_outside(grid.verts.norm(dim=-1) - 0.6, grid.edges, grid_boundary(grid.verts)).any())
    holed = torch.where(grid.verts[:, 0] > 0.1, torch.ones_like(sdf), sdf)  # cut along x: the void opens
    assert not bool(enclosed_outside(holed, grid.edges, grid_boundary(grid.verts)).any())


@pytest.mark.parametrize("device", DEVICES)
def test_dmtet_fills_voids_on_request(device):
    grid = fit_grid(tet_grid("24"), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    dm = DMTet(grid).to(device)
    with torch.no_grad():
        dm.sdf.copy_(_shell(grid))
    plain = dm()
    filled = dm(fill_voids=True)
    assert mesh_topology(plain.verts, plain.faces)["components"] == 2  # the ball and its cavity's wall
    top = mesh_topology(filled.verts, filled.faces)
    assert top["components"] == 1 and top["watertight"] and top["genus"] == 0
    # the outer surface is the same mesh: the faces of the filled extraction are those of the plain one
    # whose vertices lie outside the void
    outer = plain.verts.norm(dim=-1) > 0.4
    keep = outer[plain.faces.long()].all(1)
    assert filled.num_faces == int(keep.sum())
    torch.testing.assert_close(torch.sort(filled.verts.norm(dim=-1)).values, torch.sort(plain.verts[outer].norm(dim=-1)).values)
    # gradients still reach the SDF through the filled extraction
    filled.verts.square().sum().backward()
    assert dm.sdf.grad is not None and float(dm.sdf.grad.abs().sum()) > 0
    # without a void the two extractions are the same mesh
    with torch.no_grad():
        dm.sdf.copy_(grid.verts.norm(dim=-1) - 0.6)
    a, b = dm(), dm(fill_voids=True)
    assert torch.equal(a.faces, b.faces) and torch.equal(a.verts, b.verts)
    # the reference backend agrees
    ref = marching_tets(dm.deformed_verts(), dm.sdf, dm.grid, backend="torch")
    assert ref.num_faces == a.num_faces


def test_errors():
    grid = bcc_grid(2, cache=False)
    sdf = torch.zeros(grid.num_verts)
    b = grid_boundary(grid.verts)
    with pytest.raises(ValueError, match=r"enclosed_outside\(\): sdf"):
        enclosed_outside(sdf[None], grid.edges, b)
    with pytest.raises(ValueError, match=r"enclosed_outside\(\): edges"):
        enclosed_outside(sdf, grid.edges[:, 0], b)
    with pytest.raises(ValueError, match=r"enclosed_outside\(\): boundary"):
        enclosed_outside(sdf, grid.edges, b.float())
    with pytest.raises(ValueError, match=r"detached_inside\(\): sdf"):
        detached_inside(sdf[None], grid.edges)
    with pytest.raises(ValueError, match=r"detached_inside\(\): edges"):
        detached_inside(sdf - 1, grid.edges[:, 0])
    with pytest.raises(ValueError, match=r"grid_boundary\(\): verts"):
        grid_boundary(grid.verts[:, :2])
