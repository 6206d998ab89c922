"""Plain-torch reference twin of the Warp marching tetrahedra (and the tables both use).

Slow-ish but simple (in the spirit of nvdiffrec's ``geometry/dmtet.py``): topology under
``no_grad``, only the edge interpolation (paper Eq. 6) carries gradients, through torch autograd.
"""

from __future__ import annotations

import torch

__all__ = [
    "BASE_TET_EDGES",
    "TRIANGLE_TABLE",
    "NUM_TRIANGLES",
    "derive_triangle_table",
    "edge_interp_ref",
    "marching_tets_ref",
]

#: Local edges of a tet (pairs of local vertex ids); entries of :data:`TRIANGLE_TABLE` index these.
BASE_TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))

#: For each sign case ``c = Σ_i [s_i < 0]·2^i`` (bit i set when local vertex i is inside), up to
#: two triangles as triples of local edge ids, padded with -1. For a positively oriented tet
#: (``det(v1-v0, v2-v0, v3-v0) > 0``) every triangle's right-hand normal points from the inside
#: (``s < 0``) to the outside (``s >= 0``). Derived (and re-checked in the tests) by
#: :func:`derive_triangle_table`.
TRIANGLE_TABLE = (
    (-1, -1, -1, -1, -1, -1),
    (0, 1, 2, -1, -1, -1),
    (0, 4, 3, -1, -1, -1),
    (1, 2, 4, 1, 4, 3),
    (1, 3, 5, -1, -1, -1),
    (0, 5, 2, 0, 3, 5),
    (0, 4, 5, 0, 5, 1),
    (2, 4, 5, -1, -1, -1),
    (2, 5, 4, -1, -1, -1),
    (0, 1, 5, 0, 5, 4),
    (0, 5, 3, 0, 2, 5),
    (1, 5, 3, -1, -1, -1),
    (1, 3, 4, 1, 4, 2),
    (0, 3, 4, -1, -1, -1),
    (0, 2, 1, -1, -1, -1),
    (-1, -1, -1, -1, -1, -1),
)

#: Number of triangles emitted for each sign case.
NUM_TRIANGLES = (0, 1, 1, 2, 1, 2, 2, 1, 1, 2, 2, 1, 2, 1, 1, 0)


def derive_triangle_table() -> tuple[tuple[tuple[int, ...], ...], tuple[int, ...]]:
    """Re-derive :data:`TRIANGLE_TABLE` / :data:`NUM_TRIANGLES` geometrically.

    On the positively oriented unit corner tet, with crossing points at edge midpoints: one
    inside (or one outside) vertex gives the triangle through its three edges; two inside
    vertices ``i1, i2`` give the quad through edges ``(i1,o1), (i1,o2), (i2,o2), (i2,o1)`` (a cycle
    whose consecutive edges share a tet face) split along its first diagonal. Each triangle is
    then flipped if its normal does not point from the inside centroid to the outside one.
    """
    p = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)

    def eid(a, b):
        return BASE_TET_EDGES.index((min(a, b), max(a, b)))

    table, counts = [], []
    for case in range(16):
        ins = [i for i in range(4) if case >> i & 1]
        out = [i for i in range(4) if not case >> i & 1]
        if len(ins) in (1, 3):
            lone = ins[0] if len(ins) == 1 else out[0]
            tris = [[eid(lone, o) for o in range(4) if o != lone]]
        elif len(ins) == 2:
            (i1, i2), (o1, o2) = ins, out
            q = [eid(i1, o1), eid(i1, o2), eid(i2, o2), eid(i2, o1)]
            tris = [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
        else:
            tris = []
        row = []
        for tri in tris:
            mid = [(p[BASE_TET_EDGES[e][0]] + p[BASE_TET_EDGES[e][1]]) / 2 for e in tri]
            normal = torch.linalg.cross(mid[1] - mid[0], mid[2] - mid[0])
            if float(normal @ (p[out].mean(0) - p[ins].mean(0))) < 0:
                tri = [tri[0], tri[2], tri[1]]
            row += tri
        table.append(tuple(row + [-1] * (6 - len(row))))
        counts.append(len(tris))
    return tuple(table), tuple(counts)


def edge_interp_ref(verts_nx3: torch.Tensor, sdf_n: torch.Tensor, edge_verts_mx2: torch.Tensor) -> torch.Tensor:
    """Paper Eq. 6 on each crossing edge ``(a, b)``: ``(v_a s_b - v_b s_a) / (s_b - s_a)``.

    Args:
        verts_nx3: float ``[Nv, 3]`` (deformed) grid vertex positions.
        sdf_n: float ``[Nv]`` signed distances.
        edge_verts_mx2: integer ``[M, 2]`` grid vertex ids of the crossing edges.
    Returns:
        ``[M, 3]`` crossing points, differentiable w.r.t. ``verts_nx3`` and ``sdf_n``.
    """
    e = edge_verts_mx2.long()
    va, vb = verts_nx3[e[:, 0]], verts_nx3[e[:, 1]]
    sa, sb = sdf_n[e[:, 0], None], sdf_n[e[:, 1], None]
    return (va * sb - vb * sa) / (sb - sa)


def marching_tets_ref(verts_nx3: torch.Tensor, sdf_n: torch.Tensor, tets_tx4: torch.Tensor, edges_ex2=None):
    """Reference marching tetrahedra in plain torch.

    Same contract as :func:`havefun.geometry.dmtet.marching_tets` (inside is ``sdf < 0``,
    tets positively oriented, outward triangles), same vertex order (one vertex per crossing
    edge, edges in lexicographic ``(a, b)`` order) and faces in tet order.

    Args:
        verts_nx3: float ``[Nv, 3]``; sdf_n: float ``[Nv]``; tets_tx4: integer ``[T, 4]``.
        edges_ex2: optional ``[E, 2]`` sorted unique grid edges (``TetGrid.edges``) to report
            ``edge_idx``; without it ``edge_idx`` is None.
    Returns:
        ``(verts [Vm, 3], faces int32 [Fm, 3], edge_verts int32 [Vm, 2], edge_idx int32 [Vm] | None)``.
    """
    device = verts_nx3.device
    tets = tets_tx4.long()
    base = torch.tensor(BASE_TET_EDGES, dtype=torch.long, device=device)
    with torch.no_grad():
        inside = sdf_n < 0
        occ_tx4 = inside[tets]
        occ_sum = occ_tx4.sum(-1)
        valid = (occ_sum > 0) & (occ_sum < 4)
        tets_v = tets[valid]
        pairs = tets_v[:, base].reshape(-1, 2)
        pairs, _ = pairs.sort(dim=1)
        uniq, inv = torch.unique(pairs, dim=0, return_inverse=True)
        crossing = inside[uniq[:, 0]] != inside[uniq[:, 1]]
        mapping = torch.full((uniq.shape[0],), -1, dtype=torch.long, device=device)
        mapping[crossing] = torch.arange(int(crossing.sum()), device=device)
        tet_vid = mapping[inv].reshape(-1, 6)
        edge_verts = uniq[crossing]

        case = (occ_tx4[valid].long() * (2 ** torch.arange(4, device=device))).sum(-1)
        table = torch.tensor(TRIANGLE_TABLE, dtype=torch.long, device=device)
        ntri = torch.tensor(NUM_TRIANGLES, dtype=torch.long, device=device)[case]
        # triangle k of tet t: local edges table[case, 3k:3k+3] (tet order, then k)
        tet_of_tri = torch.repeat_interleave(torch.arange(case.shape[0], device=device), ntri)
        first = torch.repeat_interleave(torch.cumsum(ntri, 0) - ntri, ntri)
        k = torch.arange(tet_of_tri.shape[0], device=device) - first
        local = table[case[tet_of_tri]].reshape(-1, 2, 3)[torch.arange(k.shape[0], device=device), k]
        faces = torch.gather(tet_vid[tet_of_tri], 1, local)

        edge_idx = None
        if edges_ex2 is not None:
            n = verts_nx3.shape[0]
            keys = edges_ex2[:, 0].long() * n + edges_ex2[:, 1].long()
            edge_idx = torch.searchsorted(keys, edge_verts[:, 0] * n + edge_verts[:, 1]).to(torch.int32)

    verts = edge_interp_ref(verts_nx3, sdf_n, edge_verts)
    return verts, faces.to(torch.int32).reshape(-1, 3), edge_verts.to(torch.int32), edge_idx
