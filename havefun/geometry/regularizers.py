"""Geometry regularisers: DMTet's SDF sign-flip loss and the Laplacian normal loss (paper Eq. 11).

Both are plain torch and differentiable. On CUDA they are free of host synchronisations (masks are
applied as weights, never by boolean indexing); on the CPU, where a sync costs nothing, the SDF
regulariser differentiates only the sign-changing edges it selects.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from havefun._tensor_cache import TensorCache

__all__ = [
    "sdf_reg_loss",
    "vertex_normals",
    "uniform_laplacian_apply",
    "laplacian_normal_loss",
    "laplacian_normal_loss_ref",
]


def _desc(x) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__


def sdf_reg_loss(sdf_n: torch.Tensor, edges_ex2: torch.Tensor) -> torch.Tensor:
    """DMTet's SDF regulariser (nvdiffrec's ``sdf_reg_loss``): on every grid edge ``(a, b)`` whose
    end points have different signs, ``BCE(σ(s_a), [s_b >= 0]) + BCE(σ(s_b), [s_a >= 0])``,
    averaged over those edges (0 when there are none).

    It pushes each end of a sign-changing edge towards the sign of the other end, removing
    floaters and spurious internal surfaces. The SDF is in world units, so the logits
    ``s`` are small near the surface; scale the loss weight (or the SDF) accordingly.

    Args:
        sdf_n: float ``[Nv]`` SDF (negative inside).
        edges_ex2: integer ``[E, 2]`` grid edges (``TetGrid.edges``).
    Returns:
        scalar tensor, differentiable w.r.t. ``sdf_n``.
    """
    if not isinstance(sdf_n, torch.Tensor) or sdf_n.ndim != 1 or not sdf_n.is_floating_point():
        raise ValueError(f"sdf_reg_loss(): sdf must be a float tensor of shape [Nv], got {_desc(sdf_n)}")
    if not isinstance(edges_ex2, torch.Tensor) or edges_ex2.ndim != 2 or edges_ex2.shape[1] != 2 or edges_ex2.is_floating_point():
        raise ValueError(f"sdf_reg_loss(): edges must be an integer tensor of shape [E, 2], got {_desc(edges_ex2)}")
    if sdf_n.device.type == "cpu":
        # on the CPU (no host sync to avoid) only the sign-changing edges (a few % of the grid's)
        # are gathered and differentiated: the same loss, ~4x cheaper forward, ~20x backward
        with torch.no_grad():
            cols = _edge_columns(edges_ex2)
            inside = sdf_n.detach() >= 0
            flip = (inside.index_select(0, cols[0]) != inside.index_select(0, cols[1])).nonzero().squeeze(1)
        sa, sb = sdf_n.index_select(0, cols[0].index_select(0, flip)), sdf_n.index_select(0, cols[1].index_select(0, flip))
        bce = F.binary_cross_entropy_with_logits(sa, (sb >= 0).to(sdf_n.dtype), reduction="sum") + F.binary_cross_entropy_with_logits(
            sb, (sa >= 0).to(sdf_n.dtype), reduction="sum"
        )
        return bce / max(int(flip.shape[0]), 1)
    e = edges_ex2.long()
    sa, sb = sdf_n[e[:, 0]], sdf_n[e[:, 1]]
    out_a, out_b = (sa >= 0).to(sdf_n.dtype), (sb >= 0).to(sdf_n.dtype)
    flip = (out_a != out_b).to(sdf_n.dtype)
    bce = F.binary_cross_entropy_with_logits(sa, out_b, reduction="none") + F.binary_cross_entropy_with_logits(
        sb, out_a, reduction="none"
    )
    return (bce * flip).sum() / flip.sum().clamp(min=1.0)


# the two end-point columns of an edge list, contiguous (index_select on them is ~3x faster than
# indexing the strided columns), made once per edges tensor (object and version)
_edge_columns = TensorCache(lambda e: e.detach().t().contiguous())


def _check_mesh(fn: str, verts, faces):
    if not isinstance(verts, torch.Tensor) or verts.ndim != 2 or verts.shape[1] != 3 or not verts.is_floating_point():
        raise ValueError(f"{fn}: verts must be a float tensor of shape [V, 3], got {_desc(verts)}")
    if not isinstance(faces, torch.Tensor) or faces.ndim != 2 or faces.shape[1] != 3 or faces.is_floating_point():
        raise ValueError(f"{fn}: faces must be an integer tensor of shape [F, 3], got {_desc(faces)}")


def vertex_normals(verts_vx3: torch.Tensor, faces_fx3: torch.Tensor, eps: float = 1e-12, backend: str = "torch") -> torch.Tensor:
    """Area-weighted unit vertex normals ``[V, 3]``: the normalised sum of the (unnormalised,
    right-hand rule) normals of the faces around each vertex; 0 for isolated vertices
    (``backend``: see :func:`havefun.render.vertex_normals`)."""
    from havefun.render.mesh_renderer import vertex_normals as _batched_vertex_normals

    _check_mesh("vertex_normals()", verts_vx3, faces_fx3)
    return _batched_vertex_normals(verts_vx3, faces_fx3, eps=eps, backend=backend)


def uniform_laplacian_apply(x_vxc: torch.Tensor, faces_fx3: torch.Tensor) -> torch.Tensor:
    """``(L x)_i = x_i - mean of x_j over the face-neighbours j of i`` (uniform Laplacian).

    Built from the faces by ``index_add`` with no host sync: each face contributes both of its
    other vertices to each of its vertices, so a neighbour is weighted by the number of faces it
    shares with ``i`` — 2 for every edge of a closed manifold mesh, hence exactly the uniform
    graph Laplacian there (boundary edges count once). Vertices without faces get 0.

    Args:
        x_vxc: float ``[V, C]`` per-vertex values; faces_fx3: integer ``[F, 3]``.
    Returns:
        ``[V, C]``.
    """
    f = faces_fx3.long()
    acc = torch.zeros_like(x_vxc)
    deg = torch.zeros(x_vxc.shape[0], dtype=x_vxc.dtype, device=x_vxc.device)
    ones = torch.ones(f.shape[0], dtype=x_vxc.dtype, device=x_vxc.device)
    for k in range(3):
        i, j, l = f[:, k], f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        acc = acc.index_add(0, i, x_vxc[j] + x_vxc[l])
        deg = deg.index_add(0, i, 2 * ones)
    has = (deg > 0).to(x_vxc.dtype)[:, None]
    return (x_vxc - acc / deg.clamp(min=1)[:, None]) * has


def laplacian_normal_loss(verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> torch.Tensor:
    """Laplacian normal loss (paper Eq. 11), ``L_lap = ||L_M · n_M||``.

    With ``n_M`` the area-weighted unit vertex normals and ``L_M`` the uniform Laplacian
    (:func:`uniform_laplacian_apply`), the loss is the mean over vertices of ``||(L n)_i||²``
    (the squared Frobenius norm divided by V, so that its scale does not depend on the mesh
    resolution). It is 0 on a plane and small on any smooth surface; it penalises normal
    variation between neighbours, i.e. bumps and fractures, and is differentiable w.r.t. ``verts``.

    Why uniform and not cotangent weights: marching-tets meshes are full of slivers (near-zero
    area triangles where the surface passes close to a grid vertex); cotangent weights blow up or
    turn negative there, while the uniform Laplacian depends only on connectivity, is bounded and
    well conditioned, and needs no gradient through the weights.

    Args:
        verts_vx3: float ``[V, 3]``; faces_fx3: integer ``[F, 3]``.
    Returns:
        scalar tensor (0 for a mesh without faces).
    """
    _check_mesh("laplacian_normal_loss()", verts_vx3, faces_fx3)
    if faces_fx3.shape[0] == 0 or verts_vx3.shape[0] == 0:
        return verts_vx3.sum() * 0.0
    n = vertex_normals(verts_vx3, faces_fx3, backend="warp")  # a training objective: the fast kernels
    ln = uniform_laplacian_apply(n, faces_fx3)
    return ln.square().sum(-1).mean()


def laplacian_normal_loss_ref(verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> torch.Tensor:
    """Dense-matrix twin of :func:`laplacian_normal_loss` (``L = I - D^-1 A`` with ``A`` counting
    shared faces); small meshes only."""
    f = faces_fx3.long()
    v = verts_vx3.shape[0]
    tri = verts_vx3[f]
    fn = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    n = torch.zeros_like(verts_vx3)
    adj = torch.zeros(v, v, dtype=verts_vx3.dtype, device=verts_vx3.device)
    for k in range(3):
        n = n.index_put((f[:, k],), fn, accumulate=True)
        for d in (1, 2):
            adj = adj.index_put((f[:, k], f[:, (k + d) % 3]), torch.ones_like(fn[:, 0]), accumulate=True)
    n = n / n.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    deg = adj.sum(1)
    lap = torch.eye(v, dtype=adj.dtype, device=adj.device) - adj / deg.clamp(min=1)[:, None]
    lap = lap * (deg > 0).to(adj.dtype)[:, None]
    return (lap @ n).square().sum(-1).mean()
