"""Warp kernels of the marching tetrahedra (CPU and CUDA).

Topology (no gradients, ``enable_backward=False``):

1. ``_edge_flag_kernel``   per grid edge: 1 when its two vertices lie on different sides.
2. ``_tet_case_kernel``    per tet: the 4-bit sign case and its triangle count.
3. (torch) inclusive prefix sums of both; one host read of the two totals sizes the outputs.
4. ``_emit_verts_kernel``  per grid edge: crossing edge ``e`` becomes output vertex ``scan[e] - 1``.
5. ``_emit_faces_kernel``  per tet: writes its 0/1/2 triangles at ``tri_scan[t] - ntri[t]``.

Geometry (differentiable, hand-written adjoint): ``_interp_fwd_kernel`` / ``_interp_bwd_kernel``
evaluate paper Eq. 6 per output vertex and scatter its adjoint to the two grid vertices with
atomics. Both are generic over float32 / float64 (float64 serves ``gradcheck``).
"""

from __future__ import annotations

from typing import Any

import torch

from .._warp import arr, device_of, launch, stream_of, to_wp, wp
from ._dmtet_ref import NUM_TRIANGLES, TRIANGLE_TABLE

__all__ = ["extract_topology", "edge_interp"]


@wp.kernel(enable_backward=False)
def _edge_flag_kernel(
    inside: wp.array(dtype=wp.uint8),
    edges: wp.array2d(dtype=wp.int32),
    flag: wp.array(dtype=wp.int32),
):
    e = wp.tid()
    if inside[edges[e, 0]] != inside[edges[e, 1]]:
        flag[e] = 1
    else:
        flag[e] = 0


@wp.kernel(enable_backward=False)
def _tet_case_kernel(
    inside: wp.array(dtype=wp.uint8),
    tets: wp.array2d(dtype=wp.int32),
    num_tri_table: wp.array(dtype=wp.int32),
    case_out: wp.array(dtype=wp.int32),
    ntri_out: wp.array(dtype=wp.int32),
):
    t = wp.tid()
    c = int(0)
    if inside[tets[t, 0]] != wp.uint8(0):
        c = c | 1
    if inside[tets[t, 1]] != wp.uint8(0):
        c = c | 2
    if inside[tets[t, 2]] != wp.uint8(0):
        c = c | 4
    if inside[tets[t, 3]] != wp.uint8(0):
        c = c | 8
    case_out[t] = c
    ntri_out[t] = num_tri_table[c]


@wp.kernel(enable_backward=False)
def _emit_verts_kernel(
    flag: wp.array(dtype=wp.int32),
    edge_scan: wp.array(dtype=wp.int32),
    edges: wp.array2d(dtype=wp.int32),
    out_edge: wp.array(dtype=wp.int32),
    out_edge_verts: wp.array2d(dtype=wp.int32),
):
    e = wp.tid()
    if flag[e] != 0:
        i = edge_scan[e] - 1
        out_edge[i] = e
        out_edge_verts[i, 0] = edges[e, 0]
        out_edge_verts[i, 1] = edges[e, 1]


@wp.kernel(enable_backward=False)
def _emit_faces_kernel(
    tet_case: wp.array(dtype=wp.int32),
    ntri: wp.array(dtype=wp.int32),
    tri_scan: wp.array(dtype=wp.int32),
    tet_edges: wp.array2d(dtype=wp.int32),
    edge_scan: wp.array(dtype=wp.int32),
    tri_table: wp.array2d(dtype=wp.int32),
    faces: wp.array2d(dtype=wp.int32),
):
    t = wp.tid()
    n = ntri[t]
    if n == 0:
        return
    c = tet_case[t]
    base = tri_scan[t] - n
    for k in range(n):
        for j in range(3):
            local = tri_table[c, 3 * k + j]
            faces[base + k, j] = edge_scan[tet_edges[t, local]] - 1


@wp.kernel(enable_backward=False)
def _interp_fwd_kernel(
    pos: wp.array2d(dtype=Any),
    sdf: wp.array(dtype=Any),
    edge_verts: wp.array2d(dtype=wp.int32),
    out: wp.array2d(dtype=Any),
):
    i = wp.tid()
    a = edge_verts[i, 0]
    b = edge_verts[i, 1]
    sa = sdf[a]
    sb = sdf[b]
    d = sb - sa
    for c in range(3):
        out[i, c] = (pos[a, c] * sb - pos[b, c] * sa) / d


@wp.kernel(enable_backward=False)
def _interp_bwd_kernel(
    pos: wp.array2d(dtype=Any),
    sdf: wp.array(dtype=Any),
    edge_verts: wp.array2d(dtype=wp.int32),
    grad_out: wp.array2d(dtype=Any),
    need_pos: int,
    need_sdf: int,
    grad_pos: wp.array2d(dtype=Any),
    grad_sdf: wp.array(dtype=Any),
):
    i = wp.tid()
    a = edge_verts[i, 0]
    b = edge_verts[i, 1]
    sa = sdf[a]
    sb = sdf[b]
    d = sb - sa
    wa = sb / d
    wb = -sa / d
    # d v / d s_a = s_b (v_a - v_b) / d^2 ; d v / d s_b = -s_a (v_a - v_b) / d^2
    dot = sa - sa  # zero of the right type
    for c in range(3):
        g = grad_out[i, c]
        if need_pos != 0:
            wp.atomic_add(grad_pos, a, c, g * wa)
            wp.atomic_add(grad_pos, b, c, g * wb)
        dot += g * (pos[a, c] - pos[b, c])
    if need_sdf != 0:
        dd = dot / (d * d)
        wp.atomic_add(grad_sdf, a, sb * dd)
        wp.atomic_add(grad_sdf, b, -sa * dd)


for _T in (wp.float32, wp.float64):
    wp.overload(
        _interp_fwd_kernel,
        {"pos": wp.array2d(dtype=_T), "sdf": wp.array(dtype=_T), "out": wp.array2d(dtype=_T)},
    )
    wp.overload(
        _interp_bwd_kernel,
        {
            "pos": wp.array2d(dtype=_T),
            "sdf": wp.array(dtype=_T),
            "grad_out": wp.array2d(dtype=_T),
            "grad_pos": wp.array2d(dtype=_T),
            "grad_sdf": wp.array(dtype=_T),
        },
    )

_TABLES: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}


def _tables(device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    key = torch.device(device)
    if key not in _TABLES:
        _TABLES[key] = (
            torch.tensor(TRIANGLE_TABLE, dtype=torch.int32, device=key),
            torch.tensor(NUM_TRIANGLES, dtype=torch.int32, device=key),
        )
    return _TABLES[key]


def extract_topology(sdf_n, tets_tx4, edges_ex2, tet_edges_tx6):
    """Marching-tets topology on the device of ``sdf_n`` (no gradients).

    Args:
        sdf_n: float ``[Nv]``; tets_tx4, edges_ex2, tet_edges_tx6: int32 grid topology
            (see :class:`havefun.geometry.tetgrid.TetGrid`), contiguous, same device.
    Returns:
        ``(faces int32 [Fm, 3], edge_idx int32 [Vm], edge_verts int32 [Vm, 2])``. Output vertex
        ``i`` lies on grid edge ``edge_idx[i]`` (vertices in increasing edge order); faces in tet
        order. The only host synchronisation is the read of the two output sizes.
    """
    device = sdf_n.device
    wdev = device_of(sdf_n)
    stream = stream_of(sdf_n)
    n_edges, n_tets = int(edges_ex2.shape[0]), int(tets_tx4.shape[0])
    tri_table, num_tri = _tables(device)

    with torch.no_grad():
        inside = (sdf_n.detach() < 0).to(torch.uint8)
    flag = torch.empty(n_edges, dtype=torch.int32, device=device)
    case = torch.empty(n_tets, dtype=torch.int32, device=device)
    ntri = torch.empty(n_tets, dtype=torch.int32, device=device)
    w_inside = arr(inside, dtype=wp.uint8)
    w_edges = arr(edges_ex2)
    w_tets = arr(tets_tx4)
    if n_edges:
        launch(_edge_flag_kernel, n_edges, [w_inside, w_edges, arr(flag)], wdev, stream)
    if n_tets:
        launch(_tet_case_kernel, n_tets, [w_inside, w_tets, arr(num_tri), arr(case), arr(ntri)], wdev, stream)
    edge_scan = torch.cumsum(flag, 0, dtype=torch.int32)
    tri_scan = torch.cumsum(ntri, 0, dtype=torch.int32)
    zero = torch.zeros(1, dtype=torch.int32, device=device)
    totals = torch.cat([edge_scan[-1:] if n_edges else zero, tri_scan[-1:] if n_tets else zero])
    n_out_verts, n_out_faces = (int(x) for x in totals.tolist())  # the one host sync

    edge_idx = torch.empty(n_out_verts, dtype=torch.int32, device=device)
    edge_verts = torch.empty((n_out_verts, 2), dtype=torch.int32, device=device)
    faces = torch.empty((n_out_faces, 3), dtype=torch.int32, device=device)
    if n_out_verts:
        launch(
            _emit_verts_kernel,
            n_edges,
            [arr(flag), arr(edge_scan), w_edges, arr(edge_idx), arr(edge_verts)],
            wdev,
            stream,
        )
    if n_out_faces:
        launch(
            _emit_faces_kernel,
            n_tets,
            [arr(case), arr(ntri), arr(tri_scan), arr(tet_edges_tx6), arr(edge_scan), arr(tri_table), arr(faces)],
            wdev,
            stream,
        )
    return faces, edge_idx, edge_verts


class _EdgeInterpFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, verts_nx3, sdf_n, edge_verts_mx2):
        verts_nx3 = verts_nx3.detach().contiguous()
        sdf_n = sdf_n.detach().contiguous()
        ctx.save_for_backward(verts_nx3, sdf_n, edge_verts_mx2)
        m = int(edge_verts_mx2.shape[0])
        out = torch.empty((m, 3), dtype=verts_nx3.dtype, device=verts_nx3.device)
        if m:
            launch(
                _interp_fwd_kernel,
                m,
                [to_wp(verts_nx3), to_wp(sdf_n), to_wp(edge_verts_mx2), to_wp(out)],
                device_of(verts_nx3),
                stream_of(verts_nx3),
            )
        return out

    @staticmethod
    def backward(ctx, grad_out):
        verts_nx3, sdf_n, edge_verts_mx2 = ctx.saved_tensors
        need_pos, need_sdf = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_pos = torch.zeros_like(verts_nx3)
        grad_sdf = torch.zeros_like(sdf_n)
        m = int(edge_verts_mx2.shape[0])
        if m and (need_pos or need_sdf):
            launch(
                _interp_bwd_kernel,
                m,
                [
                    to_wp(verts_nx3),
                    to_wp(sdf_n),
                    to_wp(edge_verts_mx2),
                    to_wp(grad_out.to(verts_nx3.dtype).contiguous()),
                    int(need_pos),
                    int(need_sdf),
                    to_wp(grad_pos),
                    to_wp(grad_sdf),
                ],
                device_of(verts_nx3),
                stream_of(verts_nx3),
            )
        return (grad_pos if need_pos else None), (grad_sdf if need_sdf else None), None


def edge_interp(verts_nx3, sdf_n, edge_verts_mx2):
    """Warp twin of :func:`havefun.geometry._dmtet_ref.edge_interp_ref` (paper Eq. 6), with a
    hand-written backward. ``verts_nx3`` and ``sdf_n`` share a float dtype (float32 or float64)."""
    return _EdgeInterpFn.apply(verts_nx3, sdf_n, edge_verts_mx2)
