import os

import numpy as np
import pytest
import torch

from havefun.geometry.tetgrid import BASE_TET_EDGES, GRID_PRESETS, TetGrid, bcc_grid, cache_dir, fit_grid, tet_grid


def _expected_counts(res):
    nx, ny, nz = res
    verts = (nx + 1) * (ny + 1) * (nz + 1) + nx * ny * nz + 2 * (ny * nz + nx * nz + nx * ny)
    tets = 4 * ((nx + 1) * ny * nz + (ny + 1) * nx * nz + (nz + 1) * nx * ny)
    return verts, tets


@pytest.mark.parametrize("res", [1, 2, 3, (2, 3, 1), (1, 1, 4)])
def test_counts_volumes_orientation(res):
    g = bcc_grid(res, cache=False)
    r = (res,) * 3 if isinstance(res, int) else res
    assert g.res == r
    assert (g.num_verts, g.num_tets) == _expected_counts(r)
    v = g.verts.double()[g.tets.long()]
    vol = torch.linalg.det(torch.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], v[:, 3] - v[:, 0]], 1)) / 6
    assert bool((vol > 0).all()), "every tet must be positively oriented"
    # space filling: the tets tile the box exactly
    box = np.prod(r) * g.cell_size**3
    assert vol.sum().item() == pytest.approx(box, rel=1e-6)
    lo, hi = g.bounds()
    torch.testing.assert_close(hi - lo, torch.tensor(r, dtype=torch.float32) * g.cell_size)
    assert float((hi - lo).max()) == pytest.approx(1.0)
    torch.testing.assert_close((hi + lo) / 2, torch.zeros(3), atol=1e-6, rtol=0)


@pytest.mark.parametrize("res", [2, (3, 2, 2)])
def test_conforming(res):
    """Every triangle is shared by exactly two tets, except boundary ones (one tet, on the box)."""
    g = bcc_grid(res, cache=False)
    t = g.tets.long()
    tris = torch.cat([t[:, [0, 1, 2]], t[:, [0, 1, 3]], t[:, [0, 2, 3]], t[:, [1, 2, 3]]])
    tris = torch.sort(tris, 1).values
    uniq, counts = torch.unique(tris, dim=0, return_counts=True)
    assert set(counts.tolist()) <= {1, 2}
    lo, hi = g.bounds()
    bnd = g.verts[uniq[counts == 1]]  # [Fb, 3 corners, 3]
    on_plane = ((bnd - lo).abs() < 1e-6).all(1) | ((bnd - hi).abs() < 1e-6).all(1)  # [Fb, 3 axes]
    assert bool(on_plane.any(1).all()), "single-tet triangles must lie on the box boundary"
    r = (res,) * 3 if isinstance(res, int) else res
    squares = 2 * (r[1] * r[2] + r[0] * r[2] + r[0] * r[1])
    assert int((counts == 1).sum()) == 4 * squares


def test_edges_and_tet_edges():
    g = bcc_grid((2, 3, 2), cache=False)
    e = g.edges.long()
    assert bool((e[:, 0] < e[:, 1]).all())
    key = e[:, 0] * g.num_verts + e[:, 1]
    assert bool((key[1:] > key[:-1]).all()), "edges must be unique and lexicographically sorted"
    t = g.tets.long()
    for k, (a, b) in enumerate(BASE_TET_EDGES):
        pair = torch.sort(t[:, [a, b]], 1).values
        torch.testing.assert_close(e[g.tet_edges[:, k].long()], pair)
    # every edge is used by some tet
    assert torch.unique(g.tet_edges).numel() == g.num_edges
    assert g.verts.dtype == torch.float32 and g.tets.dtype == torch.int32
    assert g.edges.dtype == torch.int32 and g.tet_edges.dtype == torch.int32


def test_paper_preset_density():
    """'paper' is the BCC cube of 50 cells: 272,651 vertices, 1,530,000 tets (paper: 277,410 / 1,524,684)."""
    n = GRID_PRESETS["paper"]
    verts, tets = _expected_counts((n, n, n))
    assert abs(verts / 277_410 - 1) < 0.02 and abs(tets / 1_524_684 - 1) < 0.005


def test_cache_roundtrip(tmp_path, monkeypatch):
    monkeypatch.setenv("HAVEFUN_CACHE_DIR", str(tmp_path))
    assert cache_dir() == tmp_path / "tetgrid"
    g1 = tet_grid("16")
    files = os.listdir(tmp_path / "tetgrid")
    assert files == ["bcc_16x16x16_v1.npz"], files  # no temp files left behind
    g2 = tet_grid("16")
    for name in ("verts", "tets", "edges", "tet_edges"):
        assert torch.equal(getattr(g1, name), getattr(g2, name))
    assert g2.res == (16, 16, 16) and g2.cell_size == pytest.approx(1 / 16)
    # a corrupt cache file is regenerated
    (tmp_path / "tetgrid" / "bcc_16x16x16_v1.npz").write_bytes(b"garbage")
    g3 = tet_grid("16")
    assert torch.equal(g3.tets, g1.tets)
    assert torch.equal(bcc_grid(16, cache=False).tets, g1.tets)


def test_fit_grid():
    g = bcc_grid(4, cache=False)
    lo, hi = torch.tensor([0.0, -1.0, 2.0]), torch.tensor([1.0, 3.0, 2.5])
    f = fit_grid(g, lo, hi, margin=0.1)
    flo, fhi = f.bounds()
    # longest side (y: 4) plus 10 % on each side, centred on the box
    assert float((fhi - flo).max()) == pytest.approx(4 * 1.2, rel=1e-6)
    torch.testing.assert_close((flo + fhi) / 2, (lo + hi) / 2)
    assert bool((flo <= lo).all() and (fhi >= hi).all())
    assert f.cell_size == pytest.approx(4 * 1.2 / 4)
    assert f.tets is g.tets  # topology shared
    assert "TetGrid(res=(4, 4, 4)" in repr(f)


def test_to_device(device):
    g = bcc_grid(2, cache=False).to(device)
    assert g.verts.device.type == device.type and g.tets.device.type == device.type and g.device.type == device.type


def test_errors():
    with pytest.raises(ValueError, match=r"tet_grid\(\): unknown grid preset 'huge'"):
        tet_grid("huge")
    with pytest.raises(ValueError, match=r"bcc_grid\(\): res must be >= 1"):
        bcc_grid(0, cache=False)
    with pytest.raises(TypeError, match=r"bcc_grid\(\): res must be an int or 3 ints"):
        bcc_grid((2, 2), cache=False)
    g = bcc_grid(2, cache=False)
    with pytest.raises(ValueError, match=r"fit_grid\(\): margin must be a float >= 0"):
        fit_grid(g, [0, 0, 0], [1, 1, 1], margin=-1)
    with pytest.raises(ValueError, match=r"fit_grid\(\): empty bounding box"):
        fit_grid(g, [0, 0, 0], [0, 0, 0])
    with pytest.raises(TypeError, match=r"fit_grid\(\): grid must be a TetGrid"):
        fit_grid("16", [0, 0, 0], [1, 1, 1])
    assert isinstance(g, TetGrid)


def test_box_grid():
    from havefun.geometry import box_grid

    lo, hi = torch.tensor([-0.5, -0.8, -0.1]), torch.tensor([0.5, 0.8, 0.3])
    g = box_grid(lo, hi, 10, margin=0.1, cache=False)
    # extents with the margin: 1.32, 1.92, 0.72 -> cells 7, 10, 4 (rounded up), cubic cells
    assert g.res == (7, 10, 4)
    assert g.cell_size == pytest.approx(1.92 / 10, rel=1e-6)
    glo, ghi = g.bounds()
    assert bool((glo <= lo).all() and (ghi >= hi).all())
    torch.testing.assert_close((glo + ghi)[1] / 2, torch.tensor(0.0), atol=1e-6, rtol=0)
    assert box_grid(lo, hi, "16", cache=False).res[1] == 16
    with pytest.raises(ValueError, match=r"box_grid\(\): unknown grid preset 'x'"):
        box_grid(lo, hi, "x")
    with pytest.raises(ValueError, match=r"box_grid\(\): need a non-degenerate box"):
        box_grid(lo, lo, 10)
