"""Mesh topology statistics (havefun.geometry.meshstats) and the SDF residual / band of DMTet."""

import numpy as np
import pytest
import torch

from havefun.geometry import DMTet, require_nonempty
from havefun.geometry._synthetic import capsule_mesh
from havefun.geometry.meshstats import component_labels, mesh_topology


def _tetrahedron(offset=0.0):
    v = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float32) + offset
    f = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=torch.int32)
    return v, f


def _torus(n=12, m=8):
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    u, w = 2 * np.pi * i / n, 2 * np.pi * j / m
    v = np.stack([(2 + np.cos(w)) * np.cos(u), (2 + np.cos(w)) * np.sin(u), np.sin(w)], -1).reshape(-1, 3)
    idx = lambda a, b: (a % n) * m + (b % m)  # noqa: E731
    faces = []
    for a in range(n):
        for b in range(m):
            faces += [[idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)], [idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)]]
    return torch.tensor(v, dtype=torch.float32), torch.tensor(faces, dtype=torch.int32)


def test_topology_of_closed_meshes():
    v, f = _tetrahedron()
    t = mesh_topology(v, f)
    assert t["components"] == 1 and t["boundary_edges"] == 0 and t["nonmanifold_edges"] == 0
    assert t["watertight"] and t["genus"] == 0 and t["largest_component_face_share"] == 1.0
    v, f = _torus()
    t = mesh_topology(v, f)
    assert t["components"] == 1 and t["watertight"] and t["genus"] == 1


def test_topology_counts_fragments_and_holes():
    v1, f1 = _tetrahedron()
    v2, f2 = _torus()
    v = torch.cat([v2, v1 + 10, v1 + 20])
    f = torch.cat([f2, f1 + v2.shape[0], f1 + v2.shape[0] + 4])
    t = mesh_topology(v, f)
    assert t["components"] == 3 and t["watertight"]
    assert t["genus"] == 1  # of the largest component (the torus)
    assert t["largest_component_face_share"] == pytest.approx(f2.shape[0] / f.shape[0])
    lab = component_labels(f, v.shape[0])
    assert len(np.unique(lab)) == 3 and (lab[: v2.shape[0]] == 0).all()
    # a hole: drop one face of the tetrahedron -> 3 boundary edges in 1 loop, not watertight, a disc (genus 0)
    t = mesh_topology(*_tetrahedron()[:1], _tetrahedron()[1][:3])
    assert t["boundary_edges"] == 3 and t["boundary_loops"] == 1 and not t["watertight"] and t["genus"] == 0
    # a torus with one face removed: one loop, genus 1; with two far-apart faces removed: two loops
    tv, tf = _torus()
    t = mesh_topology(tv, tf[1:])
    assert (t["boundary_loops"], t["genus"]) == (1, 1)
    t = mesh_topology(tv, torch.cat([tf[1:40], tf[41:]]))
    assert (t["boundary_loops"], t["genus"]) == (2, 1)
    # a bowtie (two triangles sharing only a vertex): its boundary is not a simple loop -> genus undefined
    bv = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], dtype=torch.float32)
    t = mesh_topology(bv, torch.tensor([[0, 1, 2], [0, 3, 4]], dtype=torch.int32))
    assert t["genus"] == -1 and t["boundary_edges"] == 6
    t = mesh_topology(torch.zeros(0, 3), torch.zeros(0, 3, dtype=torch.int32))
    assert t["components"] == 0 and not t["watertight"]


def test_template_extraction_is_one_watertight_component():
    verts, faces = capsule_mesh()
    dm = DMTet.from_mesh(verts, faces, grid="24")
    m = require_nonempty(dm())
    t = mesh_topology(m.verts, m.faces)
    assert t["components"] == 1 and t["watertight"] and t["genus"] == 0


def test_sdf_residual_and_band():
    verts, faces = capsule_mesh()
    dm = DMTet.from_mesh(verts, faces, grid="16")
    torch.testing.assert_close(dm.sdf_init, dm.sdf.detach())
    assert float(dm.sdf_residual_cells().detach().abs().max()) == 0.0
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        dm.sdf.add_(torch.randn(dm.sdf.shape, generator=gen) * 3 * dm.cell_size)
    r = dm.sdf_residual_cells()
    assert r.requires_grad and float(r.abs().max()) > 2
    dm.clamp_sdf_(1.5)
    r = dm.sdf_residual_cells().detach()
    assert float(r.abs().max()) <= 1.5 + 1e-4
    # vertices further than the band from the initial surface kept their sign
    far = dm.sdf_init.abs() > 1.5 * dm.cell_size + 1e-6
    assert bool((torch.sign(dm.sdf.detach()[far]) == torch.sign(dm.sdf_init[far])).all())
    with pytest.raises(ValueError, match="band_cells must be > 0"):
        dm.clamp_sdf_(0)
