"""The template's openings carried to a DMTet surface (havefun.geometry.openings)."""

import numpy as np
import pytest
import torch

from havefun.geometry import DMTet
from havefun.geometry._synthetic import capsule_mesh
from havefun.geometry.meshstats import mesh_topology
from havefun.geometry.openings import cap_openings, cut_openings, template_openings
from havefun.metrics import geometry_metrics


def _open_capsule(cut_x=0.75):
    """A capsule along +X (0..1, radius 0.15) with every face past ``x = cut_x`` removed: one
    boundary loop of radius 0.15 at about ``cut_x``, its outward normal +X."""
    v, f = capsule_mesh(1.0, 0.15)
    keep = v[f.long()].mean(1)[:, 0] < cut_x
    f = f[keep]
    used = torch.unique(f)
    remap = torch.full((v.shape[0],), -1, dtype=torch.long)
    remap[used] = torch.arange(used.shape[0])
    return v[used].float(), remap[f.long()].to(torch.int32)


def test_template_openings_of_an_open_and_a_closed_mesh():
    v, f = _open_capsule()
    op = template_openings(v, f)
    assert len(op) == 1
    c, n, r = op.centres[0], op.normals[0], float(op.radii[0])
    assert 0.7 < float(c[0]) < 0.8 and float(c[1:].norm()) < 1e-3
    assert float(n[0]) > 0.999  # outward: away from the tube, along +X
    assert r == pytest.approx(0.15, rel=0.02)
    vc, fc = capsule_mesh(1.0, 0.15)
    assert len(template_openings(vc.float(), fc)) == 0


def test_cut_openings_removes_the_cap_and_keeps_the_tube():
    v, f = _open_capsule()
    dm = DMTet.from_mesh(v, f, grid=32, shape="box", margin=0.1)
    closed = dm()
    assert mesh_topology(closed.verts, closed.faces)["boundary_edges"] == 0  # DMTet closes the hole
    op = template_openings(v, f)
    opened = cut_openings(closed, op, inset=0.5 * dm.cell_size)
    t = mesh_topology(opened.verts, opened.faces)
    assert t["components"] == 1 and t["boundary_edges"] > 0 and t["nonmanifold_edges"] == 0
    # nothing is left across the hole (near the axis, at or past its plane) ...
    cen = opened.verts[opened.faces.long()].mean(1)
    across = (cen[:, 0] > float(op.centres[0, 0]) - 0.5 * dm.cell_size) & (cen[:, 1:].norm(dim=1) < 0.1)
    assert int(across.sum()) == 0
    # ... the open surface is the template's (closer than the closed one: its lid is gone) ...
    g_closed = geometry_metrics(closed.verts.detach(), closed.faces, v, f, n_points=20000)
    g_open = geometry_metrics(opened.verts.detach(), opened.faces, v, f, n_points=20000)
    assert g_open["chamfer_to_gt_cm"] < 0.5 * g_closed["chamfer_to_gt_cm"]
    assert g_open["chamfer_from_gt_cm"] == pytest.approx(g_closed["chamfer_from_gt_cm"], rel=0.25, abs=0.05)
    # ... every kept vertex is referenced, and the faces index the compacted vertices
    assert torch.equal(torch.unique(opened.faces.long()), torch.arange(opened.num_verts))
    assert opened.edge_verts.shape[0] == opened.num_verts


def test_cut_openings_keeps_gradients_and_leaves_closed_meshes_alone():
    v, f = _open_capsule()
    dm = DMTet.from_mesh(v, f, grid=24, shape="box")
    opened = cut_openings(dm(), template_openings(v, f), inset=0.5 * dm.cell_size)
    opened.verts.sum().backward()
    assert dm.sdf.grad is not None and float(dm.sdf.grad.abs().sum()) > 0
    vc, fc = capsule_mesh(1.0, 0.15)
    dc = DMTet.from_mesh(vc.float(), fc, grid=24, shape="box")
    m = dc()
    assert cut_openings(m, template_openings(vc.float(), fc), inset=0.01) is m
    with pytest.raises(ValueError, match="inset"):
        cut_openings(opened, template_openings(v, f), inset=-1.0)


def test_avatar_keeps_the_hand_template_opening():
    """The Anny hand is open at the wrist (one loop of 20 edges); with ``model.openings`` (off by
    default) the avatar's extracted surface keeps that opening instead of the DMTet's lid across it."""
    pytest.importorskip("anny")
    from havefun.avatar import Avatar, AvatarConfig
    from havefun.body import load_model

    model = load_model("hand")
    shape = torch.full((model.num_shape,), 0.5)
    tv = model.template(shape[None])[0].reshape(-1, 3)
    ops = template_openings(tv, model.faces)
    assert len(ops) == 1
    lidded = Avatar(model, shape, AvatarConfig(grid="32", openings=False, init_fit_steps=0)).extract()
    opened = Avatar(model, shape, AvatarConfig(grid="32", openings=True, init_fit_steps=0)).extract()
    assert AvatarConfig().openings is False
    t0 = mesh_topology(lidded.verts, lidded.faces)
    assert t0["boundary_edges"] == 0
    t = mesh_topology(opened.verts, opened.faces)
    # the same surface less a disc: one loop, the genus unchanged
    assert t["components"] == 1 and t["boundary_edges"] > 0 and t["boundary_loops"] == 1 and t["genus"] == t0["genus"]
    g0 = geometry_metrics(lidded.verts.detach(), lidded.faces, tv, model.faces, n_points=20000)
    g1 = geometry_metrics(opened.verts.detach(), opened.faces, tv, model.faces, n_points=20000)
    assert g1["chamfer_to_gt_cm"] < 0.5 * g0["chamfer_to_gt_cm"]
    assert np.isfinite(g1["chamfer_cm"])


def test_fit_to_mesh_puts_the_chords_on_the_template():
    """Marching tets' triangles are chords of a curved template (inside it on a convex part): the
    SDF fit moves them onto it, so the extracted capsule's area and volume approach the template's."""
    v, f = capsule_mesh(1.0, 0.15)
    v = v.float()
    from havefun.geometry import TemplateMesh

    def vol(m):
        t = m.verts.detach()[m.faces.long()]
        return float(torch.linalg.det(t).sum() / 6)

    true = vol(type("M", (), {"verts": v, "faces": f})())
    dm = DMTet.from_mesh(v, f, grid=16, shape="box")
    before = vol(dm())
    r = dm.fit_to_mesh_(TemplateMesh(v, f), steps=30)
    after = vol(dm())
    assert before < true  # the chords' inward bias
    assert abs(after - true) < 0.5 * abs(before - true)
    assert r["centroid_distance_after"] < 0.7 * r["centroid_distance_before"]
    torch.testing.assert_close(dm.sdf_init, dm.sdf.detach())  # the fitted SDF is the prior
    assert float(dm.deform.detach().abs().max()) == 0.0
    assert dm.fit_to_mesh_(TemplateMesh(v, f), steps=0) == {}


def _edge_uses(faces):
    """{(a, b): count} of the directed edges of ``faces``."""
    from collections import Counter

    f = np.asarray(faces, dtype=np.int64)
    return Counter(map(tuple, np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).tolist()))


def test_cap_openings_closes_the_loop_with_outward_triangles():
    v, f = _open_capsule()
    c = cap_openings(v, f)
    assert len(c.loops) == 1 and c.num_template_verts == v.shape[0] and c.num_template_faces == f.shape[0]
    assert c.verts.shape[0] == v.shape[0] + 1 and c.faces.shape[0] == f.shape[0] + len(c.loops[0])
    torch.testing.assert_close(c.verts[: v.shape[0]], v)
    assert torch.equal(c.faces[: f.shape[0]], f.to(c.faces.dtype))
    # closed and consistently oriented: every directed edge once, its reverse once
    uses = _edge_uses(c.faces)
    assert all(n == 1 for n in uses.values()) and all(uses.get((b, a)) == 1 for a, b in uses)
    t = mesh_topology(c.verts, c.faces)
    assert t["boundary_edges"] == 0 and t["components"] == 1 and t["genus"] == 0
    # the cap's triangles face outward (+X, the opening's outward normal) and fill the disc
    tri = c.verts[c.faces[f.shape[0]:].long()]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert bool((n[:, 0] > 0).all())
    assert float(0.5 * n.norm(dim=1).sum()) == pytest.approx(np.pi * 0.15**2, rel=0.05)
    # positive enclosed volume (outward normals), near the open capsule's: a cylinder of r 0.15 and a half sphere
    vol = float(torch.linalg.det(c.verts[c.faces.long()]).sum() / 6)
    assert vol > 0
    # attributes extend by the loop's mean
    w = torch.rand(v.shape[0], 4)
    we = c.extend(w)
    assert we.shape == (v.shape[0] + 1, 4)
    torch.testing.assert_close(we[-1], w[torch.as_tensor(c.loops[0])].mean(0))
    # a closed mesh comes back as it is
    vc, fc = capsule_mesh(1.0, 0.15)
    cc = cap_openings(vc.float(), fc)
    assert cc.loops == [] and cc.verts.shape == vc.shape and torch.equal(cc.faces.long(), fc.long())
    wc = torch.rand(vc.shape[0], 4)
    assert cc.extend(wc) is wc


def test_capped_sdf_gives_a_flat_lid_on_the_rim():
    """The open capsule's signed distance by winding number flips sign across the opening between grid
    vertices far from any face, so marching tets puts the lid anywhere within a cell: a staircase. The
    capped template's distance is a true one: the lid is flat, in the opening's plane."""
    v, f = _open_capsule()
    op = template_openings(v, f)
    x0 = float(op.centres[0, 0])

    def lid_spread(verts, faces):
        dm = DMTet.from_mesh(verts, faces, grid=32, shape="box", margin=0.1)
        m = dm()
        p = m.verts.detach()
        lid = (p[:, 1:].norm(dim=1) < 0.1) & (p[:, 0] > x0 - 2 * dm.cell_size)  # the lid's vertices, off the rim
        return float((p[lid, 0] - x0).abs().max()) / dm.cell_size, int(lid.sum())

    c = cap_openings(v, f)
    open_spread, n_open = lid_spread(v, f)
    capped_spread, n_capped = lid_spread(c.verts, c.faces)
    assert n_open > 10 and n_capped > 10
    assert capped_spread < 0.05  # within a twentieth of a cell of the plane
    assert open_spread > 0.2


def test_avatar_cap_lids_the_hand_wrist_and_transfers_the_rims_skinning():
    pytest.importorskip("anny")
    from havefun.avatar import Avatar, AvatarConfig
    from havefun.body import load_model
    from havefun.geometry.skinning import closest_faces

    model = load_model("hand")
    shape = torch.full((model.num_shape,), 0.5)
    a = Avatar(model, shape, AvatarConfig(grid="32", cap=True, init_fit_steps=0))
    assert AvatarConfig().cap is True
    assert a.surface.num_faces == model.faces.shape[0] + 20  # the wrist's loop of 20 edges, capped
    # the capped skinning follows the avatar's .to(device) (buffers) and is not saved in its checkpoints
    assert "surface_weights" in dict(a.named_buffers()) and "surface_weights" not in a.state_dict()
    assert a.surface_weights.shape == (model.num_verts + 1, model.skin_weights.shape[1])
    m = a.extract()
    t = mesh_topology(m.verts, m.faces)
    assert t["boundary_edges"] == 0 and t["components"] == 1
    # the vertices closest to the cap take the rim's mean skinning, every row sums to 1
    fi, _ = closest_faces(m.verts.detach(), a.surface)
    on_cap = fi.long() >= model.faces.shape[0]
    assert int(on_cap.sum()) > 5
    torch.testing.assert_close(m.W.sum(1), torch.ones(m.W.shape[0]), atol=1e-4, rtol=0)
    # the template baseline keeps the open template
    b = Avatar(model, shape, AvatarConfig(method="template", cap=True))
    assert b.extract().faces.shape[0] == model.faces.shape[0] and b.surface is b.template
