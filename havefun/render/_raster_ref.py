"""Plain-torch reference twins of the Warp rasterizer kernels (slow, differentiable by autograd).

They follow the same definitions as :mod:`havefun.render._raster_wp` (read its docstring for the
algorithms) but are written independently, with torch ops only:

* ``rasterize_ref`` expands every (triangle, bounding-box pixel) fragment of a view with
  ``repeat_interleave``, tests the pixel centres with the same watertight edge functions, and
  resolves the depth test in two passes (``scatter_reduce("amin")`` of the depth, then of the id
  among the fragments at that depth) -- no 64-bit key packing, so it also checks the Warp key.
  The barycentrics of the winners are then recomputed from ``pos_clip`` with differentiable torch
  ops, so autograd gives the reference gradient.
* ``interpolate_ref`` gathers and blends the attributes (autograd w.r.t. ``attr`` and ``rast``).
* ``antialias_ref`` analyses all neighbouring pixel pairs at once and adds the blends with
  ``index_add`` (autograd w.r.t. ``color`` and ``pos_clip``).

They compute in the dtype of their floating inputs (float64 works, for ``gradcheck``) and take
the same, already validated arguments as the public functions in :mod:`havefun.render.rasterize`.
"""

from __future__ import annotations

import torch

__all__ = ["rasterize_ref", "interpolate_ref", "antialias_ref", "edge_partners", "edge_topology"]

_AA_EPS = 0.0625
_AA_WALK = 32  # as _raster_wp.AA_WALK


def edge_partners(tri: torch.Tensor) -> torch.Tensor:
    """The partner half-edge of each triangle edge: ``partner [F, 3]`` int32 (same device as ``tri``).

    ``partner[t, k] = 3 t' + k'`` names the edge of another triangle ``t'`` that shares the edge of
    ``t`` facing its vertex ``k`` (the edge ``(tri[t, k+1], tri[t, k+2])``, undirected; ``k'`` is
    the vertex of ``t'`` facing it), or -1 when the edge is a boundary edge. For a non-manifold edge
    (3+ triangles) one of the others is taken. Triangles with a repeated vertex index get -1
    everywhere and match nothing.
    """
    F = tri.shape[0]
    if F == 0:
        return torch.empty((0, 3), dtype=torch.int32, device=tri.device)
    v = tri.long()
    a = v[:, [1, 2, 0]]
    b = v[:, [2, 0, 1]]
    key = torch.minimum(a, b) * (1 << 32) + torch.maximum(a, b)  # [F, 3]
    degenerate = (v[:, 0] == v[:, 1]) | (v[:, 1] == v[:, 2]) | (v[:, 2] == v[:, 0])
    uniq = -1 - torch.arange(3 * F, device=tri.device).view(F, 3)
    key = torch.where(degenerate[:, None], uniq, key).reshape(-1)
    order = torch.argsort(key, stable=True)
    ks = key[order]
    n = ks.numel()
    same_next = torch.zeros(n, dtype=torch.bool, device=tri.device)
    same_prev = torch.zeros(n, dtype=torch.bool, device=tri.device)
    same_next[:-1] = ks[:-1] == ks[1:]
    same_prev[1:] = ks[1:] == ks[:-1]
    pos_in_sorted = torch.arange(n, device=tri.device)
    partner = torch.where(same_next, pos_in_sorted + 1, torch.where(same_prev, pos_in_sorted - 1, -1))
    partner_occ = torch.where(partner >= 0, order[partner.clamp(min=0)], -1)  # flat (t*3+k) index
    out = torch.empty(n, dtype=torch.long, device=tri.device)
    out[order] = partner_occ
    return out.view(F, 3).to(torch.int32)


def opposite_vertices(tri: torch.Tensor, partner: torch.Tensor) -> torch.Tensor:
    """``opp [F, 3]`` int32: the vertex of each partner half-edge (``tri.flatten()[partner]``), -1 where none."""
    p = partner.long()
    return torch.where(p >= 0, tri.reshape(-1).long()[p.clamp(min=0)], -1).to(torch.int32)


def edge_topology(tri: torch.Tensor) -> torch.Tensor:
    """Opposite vertex across each triangle edge: ``opp [F, 3]`` int32 (same device as ``tri``).

    ``opp[t, k]`` is the vertex, opposite the edge, of another triangle that shares the edge of
    ``t`` facing its vertex ``k`` (:func:`edge_partners`), or -1 when the edge is a boundary edge.
    """
    return opposite_vertices(tri, edge_partners(tri))


def _to_pixel(p: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Pixel coordinates ``[..., 2]`` of clip-space points ``[..., 4]``."""
    iw = 1.0 / p[..., 3]
    return torch.stack([(p[..., 0] * iw + 1.0) * (width * 0.5), (p[..., 1] * iw + 1.0) * (height * 0.5)], -1)


def _orient(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])


def _edge_values(a, b, s, px, py):
    """Interior-positive, watertight edge function of edge a->b (per fragment) at (px, py)."""
    swap = (a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1]))
    o = torch.where(swap[:, None], b, a)
    d = torch.where(swap[:, None], a - b, b - a)
    sg = torch.where(swap, -s, s)
    e = sg * (d[:, 0] * (py - o[:, 1]) - d[:, 1] * (px - o[:, 0]))
    dix = s * (b[:, 0] - a[:, 0])
    diy = s * (b[:, 1] - a[:, 1])
    tl = (diy > 0) | ((diy == 0) & (dix > 0))
    return (e > 0) | ((e == 0) & tl), e


@torch.no_grad()
def _winners(pos_v: torch.Tensor, tri: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Front triangle id per pixel ``[H * W]`` (int64, -1 = background) of one view ``pos_v [V, 4]``."""
    dev = pos_v.device
    F = tri.shape[0]
    tl = tri.long()
    p = pos_v[tl]  # [F, 3, 4]
    s = _to_pixel(p, width, height)  # [F, 3, 2]
    area = _orient(s[:, 0], s[:, 1], s[:, 2])
    valid = (p[..., 3] > 0).all(1) & (area != 0) & torch.isfinite(area)
    lo = s.amin(1) - 0.5
    hi = s.amax(1) - 0.5
    j0 = torch.ceil(lo[:, 0].clamp(-1, width)).long().clamp(min=0)
    j1 = torch.floor(hi[:, 0].clamp(-1, width)).long().clamp(max=width - 1)
    i0 = torch.ceil(lo[:, 1].clamp(-1, height)).long().clamp(min=0)
    i1 = torch.floor(hi[:, 1].clamp(-1, height)).long().clamp(max=height - 1)
    bw = (j1 - j0 + 1).clamp(min=0)
    bh = (i1 - i0 + 1).clamp(min=0)
    counts = torch.where(valid, bw * bh, 0)
    owner = torch.repeat_interleave(torch.arange(F, device=dev), counts)
    empty = torch.full((height * width,), -1, dtype=torch.long, device=dev)
    if owner.numel() == 0:
        return empty
    start = torch.cumsum(counts, 0) - counts
    local = torch.arange(owner.numel(), device=dev) - start[owner]
    jj = j0[owner] + local % bw[owner]
    ii = i0[owner] + local // bw[owner]
    px = jj.to(s.dtype) + 0.5
    py = ii.to(s.dtype) + 0.5
    sf = s[owner]
    sign = torch.sign(area)[owner]
    in0, e0 = _edge_values(sf[:, 1], sf[:, 2], sign, px, py)
    in1, e1 = _edge_values(sf[:, 2], sf[:, 0], sign, px, py)
    in2, e2 = _edge_values(sf[:, 0], sf[:, 1], sign, px, py)
    den = e0 + e1 + e2
    zk = p[owner][..., 2] / p[owner][..., 3]  # [N, 3]
    zw = zk[:, 0] + (e1 * (zk[:, 1] - zk[:, 0]) + e2 * (zk[:, 2] - zk[:, 0])) / den
    keep = in0 & in1 & in2 & (den > 0) & torch.isfinite(zw)
    pix = (ii * width + jj)[keep]
    zw = zw[keep]
    fid = owner[keep]
    # pass 1: nearest depth per pixel; pass 2: smallest id among the fragments at that depth
    zmin = torch.full((height * width,), float("inf"), dtype=zw.dtype, device=dev)
    zmin = zmin.scatter_reduce(0, pix, zw, reduce="amin")
    at_min = zw == zmin[pix]
    big = torch.full((height * width,), F, dtype=torch.long, device=dev)
    best = big.scatter_reduce(0, pix[at_min], fid[at_min], reduce="amin")
    return torch.where(best < F, best, empty)


def _clip_bary(p0, p1, p2, px, py):
    a0 = p0[..., 0] - px * p0[..., 3]
    a1 = p1[..., 0] - px * p1[..., 3]
    a2 = p2[..., 0] - px * p2[..., 3]
    b0 = p0[..., 1] - py * p0[..., 3]
    b1 = p1[..., 1] - py * p1[..., 3]
    b2 = p2[..., 1] - py * p2[..., 3]
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    d = c0 + c1 + c2
    return c0 / d, c1 / d, c2 / d


def rasterize_ref(pos_clip: torch.Tensor, tri: torch.Tensor, resolution: tuple[int, int]) -> torch.Tensor:
    """Torch twin of :func:`havefun.render.rasterize` (``rast [B, H, W, 4]`` in ``pos_clip``'s dtype)."""
    H, W = resolution
    B = pos_clip.shape[0]
    dev, dt = pos_clip.device, pos_clip.dtype
    rast = torch.zeros((B, H, W, 4), dtype=dt, device=dev)
    if B == 0 or tri.shape[0] == 0 or pos_clip.shape[1] == 0:
        return rast
    tl = tri.long()
    jj, ii = torch.meshgrid(torch.arange(W, device=dev), torch.arange(H, device=dev), indexing="xy")
    ndc_x = ((2 * jj + 1).to(dt) / W - 1.0).reshape(-1)
    ndc_y = ((2 * ii + 1).to(dt) / H - 1.0).reshape(-1)
    views = []
    for b in range(B):
        fid = _winners(pos_clip[b], tri, H, W)  # [H*W]
        cov = fid >= 0
        pix = cov.nonzero()[:, 0]
        f = fid[pix]
        pv = pos_clip[b][tl[f]]  # [N, 3, 4], differentiable
        px, py = ndc_x[pix], ndc_y[pix]
        l0, l1, l2 = _clip_bary(pv[:, 0], pv[:, 1], pv[:, 2], px, py)
        zc = l0 * pv[:, 0, 2] + l1 * pv[:, 1, 2] + l2 * pv[:, 2, 2]
        wc = l0 * pv[:, 0, 3] + l1 * pv[:, 1, 3] + l2 * pv[:, 2, 3]
        vals = torch.stack([l0, l1, zc / wc, (f + 1).to(dt)], -1)
        views.append(torch.zeros((H * W, 4), dtype=dt, device=dev).index_put((pix,), vals))
    return torch.stack(views).view(B, H, W, 4)


def interpolate_ref(attr: torch.Tensor, rast: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Torch twin of :func:`havefun.render.interpolate` (``[B, H, W, C]``)."""
    B, H, W, _ = rast.shape
    if attr.ndim == 2:
        attr = attr[None].expand(B, -1, -1)
    C = attr.shape[-1]
    fid = rast[..., 3].long() - 1
    cov = fid >= 0
    out = torch.zeros((B, H, W, C), dtype=torch.promote_types(attr.dtype, rast.dtype), device=rast.device)
    if tri.shape[0] == 0 or not bool(cov.any()):
        return out + 0.0 * attr.sum() + 0.0 * rast.sum()  # keep the graph for grads
    bi, ii, jj = cov.nonzero(as_tuple=True)
    idx = tri.long()[fid[bi, ii, jj]]  # [N, 3]
    u = rast[bi, ii, jj, 0][:, None]
    v = rast[bi, ii, jj, 1][:, None]
    a0, a1, a2 = attr[bi, idx[:, 0]], attr[bi, idx[:, 1]], attr[bi, idx[:, 2]]
    vals = u * a0 + v * a1 + (1.0 - u - v) * a2
    return out.index_put((bi, ii, jj), vals)


def _crossing(ra: torch.Tensor, rb: torch.Tensor, ds: torch.Tensor) -> torch.Tensor:
    """``ds * x`` of the crossing of edges (ra, rb) ``[N, 2]`` with the line y = 0, or -1e30."""
    cross = (ra[:, 1] >= 0) != (rb[:, 1] >= 0)
    den = torch.where(cross, rb[:, 1] - ra[:, 1], torch.ones_like(ra[:, 1]))
    xc = ds * (ra[:, 0] * rb[:, 1] - ra[:, 1] * rb[:, 0]) / den
    return torch.where(cross, xc, torch.full_like(xc, -1.0e30))


def _aa_pairs(color, rast, pos, tri, partner, d):
    """Blends of all pairs in direction d (0: right, 1: down): (target flat index, value [N, C])."""
    B, H, W, C = color.shape
    dev = color.device
    if d == 0:
        i0, j0 = torch.meshgrid(torch.arange(H, device=dev), torch.arange(W - 1, device=dev), indexing="ij")
    else:
        i0, j0 = torch.meshgrid(torch.arange(H - 1, device=dev), torch.arange(W, device=dev), indexing="ij")
    i1, j1 = i0 + d, j0 + 1 - d
    t0 = rast[:, i0, j0, 3].long() - 1  # [B, h, w]
    t1 = rast[:, i1, j1, 3].long() - 1
    z0 = rast[:, i0, j0, 2]
    z1 = rast[:, i1, j1, 2]
    bb, pi, pj = (t0 != t1).nonzero(as_tuple=True)
    if bb.numel() == 0:
        return None
    t0, t1, z0, z1 = t0[bb, pi, pj], t1[bb, pi, pj], z0[bb, pi, pj], z1[bb, pi, pj]
    i0, j0, i1, j1 = i0[pi, pj], j0[pi, pj], i1[pi, pj], j1[pi, pj]
    pick1 = (t0 < 0) | ((t1 >= 0) & ((z1 < z0) | ((z1 == z0) & (t1 < t0))))
    t = torch.where(pick1, t1, t0)
    ds = torch.where(pick1, -1.0, 1.0).to(pos.dtype)
    ii_in = torch.where(pick1, i1, i0)
    ji_in = torch.where(pick1, j1, j0)
    ii_out = torch.where(pick1, i0, i1)
    ji_out = torch.where(pick1, j0, j1)
    centre = torch.stack([ji_in.to(pos.dtype) + 0.5, ii_in.to(pos.dtype) + 0.5], -1)
    ar = torch.arange(t.numel(), device=dev)
    bcol = bb[:, None]
    with torch.no_grad():
        # walk from the front triangle across inner edges that cross between the two centres, to
        # the silhouette edge (at most _AA_WALK triangles); done: found (ok) or given up
        k = torch.zeros_like(t)
        ok = torch.zeros_like(t, dtype=torch.bool)
        active = torch.ones_like(t, dtype=torch.bool)
        part = partner.long()
        opp = opposite_vertices(tri, partner).long()
        for _ in range(_AA_WALK):
            q = _to_pixel(pos[bcol, tri.long()[t]], W, H) - centre[:, None]
            area = _orient(q[:, 0], q[:, 1], q[:, 2])
            r = q.flip(-1) if d == 1 else q
            xs = torch.stack([_crossing(r[:, (e + 1) % 3], r[:, (e + 2) % 3], ds) for e in range(3)], -1)
            kk = xs.argmax(-1)  # first maximum, as the Warp kernel's strict '>' scan
            dcv = xs[ar, kk]
            inside = (dcv > -_AA_EPS) & (dcv < 1.0 + _AA_EPS)
            p = part[t, kk]
            qa, qb = q[ar, (kk + 1) % 3], q[ar, (kk + 2) % 3]
            qo = _to_pixel(pos[bb, opp[t, kk].clamp(min=0)], W, H) - centre
            sil = (p < 0) | ((_orient(qo, qa, qb) >= 0) == (area >= 0))
            ra, rb = r[ar, (kk + 1) % 3], r[ar, (kk + 2) % 3]
            steep = (rb[:, 1] - ra[:, 1]).abs() >= (rb[:, 0] - ra[:, 0]).abs()
            found = active & inside & sil
            ok = ok | (found & steep)
            k = torch.where(found, kk, k)
            active = active & inside & ~sil
            t = torch.where(active, torch.div(p, 3, rounding_mode="floor").clamp(min=0), t)
            if not bool(active.any()):
                break
    # the crossing of the silhouette edge found, differentiable w.r.t. its two vertices
    vid = tri.long()[t]  # [N, 3]
    q = _to_pixel(pos[bcol, vid], W, H) - centre[:, None]  # [N, 3, 2]
    r = q.flip(-1) if d == 1 else q  # frame where the pair is horizontal
    dc = _crossing(r[ar, (k + 1) % 3], r[ar, (k + 2) % 3], ds)
    alpha = 0.5 - dc.clamp(0.0, 1.0)
    ok = ok & (alpha.detach() != 0)
    alpha, bb = alpha[ok], bb[ok]
    ii_in, ji_in, ii_out, ji_out = ii_in[ok], ji_in[ok], ii_out[ok], ji_out[ok]
    flat_in = (bb * H + ii_in) * W + ji_in
    flat_out = (bb * H + ii_out) * W + ji_out
    target = torch.where(alpha.detach() > 0, flat_in, flat_out)
    cf = color.reshape(B * H * W, C)
    return target, alpha[:, None] * (cf[flat_out] - cf[flat_in])


def antialias_ref(
    color: torch.Tensor, rast: torch.Tensor, pos_clip: torch.Tensor, tri: torch.Tensor, partner: torch.Tensor | None = None
) -> torch.Tensor:
    """Torch twin of :func:`havefun.render.antialias` (``[B, H, W, C]``); ``partner``: :func:`edge_partners` of ``tri``."""
    B, H, W, C = color.shape
    if partner is None:
        partner = edge_partners(tri)
    out = color.reshape(B * H * W, C)
    if tri.shape[0] > 0:
        for d in (0, 1):
            res = _aa_pairs(color, rast, pos_clip, tri, partner, d)
            if res is not None:
                target, vals = res
                out = out.index_add(0, target, vals.to(out.dtype))
    return out.reshape(B, H, W, C)
