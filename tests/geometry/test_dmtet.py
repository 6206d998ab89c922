import itertools
import math

import pytest
import torch

from geom_helpers import DEVICES, canonical_mesh, edge_face_counts, signed_volume
from havefun.geometry import (
    DMTet,
    EmptySurfaceError,
    TemplateMesh,
    bcc_grid,
    fit_grid,
    marching_tets,
    mesh_sdf,
    require_nonempty,
    tet_grid,
)
from havefun.geometry._dmtet_ref import (
    BASE_TET_EDGES,
    NUM_TRIANGLES,
    TRIANGLE_TABLE,
    derive_triangle_table,
    marching_tets_ref,
)
from havefun.geometry._synthetic import capsule_mesh
from havefun.geometry.tetgrid import TetGrid

BACKENDS = ["warp", "torch"]


def _single_tet_grid(verts, device):
    verts = torch.as_tensor(verts, dtype=torch.float32)
    tets = torch.tensor([[0, 1, 2, 3]], dtype=torch.int32)
    edges = torch.tensor(BASE_TET_EDGES, dtype=torch.int32)
    tet_edges = torch.arange(6, dtype=torch.int32)[None]
    return TetGrid(verts, tets, edges, tet_edges, (1, 1, 1), 1.0).to(device)


def test_triangle_table_matches_derivation():
    table, counts = derive_triangle_table()
    assert table == TRIANGLE_TABLE and counts == NUM_TRIANGLES
    # complementary cases emit the same edges with the opposite orientation
    for c in range(16):
        a, b = TRIANGLE_TABLE[c], TRIANGLE_TABLE[15 - c]
        assert sorted(x for x in a if x >= 0) == sorted(x for x in b if x >= 0)


TETS = {
    "corner": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
    "skew": [[0.1, -0.2, 0.3], [1.3, 0.2, -0.1], [0.4, 1.1, 0.2], [0.2, 0.5, 1.7]],
}


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("tet", sorted(TETS))
def test_all_16_sign_cases(device, backend, tet):
    grid = _single_tet_grid(TETS[tet], device)
    pos = grid.verts
    assert torch.linalg.det(torch.stack([pos[i] - pos[0] for i in (1, 2, 3)]).cpu().double()) > 0
    mags = torch.tensor([0.5, 1.0, 2.0, 0.25], device=device)
    for case in range(16):
        inside = torch.tensor([(case >> i) & 1 for i in range(4)], device=device).bool()
        sdf = torch.where(inside, -mags, mags)
        m = marching_tets(pos, sdf, grid, backend=backend)
        n_in = int(inside.sum())
        assert m.num_verts == n_in * (4 - n_in), f"case {case}"
        assert m.num_faces == NUM_TRIANGLES[case], f"case {case}"
        assert m.faces.dtype == torch.int32 and m.edge_verts.dtype == torch.int32
        # vertex positions: exactly Eq. 6 on each crossing edge, edges in increasing order
        crossing = [k for k, (a, b) in enumerate(BASE_TET_EDGES) if bool(inside[a]) != bool(inside[b])]
        assert m.edge_idx.tolist() == crossing
        for i, k in enumerate(crossing):
            a, b = BASE_TET_EDGES[k]
            expect = (pos[a] * sdf[b] - pos[b] * sdf[a]) / (sdf[b] - sdf[a])
            torch.testing.assert_close(m.verts[i], expect)
            assert m.edge_verts[i].tolist() == [a, b]
        # orientation: normals point from the inside vertices to the outside ones
        if m.num_faces:
            ci, co = pos[inside].mean(0), pos[~inside].mean(0)
            tri = m.verts[m.faces.long()]
            normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
            assert bool(((normal @ (co - ci)) > 0).all()), f"case {case}: inward triangle"
            if m.num_faces == 2:  # the quad: two triangles sharing a diagonal, both facing the same way
                assert len(set(m.faces.flatten().tolist())) == 4


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_zero_sdf_counts_as_outside(device, backend):
    grid = _single_tet_grid(TETS["corner"], device)
    sdf = torch.tensor([-1.0, 0.0, 0.0, 0.0], device=device)
    m = marching_tets(grid.verts, sdf, grid, backend=backend)
    assert m.num_faces == 1
    torch.testing.assert_close(m.verts, grid.verts[1:])  # the crossings sit on the zero vertices


def _random_grid_case(device, res=5, seed=0):
    gen = torch.Generator().manual_seed(seed)
    grid = bcc_grid(res, cache=False).to(device)
    pos = grid.verts + 0.2 * grid.cell_size * (torch.rand(grid.num_verts, 3, generator=gen).to(device) - 0.5)
    # a blobby field with random noise: many components and every case appear
    centre = torch.rand(4, 3, generator=gen).to(device) - 0.5
    d = (pos[:, None] - centre[None]).norm(dim=-1).min(1).values - 0.18
    sdf = d + 0.05 * torch.randn(grid.num_verts, generator=gen).to(device)
    return grid, pos, sdf


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("seed", [0, 1])
def test_warp_matches_reference(device, seed):
    grid, pos, sdf = _random_grid_case(device, seed=seed)
    w = marching_tets(pos, sdf, grid, backend="warp")
    r = marching_tets(pos, sdf, grid, backend="torch")
    assert w.num_faces > 50
    # same mesh up to ordering (canonicalised) ...
    kw, vw, fw = canonical_mesh(w.verts, w.faces, w.edge_verts)
    kr, vr, fr = canonical_mesh(r.verts, r.faces, r.edge_verts)
    assert torch.equal(kw, kr)
    torch.testing.assert_close(vw, vr)
    assert torch.equal(fw, fr)
    # ... and in fact in the same order
    assert torch.equal(w.faces, r.faces) and torch.equal(w.edge_idx, r.edge_idx)
    torch.testing.assert_close(grid.edges[w.edge_idx.long()], w.edge_verts)
    # every case was exercised
    cases = ((sdf < 0)[grid.tets.long()].long() * torch.tensor([1, 2, 4, 8], device=device)).sum(1)
    assert torch.unique(cases).numel() == 16
    # the plain reference function gives the same too
    v2, f2, ev2, ei2 = marching_tets_ref(pos, sdf, grid.tets)
    assert torch.equal(f2, r.faces) and ei2 is None and torch.equal(ev2, r.edge_verts)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_sphere_watertight_oriented(device, backend):
    r = 0.7
    grid = fit_grid(tet_grid("24"), [-1, -1, -1], [1, 1, 1], margin=0.05).to(device)
    sdf = grid.verts.norm(dim=-1) - r
    m = marching_tets(grid.verts, sdf, grid, backend=backend)
    counts, n_half, n_unique_directed = edge_face_counts(m.faces)
    assert bool((counts == 2).all()), "every edge must be shared by exactly two faces"
    assert n_unique_directed == n_half, "each directed edge once: consistent orientation"
    n_edges = counts.numel()
    assert m.num_verts - n_edges + m.num_faces == 2  # Euler characteristic of a sphere
    vol = signed_volume(m.verts, m.faces)
    assert vol == pytest.approx(4 / 3 * math.pi * r**3, rel=0.03)
    tri = m.verts[m.faces.long()]
    normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    assert bool(((normal * tri.mean(1)).sum(-1) > 0).all()), "normals must point outwards"
    torch.testing.assert_close(m.verts.norm(dim=-1), torch.full((m.num_verts,), r, device=device), atol=0.02, rtol=0)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_gradcheck_float64(device, backend):
    """Eq. 6 gradients w.r.t. vertex positions and SDF against finite differences (float64)."""
    grid = bcc_grid(2, cache=False).to(device)
    gen = torch.Generator().manual_seed(3)
    sign = torch.where(torch.rand(grid.num_verts, generator=gen) < 0.4, -1.0, 1.0)
    sdf = (sign * (0.2 + torch.rand(grid.num_verts, generator=gen))).double().to(device).requires_grad_()
    pos = grid.verts.double().clone().requires_grad_()
    assert marching_tets(pos, sdf, grid, backend=backend).num_faces > 0

    def f(p, s):
        return marching_tets(p, s, grid, backend=backend).verts

    assert torch.autograd.gradcheck(f, (pos, sdf), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("device", DEVICES)
def test_warp_backward_matches_reference(device):
    grid, pos, sdf = _random_grid_case(device, seed=4)
    pos_w, sdf_w = pos.clone().requires_grad_(), sdf.clone().requires_grad_()
    pos_r, sdf_r = pos.clone().requires_grad_(), sdf.clone().requires_grad_()
    w = marching_tets(pos_w, sdf_w, grid, backend="warp")
    r = marching_tets(pos_r, sdf_r, grid, backend="torch")
    cot = torch.randn(w.verts.shape, generator=torch.Generator().manual_seed(5)).to(device)
    (w.verts * cot).sum().backward()
    (r.verts * cot).sum().backward()
    torch.testing.assert_close(pos_w.grad, pos_r.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(sdf_w.grad, sdf_r.grad, rtol=1e-4, atol=1e-4)
    # only the positions asked for
    sdf_only = sdf.clone().requires_grad_()
    (marching_tets(pos, sdf_only, grid).verts * cot).sum().backward()
    torch.testing.assert_close(sdf_only.grad, sdf_r.grad, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_gradcheck_through_dmtet_params(device, backend):
    """Gradients reach ``sdf`` and ``deform`` (through the tanh bound) of the module."""
    grid = fit_grid(bcc_grid(2, cache=False), [-1, -1, -1], [1, 1, 1], margin=0.1)
    dm = DMTet(grid, max_disp_cells=0.25, backend=backend).to(device).double()
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        sign = torch.where(torch.rand(grid.num_verts, generator=gen) < 0.4, -1.0, 1.0).double()
        dm.sdf.copy_(sign * (0.2 + torch.rand(grid.num_verts, generator=gen).double()))
        dm.deform.copy_(torch.randn(grid.num_verts, 3, generator=gen).double())

    def f(s, d):
        verts = dm.grid_verts + dm.max_disp * torch.tanh(d)
        return marching_tets(verts, s, dm.grid, backend=backend).verts

    assert torch.autograd.gradcheck(f, (dm.sdf.detach().clone().requires_grad_(), dm.deform.detach().clone().requires_grad_()), eps=1e-6, atol=1e-6)
    mesh = dm()
    mesh.verts.square().sum().backward()
    assert dm.sdf.grad.abs().sum() > 0 and dm.deform.grad.abs().sum() > 0
    assert float(dm.deformed_verts().detach().sub(dm.grid_verts).abs().max()) <= dm.max_disp + 1e-12


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("fill", [-1.0, 1.0])
def test_empty_surface(device, backend, fill):
    grid = bcc_grid(3, cache=False).to(device)
    sdf = torch.full((grid.num_verts,), fill, device=device, requires_grad=True)
    pos = grid.verts.clone().requires_grad_()
    m = marching_tets(pos, sdf, grid, backend=backend)
    assert m.is_empty and m.num_verts == 0 and m.num_faces == 0
    assert tuple(m.verts.shape) == (0, 3) and tuple(m.faces.shape) == (0, 3)
    m.verts.sum().backward()  # a loss on an empty mesh does not crash
    assert float(sdf.grad.abs().sum()) == 0.0
    with pytest.raises(EmptySurfaceError, match=r"empty surface in step 3: the SDF has no sign change"):
        require_nonempty(m, where="step 3")
    assert issubclass(EmptySurfaceError, RuntimeError)


def test_require_nonempty_passes_through():
    grid = _single_tet_grid(TETS["corner"], "cpu")
    m = marching_tets(grid.verts, torch.tensor([-1.0, 1.0, 1.0, 1.0]), grid)
    assert require_nonempty(m) is m
    assert m.canonical is m.verts


@pytest.mark.parametrize("device", DEVICES)
def test_from_mesh_reproduces_template(device):
    """SDF initialised from a capsule: the first extracted surface is the capsule."""
    verts, faces = capsule_mesh(length=1.0, radius=0.2)
    verts, faces = verts.to(device), faces.to(device)
    dm = DMTet.from_mesh(verts, faces, grid="24", margin=0.1)
    assert dm.sdf.device.type == torch.device(device).type
    h = dm.cell_size
    assert h == pytest.approx(1.0 * 1.2 / 24, rel=1e-5)
    m = require_nonempty(dm(), where="test")
    counts, n_half, n_unique = edge_face_counts(m.faces)
    assert bool((counts == 2).all()) and n_half == n_unique
    dist = mesh_sdf(m.verts, mesh=TemplateMesh(verts, faces)).abs()
    assert float(dist.mean()) < 0.05 * h and float(dist.max()) < 0.25 * h
    assert signed_volume(m.verts, m.faces) == pytest.approx(signed_volume(verts, faces), rel=0.03)
    # negative inside: the grid vertex nearest the capsule's centre has sdf ~ -radius
    centre = torch.tensor([0.5, 0.0, 0.0], device=device)
    i = (dm.grid_verts - centre).norm(dim=-1).argmin()
    assert float(dm.sdf.detach()[i]) == pytest.approx(-0.2, abs=0.6 * h)
    assert "res=(24, 24, 24)" in repr(dm)


def test_errors():
    grid = bcc_grid(2, cache=False)
    sdf = torch.zeros(grid.num_verts)
    with pytest.raises(ValueError, match=r"marching_tets\(\): verts must be a float tensor of shape \[Nv, 3\], got torch.float32 \(4, 2\)"):
        marching_tets(torch.zeros(4, 2), sdf, grid)
    with pytest.raises(ValueError, match=r"marching_tets\(\): sdf must be a float tensor of shape \[Nv=59\]"):
        marching_tets(grid.verts, torch.zeros(5), grid)
    with pytest.raises(TypeError, match=r"marching_tets\(\): verts and sdf must share a float32 or float64 dtype"):
        marching_tets(grid.verts, sdf.double(), grid)
    with pytest.raises(ValueError, match=r"marching_tets\(\): verts must have one row per grid vertex"):
        marching_tets(torch.zeros(5, 3), torch.zeros(5), grid)
    with pytest.raises(ValueError, match=r"marching_tets\(\): backend must be 'warp' or 'torch'"):
        marching_tets(grid.verts, sdf, grid, backend="cuda")
    with pytest.raises(TypeError, match=r"marching_tets\(\): grid must be a TetGrid"):
        marching_tets(grid.verts, sdf, "16")
    with pytest.raises(ValueError, match=r"DMTet\(\): max_disp_cells must be a float > 0"):
        DMTet(grid, max_disp_cells=0)
    with pytest.raises(TypeError, match=r"DMTet\(\): grid must be a TetGrid"):
        DMTet(None)


def test_tables_are_consistent():
    for c, row in enumerate(TRIANGLE_TABLE):
        used = [x for x in row if x >= 0]
        assert len(used) == 3 * NUM_TRIANGLES[c]
        inside = [(c >> i) & 1 for i in range(4)]
        for e in used:  # only crossing edges are referenced
            a, b = BASE_TET_EDGES[e]
            assert inside[a] != inside[b]
    assert list(itertools.chain(*BASE_TET_EDGES)) == [0, 1, 0, 2, 0, 3, 1, 2, 1, 3, 2, 3]


def test_from_mesh_box_grid():
    verts, faces = capsule_mesh(length=1.0, radius=0.2)
    dm = DMTet.from_mesh(verts, faces, grid=20, shape="box", margin=0.1)
    assert dm.res == (20, 10, 10)  # cells along the capsule, half as many across
    m = require_nonempty(dm())
    assert signed_volume(m.verts, m.faces) == pytest.approx(signed_volume(verts, faces), rel=0.05)
    with pytest.raises(ValueError, match=r"DMTet.from_mesh\(\): shape must be 'cube' or 'box'"):
        DMTet.from_mesh(verts, faces, shape="sphere")
