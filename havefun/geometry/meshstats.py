"""Topology statistics of an extracted avatar surface: connected components, boundary and
non-manifold edges, genus, and the share of the surface that no training view sees.

Plain numpy/torch on the CPU (a few ms for a 50k-face mesh); used at the end of a reconstruction
(``meta.json["mesh"]``) and by tests. Key names are the ones ``meta.json`` carries:

* ``components``: connected components (faces sharing a vertex are connected; marching tets
  gives one vertex per grid edge, so this is also edge connectivity for its meshes).
* ``largest_component_face_share``: faces of the largest component / all faces.
* ``boundary_edges`` (edges of exactly one face) and ``nonmanifold_edges`` (more than two).
* ``watertight``: no boundary and no non-manifold edge.
* ``boundary_loops``: closed loops of boundary edges (the Anny hand's open wrist is one).
* ``genus``: of the largest component, ``(2 - χ - b) / 2`` with ``χ = V - E + F`` and ``b`` its
  boundary loops (an orientable surface with ``b`` holes; -1 when its boundary is not made of
  simple loops, e.g. non-manifold).
* ``unseen_share`` (from :func:`unseen_surface_share`): surface area no training view shows.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["component_labels", "mesh_topology", "unseen_surface_share"]


def component_labels(faces_fx3, num_verts: int) -> np.ndarray:
    """Per-vertex component label ``[V]`` (int64, the smallest vertex id of the component;
    vertices without faces are their own component). Vectorised label propagation with pointer
    jumping: a few dozen numpy passes for marching-tets meshes."""
    f = np.asarray(faces_fx3.detach().cpu() if isinstance(faces_fx3, torch.Tensor) else faces_fx3, dtype=np.int64).reshape(-1, 3)
    lab = np.arange(num_verts, dtype=np.int64)
    if f.shape[0] == 0:
        return lab
    while True:
        m = lab[f].min(1)  # per face: smallest label of its corners
        new = lab.copy()
        for k in range(3):
            np.minimum.at(new, f[:, k], m)
        # pointer jumping: follow labels to their root
        while True:
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, lab):
            return lab
        lab = new


def _loops(edge_keys: np.ndarray, V: int):
    """Number of loops formed by the boundary edges ``a * V + b``; None when they are not simple
    loops (a vertex on more or fewer than two of them)."""
    if edge_keys.size == 0:
        return 0
    e = np.stack([edge_keys // V, edge_keys % V], 1)
    deg = np.bincount(e.reshape(-1), minlength=V)
    if not np.all(deg[np.unique(e)] == 2):
        return None
    lab = component_labels(np.concatenate([e, e[:, 1:]], 1), V)
    return int(len(np.unique(lab[e[:, 0]])))


def mesh_topology(verts_vx3, faces_fx3) -> dict:
    """Topology of a triangle mesh (see the module docstring for the keys). An empty mesh gives
    zero components and ``watertight = False``."""
    V = int(verts_vx3.shape[0])
    f = np.asarray(faces_fx3.detach().cpu() if isinstance(faces_fx3, torch.Tensor) else faces_fx3, dtype=np.int64).reshape(-1, 3)
    F = int(f.shape[0])
    if F == 0:
        return {"verts": V, "faces": 0, "components": 0, "largest_component_face_share": 0.0, "boundary_edges": 0,
                "boundary_loops": 0, "nonmanifold_edges": 0, "watertight": False, "genus": -1}
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
    ekey = e[:, 0] * V + e[:, 1]
    uniq, edge_count = np.unique(ekey, return_counts=True)
    boundary = int((edge_count == 1).sum())
    nonmanifold = int((edge_count > 2).sum())
    lab = component_labels(f, V)
    used = np.zeros(V, dtype=bool)
    used[f.reshape(-1)] = True
    face_lab = lab[f[:, 0]]
    comps, face_counts = np.unique(face_lab, return_counts=True)
    big = comps[np.argmax(face_counts)]
    in_big = face_lab == big
    fb = f[in_big]
    vb = len(np.unique(fb))
    eb = np.sort(np.concatenate([fb[:, [0, 1]], fb[:, [1, 2]], fb[:, [2, 0]]]), 1)
    ub, cb = np.unique(eb[:, 0] * V + eb[:, 1], return_counts=True)
    chi = vb - len(ub) + len(fb)
    genus = -1
    if not (cb > 2).any():
        loops_big = _loops(ub[cb == 1], V)
        if loops_big is not None:
            genus = int(round((2 - chi - loops_big) / 2))
    loops = _loops(uniq[edge_count == 1], V) or 0
    return {
        "verts": V,
        "faces": F,
        "components": int(len(comps)),
        "largest_component_face_share": float(face_counts.max() / F),
        "boundary_edges": boundary,
        "boundary_loops": int(loops),
        "nonmanifold_edges": nonmanifold,
        "watertight": boundary == 0 and nonmanifold == 0,
        "genus": genus,
    }


@torch.no_grad()
def unseen_surface_share(posed_bxvx3: torch.Tensor, faces_fx3: torch.Tensor, cameras, canonical_vx3: torch.Tensor | None = None) -> float:
    """Share of the surface area (canonical area when ``canonical_vx3`` is given) whose triangles
    are not the front-most triangle of any pixel of any of the views ``cameras`` (one posed mesh
    per view, ``[B, V, 3]``). At the training resolution a triangle smaller than a pixel may be
    missed although visible, so this is an upper bound of the truly unseen share."""
    from havefun.render import rasterize

    faces = faces_fx3.to(device=posed_bxvx3.device, dtype=torch.int32).contiguous()
    F = faces.shape[0]
    if F == 0:
        return 1.0
    rast = rasterize(cameras.project(posed_bxvx3).contiguous(), faces, cameras.resolution)
    tid = rast[..., 3].reshape(-1).round().long()
    seen = torch.zeros(F + 1, dtype=torch.bool, device=tid.device)
    seen[tid] = True
    seen = seen[1:]
    v = (canonical_vx3 if canonical_vx3 is not None else posed_bxvx3[0]).to(posed_bxvx3.device)
    tri = v[faces.long()]
    area = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=-1) * 0.5
    total = float(area.sum())
    return float(area[~seen].sum()) / total if total > 0 else 1.0
