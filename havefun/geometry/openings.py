"""The body model's own openings (the Anny / MANO hand is open at the wrist) carried to an extracted
surface.

A DMTet surface is closed by construction: where the template has a hole, the SDF from its
generalised winding number closes it with a cap near the hole's plane. For the hand that cap is a
disc across the wrist that the true hand (and the template) does not have: views along the forearm
see the inside of the open wrist in the truth and a flat lid on the avatar (the val hands' largest
error after the silhouette; docs/RESULTS.md, "Quality changes, measured on val").

:func:`template_openings` finds the template's boundary loops (each a plane: centre, outward normal,
radius); :func:`cut_openings` removes the extracted faces that lie across such a hole (centroid within
``inset`` of the hole's plane or beyond it, and within ``1.25 ×`` its radius of the axis), so the
surface keeps the template's opening and nothing else. A closed template (the Anny body) has no
loops and nothing is cut. Plain torch, a few ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .dmtet import SurfaceMesh

__all__ = ["Openings", "template_openings", "cut_openings", "CappedMesh", "cap_openings"]


@dataclass
class Openings:
    """The boundary loops of a template: ``centres [K, 3]``, unit outward ``normals [K, 3]`` (away
    from the surface the loop bounds), ``radii [K]`` (mean distance of the loop's vertices to its
    centre). ``K = 0`` for a closed template."""

    centres: torch.Tensor
    normals: torch.Tensor
    radii: torch.Tensor

    def __len__(self) -> int:
        return int(self.centres.shape[0])

    def height_radius(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(h, r)``, float ``[..., K]`` each, for ``points [..., 3]``: the height of each point over each
        opening's plane (along its outward normal) and its distance from the opening's axis."""
        c, n = self.centres.to(points), self.normals.to(points)
        d = points[..., None, :] - c  # [..., K, 3]
        h = (d * n).sum(-1)
        return h, (d - h[..., None] * n).norm(dim=-1)


def _boundary_loops(faces: np.ndarray) -> list[list[int]]:
    """Vertex loops of the boundary edges (edges of exactly one face), each in walking order."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, 1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    directed = e[cnt[inv.reshape(-1)] == 1]  # boundary edges in their face's orientation
    nxt = {int(a): int(b) for a, b in directed}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if len(loop) >= 3:
            loops.append(loop)
    return loops


def template_openings(verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> Openings:
    """The boundary loops of the template ``(verts, faces)`` as planes (see :class:`Openings`)."""
    if not isinstance(verts_vx3, torch.Tensor) or verts_vx3.ndim != 2 or verts_vx3.shape[1] != 3:
        raise ValueError(f"template_openings(): verts must be a float tensor [V, 3], got {getattr(verts_vx3, 'shape', type(verts_vx3))}")
    v = verts_vx3.detach().double().cpu()
    f = np.asarray(faces_fx3.detach().cpu() if isinstance(faces_fx3, torch.Tensor) else faces_fx3, dtype=np.int64).reshape(-1, 3)
    centres, normals, radii = [], [], []
    for loop in _boundary_loops(f):
        p = v[loop]
        c = p.mean(0)
        # the plane's normal: the smallest principal direction of the loop's vertices
        _, _, vt = torch.linalg.svd(p - c, full_matrices=False)
        n = vt[-1]
        # outward: away from the surface near the hole (the faces touching the loop lie behind it)
        ring = torch.from_numpy(np.unique(f[np.isin(f, loop).any(1)]))
        if float(((v[ring].mean(0) - c) @ n)) > 0:
            n = -n
        centres.append(c)
        normals.append(n / n.norm())
        radii.append((p - c).norm(dim=1).mean())
    dev, dt = verts_vx3.device, verts_vx3.dtype
    if not centres:
        z = torch.zeros(0, 3, dtype=dt, device=dev)
        return Openings(z, z.clone(), torch.zeros(0, dtype=dt, device=dev))
    return Openings(torch.stack(centres).to(dev, dt), torch.stack(normals).to(dev, dt), torch.stack(radii).to(dev, dt))


def cut_openings(mesh: SurfaceMesh, openings: Openings, inset: float) -> SurfaceMesh:
    """``mesh`` without the faces across the template's holes: a face goes when its centroid is
    above ``-inset`` along a hole's outward normal (within ``inset`` of its plane, or beyond it) and
    within ``1.25 ×`` the hole's radius of its axis. Unused vertices are dropped; the kept ones keep
    their gradients (an index, not a copy of values). ``inset`` in world units (the avatar passes
    half a grid cell: the cap lies within about a cell of the plane)."""
    if len(openings) == 0 or mesh.num_faces == 0:
        return mesh
    if not inset >= 0:
        raise ValueError(f"cut_openings(): inset must be >= 0, got {inset!r}")
    f = mesh.faces.long()
    with torch.no_grad():
        cen = mesh.verts.detach()[f].mean(1)  # [F, 3]
        h, r = openings.height_radius(cen)  # [F, K]
        cut = ((h > -inset) & (r < 1.25 * openings.radii.to(cen))).any(1)
    if not bool(cut.any()):
        return mesh
    f = f[~cut]
    used = torch.zeros(mesh.num_verts, dtype=torch.bool, device=f.device)
    used[f.reshape(-1)] = True
    keep = used.nonzero().squeeze(1)
    remap = torch.full((mesh.num_verts,), -1, dtype=torch.long, device=f.device)
    remap[keep] = torch.arange(keep.shape[0], device=f.device)
    return SurfaceMesh(
        verts=mesh.verts[keep],
        faces=remap[f].to(torch.int32).contiguous(),
        edge_idx=None if mesh.edge_idx is None else mesh.edge_idx[keep],
        edge_verts=mesh.edge_verts[keep],
    )


@dataclass
class CappedMesh:
    """A template with its boundary loops closed by fans (:func:`cap_openings`): ``verts [V + K, 3]``
    (the template's, then one centre per loop), ``faces [F + C, 3]`` (the template's, then the caps'),
    and ``loops``, the template vertex ids of each loop (a centre's attributes are its loop's mean)."""

    verts: torch.Tensor
    faces: torch.Tensor
    loops: list
    num_template_verts: int
    num_template_faces: int

    def extend(self, attr: torch.Tensor) -> torch.Tensor:
        """Per-vertex ``attr [V, ...]`` of the template extended to the capped mesh (``[V + K, ...]``)."""
        if not self.loops:
            return attr
        idx = [torch.as_tensor(loop, device=attr.device) for loop in self.loops]
        return torch.cat([attr] + [attr[i].mean(0, keepdim=True) for i in idx], 0)


def cap_openings(verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> CappedMesh:
    """The template closed: each boundary loop gets a vertex at its centroid and a fan of triangles to
    it, oriented like the rest (each boundary edge ``a→b`` of a face is walked ``b→a`` by its cap
    triangle), so the winding number and the signed distance see a closed surface. A closed template
    (the Anny body) comes back as it is. The DMTet's signed distance, initial fit and skinning transfer use
    it (``model.cap``): the hand's open wrist then starts as a flat lid on the wrist's rim instead of a
    surface where the sign of the distance flips between grid vertices (a staircase of half cells)."""
    if not isinstance(verts_vx3, torch.Tensor) or verts_vx3.ndim != 2 or verts_vx3.shape[1] != 3:
        raise ValueError(f"cap_openings(): verts must be a float tensor [V, 3], got {getattr(verts_vx3, 'shape', type(verts_vx3))}")
    f = np.asarray(faces_fx3.detach().cpu() if isinstance(faces_fx3, torch.Tensor) else faces_fx3, dtype=np.int64).reshape(-1, 3)
    V, F = int(verts_vx3.shape[0]), int(f.shape[0])
    loops = _boundary_loops(f)
    faces_t = torch.as_tensor(f, dtype=torch.int32, device=verts_vx3.device)
    if not loops:
        return CappedMesh(verts_vx3, faces_t, [], V, F)
    centres, caps = [], []
    for k, loop in enumerate(loops):
        c = V + k
        centres.append(verts_vx3[torch.as_tensor(loop, device=verts_vx3.device)].mean(0, keepdim=True))
        # the loop walks the boundary edges in their faces' orientation: a -> b; the cap walks b -> a
        caps += [(loop[(i + 1) % len(loop)], loop[i], c) for i in range(len(loop))]
    verts_c = torch.cat([verts_vx3] + centres, 0)
    faces_c = torch.cat([faces_t, torch.as_tensor(caps, dtype=torch.int32, device=verts_vx3.device)], 0)
    return CappedMesh(verts_c, faces_c, loops, V, F)
