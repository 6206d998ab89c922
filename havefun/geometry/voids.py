"""Enclosed voids of a tet grid's SDF: outside vertices that no path of outside vertices joins to the grid's boundary.

Where a trained surface swells over a concave part of the template (the front of the body's face: val
``body_val_002`` at 2 shots), the region between the two can close off: a pocket of *outside* grid vertices
enclosed by the surface. Marching tets then extracts the pocket's walls as a second closed shell, inside the
first, which no view can see but every mesh statistic counts (two components) and every export carries.
:func:`enclosed_outside` finds those vertices; :class:`havefun.geometry.DMTet` extracts its surface with them
counted inside (``fill_voids``), which leaves everything a camera sees unchanged.

The dual, :func:`detached_inside`, finds the *inside* vertices not joined to the largest inside region: solids that
marching tets would extract as loose blobs beside the surface (the finger tips a 64-cell body grid half resolves);
``DMTet`` extracts with them counted outside (``drop_islands``), in training too, since they are seen.

Connectivity is along the grid's edges: two outside (inside) vertices of one tet share one of its six edges, so the
components of the outside (inside) vertices are exactly the outside (inside) regions marching tets separates.
"""

from __future__ import annotations

import torch

__all__ = ["enclosed_outside", "detached_inside", "grid_boundary"]


def grid_boundary(verts_nx3: torch.Tensor, rel_tol: float = 1e-6) -> torch.Tensor:
    """bool ``[N]``: the vertices of a box-shaped grid (``verts_nx3`` float ``[N, 3]``, undisplaced) on its
    bounding box's faces."""
    if not isinstance(verts_nx3, torch.Tensor) or verts_nx3.ndim != 2 or verts_nx3.shape[1] != 3:
        raise ValueError(f"grid_boundary(): verts must be a float tensor [N, 3], got {getattr(verts_nx3, 'shape', type(verts_nx3))}")
    lo, hi = verts_nx3.min(0).values, verts_nx3.max(0).values
    tol = rel_tol * float((hi - lo).max().clamp_min(1e-12))
    return ((verts_nx3 - lo).abs() <= tol).any(1) | ((verts_nx3 - hi).abs() <= tol).any(1)


@torch.no_grad()
def enclosed_outside(sdf_n: torch.Tensor, edges_ex2: torch.Tensor, boundary_n: torch.Tensor, max_rounds: int = 10_000) -> torch.Tensor:
    """bool ``[N]``: vertices with ``sdf >= 0`` (outside, the marching-tets convention) not joined to any
    ``boundary_n`` vertex by a path of outside vertices along ``edges_ex2``.

    Args:
        sdf_n: float ``[N]`` per-vertex signed distance (negative inside).
        edges_ex2: integer ``[E, 2]`` the grid's edges (vertex ids).
        boundary_n: bool ``[N]`` the grid's boundary vertices (:func:`grid_boundary`); an outside region that
            reaches one of them is the exterior.
    Returns:
        bool ``[N]`` on ``sdf_n``'s device; all False when the surface encloses no void.

    Connected components of the outside vertices (:func:`_components`), the exterior seeded from the boundary.
    """
    fn = "enclosed_outside()"
    if not isinstance(sdf_n, torch.Tensor) or sdf_n.ndim != 1:
        raise ValueError(f"{fn}: sdf must be a tensor [N], got {getattr(sdf_n, 'shape', type(sdf_n))}")
    n = sdf_n.shape[0]
    if not isinstance(boundary_n, torch.Tensor) or boundary_n.shape != (n,) or boundary_n.dtype != torch.bool:
        raise ValueError(f"{fn}: boundary must be a bool tensor [{n}], got {getattr(boundary_n, 'shape', type(boundary_n))}")
    out = sdf_n >= 0
    labels = _components(out, edges_ex2, seed_n=boundary_n.to(sdf_n.device) & out, max_rounds=max_rounds, fn=fn)
    return out & (labels != -1)


@torch.no_grad()
def detached_inside(sdf_n: torch.Tensor, edges_ex2: torch.Tensor, max_rounds: int = 10_000) -> torch.Tensor:
    """bool ``[N]``: vertices with ``sdf < 0`` (inside) not joined to the largest inside region (the most
    vertices) by a path of inside vertices along ``edges_ex2``: the solids marching tets would extract as loose
    fragments beside the main surface.

    Args:
        sdf_n: float ``[N]`` per-vertex signed distance (negative inside).
        edges_ex2: integer ``[E, 2]`` the grid's edges (vertex ids).
    Returns:
        bool ``[N]`` on ``sdf_n``'s device; all False when the inside is one region (or empty).
    """
    fn = "detached_inside()"
    if not isinstance(sdf_n, torch.Tensor) or sdf_n.ndim != 1:
        raise ValueError(f"{fn}: sdf must be a tensor [N], got {getattr(sdf_n, 'shape', type(sdf_n))}")
    inside = sdf_n < 0
    if not bool(inside.any()):
        return inside
    labels = _components(inside, edges_ex2, seed_n=None, max_rounds=max_rounds, fn=fn)
    sizes = torch.bincount(labels[inside], minlength=sdf_n.shape[0])
    return inside & (labels != int(sizes.argmax()))


def _components(active_n: torch.Tensor, edges_ex2: torch.Tensor, *, seed_n, max_rounds: int, fn: str) -> torch.Tensor:
    """long ``[N]``: a label per ``active_n`` vertex, shared by exactly the active vertices joined by a path of
    active vertices along ``edges_ex2`` (the component's smallest vertex id; ``-1`` for the component of any
    ``seed_n`` vertex); inactive vertices get their own id. Checks ``edges_ex2`` (the error names ``fn``, the caller).

    Label propagation with pointer jumping (each vertex's label only decreases and stays within its component): on
    trained val bodies at 48 and 64 cells, 2 rounds of hooking and ~8 of jumping."""
    n = active_n.shape[0]
    if not isinstance(edges_ex2, torch.Tensor) or edges_ex2.ndim != 2 or edges_ex2.shape[1] != 2:
        raise ValueError(f"{fn}: edges must be an integer tensor [E, 2], got {getattr(edges_ex2, 'shape', type(edges_ex2))}")
    dev = active_n.device
    a, b = edges_ex2[:, 0].long().to(dev), edges_ex2[:, 1].long().to(dev)
    keep = active_n[a] & active_n[b]
    # node 0 stands for the seeds, vertex i is node i + 1; every node's label is a node id <= its own
    a, b = a[keep] + 1, b[keep] + 1
    p = torch.arange(n + 1, device=dev)
    if seed_n is not None:
        p[1:][seed_n] = 0
    for _ in range(max_rounds):
        pa, pb = p[a], p[b]
        if bool((pa == pb).all()):
            break
        p.scatter_reduce_(0, torch.maximum(pa, pb), torch.minimum(pa, pb), reduce="amin")
        while True:  # pointer jumping: every label to its root
            q = p[p]
            if bool((q == p).all()):
                break
            p = q
    else:  # pragma: no cover - labels strictly decrease, so this cannot be reached on a finite graph
        raise RuntimeError(f"{fn}: did not converge in {max_rounds} rounds")
    return p[1:] - 1
