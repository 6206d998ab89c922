"""Warp kernels of the differentiable rasterizer (``rasterize``, ``interpolate``, ``antialias``).

The public, validated entry points are in :mod:`havefun.render.rasterize`; this module holds the
kernels and thin launchers that take *already validated*, contiguous float32/int32 torch tensors.
Every kernel is written once and runs on ``cpu`` and ``cuda`` (Warp's CPU backend is
single-threaded, so the launch shapes differ a little, see :func:`_raster_threads`). All kernels
are compiled with ``enable_backward=False``: gradients are the analytic kernels below, wired into
torch autograd by :mod:`havefun.render.rasterize`.

Pixel space and coverage
------------------------
A clip-space vertex ``(x, y, z, w)`` maps to pixel coordinates ``sx = (x/w + 1) W/2``,
``sy = (y/w + 1) H/2``; the centre of pixel ``(row i, column j)`` is ``(j + 0.5, i + 0.5)``
(docs/conventions.md: row ``i`` at ``y_ndc = (2i+1)/H - 1``). A pixel is covered when its centre
is inside the triangle, evaluated with three edge functions. Two rules make the coverage
*watertight* (a pixel centre on an edge shared by two triangles is drawn exactly once):

* each edge function is evaluated with its two endpoints in a canonical (lexicographic) order
  and the sign applied afterwards, so the two triangles of a shared edge compute bit-identical
  values of opposite sign;
* a centre exactly on an edge (edge function ``== 0``) belongs to the triangle for which the
  edge, oriented with the interior on its left-hand (positive) side, points to ``+y`` (or to
  ``+x`` when horizontal) -- a "top-left" rule: exactly one of the two opposite orientations passes.

Triangles with a vertex at ``w <= 0`` are culled (no clipping), as are zero-area triangles and
triangles whose clipped bounding box holds no pixel centre. Both windings are drawn.

Binning (no pixels x triangles pass)
------------------------------------
1. ``_count_kernel`` (one thread per view x triangle) projects the triangle, clips its bounding box
   to the image and counts the ``TILE_W x TILE_H``-pixel tiles of the box (0 when culled).
2. An inclusive prefix sum of the counts (``torch.cumsum``) gives every (view, triangle, tile)
   work item a global index; nothing is copied back to the host.
3. ``_raster_kernel`` runs a grid-stride loop over the work items: a thread finds the owner of its
   item by a galloping + binary search in the prefix sum (warm-started from its previous item, so
   the single CPU thread walks the list linearly), recomputes the triangle setup (cheaper than
   storing it) and tests the at most ``TILE_W x TILE_H`` pixel centres of its tile. A big triangle
   is thereby spread over many threads; a small one costs one item. The launch size does not
   depend on the (device-side) item count, so no host synchronisation is needed.

Depth test
----------
Each covered pixel computes its screen-space-linear ``z/w`` and issues one 64-bit ``atomic_min``
of the key ``(ordered_bits(z/w) << 32) + triangle_id``, where ``ordered_bits`` maps the float's bit
pattern to a signed integer of the same order (negative floats get their 31 low bits flipped).
The smallest depth wins and equal depths go to the smaller triangle id, whatever the thread
order: the result is deterministic. ``_resolve_kernel`` (one thread per pixel) decodes the winner
and writes ``rast = (u, v, z/w, id + 1)``.

Barycentrics and their gradient
-------------------------------
For a pixel at NDC ``(px, py)`` let ``a_k = x_k - px w_k`` and ``b_k = y_k - py w_k``. The
perspective-correct barycentrics ``lambda_k`` of the surface point seen through the pixel solve
``sum lambda_k a_k = sum lambda_k b_k = 0``, ``sum lambda_k = 1``, so ``lambda_k = c_k / D`` with
``c_0 = a_1 b_2 - a_2 b_1``, ``c_1 = a_2 b_0 - a_0 b_2``, ``c_2 = a_0 b_1 - a_1 b_0``, ``D = sum c_k``;
``u = lambda_0``, ``v = lambda_1``, and ``z/w = (sum lambda_k z_k) / (sum lambda_k w_k)``. These
are rational in the clip coordinates, so the backward pass (``_rasterize_bwd_kernel``) is the
chain rule through ``c_k`` and ``a_k, b_k`` (written out in the kernel), accumulated into the
vertex gradients with atomics. Which triangle covers a pixel carries no gradient.

Antialiasing (Laine et al. 2020, as nvdiffrast's ``antialias``)
--------------------------------------------------------------
``_aa_analyse_kernel`` looks at each pixel's right and down neighbour. Where the triangle ids
differ it takes the front-most triangle of the two (smaller ``z/w``; a background pixel never
wins) and, in a frame where the pair is horizontal and the pixel of that triangle (``P_in``) is
the origin, finds the triangle edge that crosses the line between the two pixel centres on the
side of the other pixel (``P_out``). If that edge is not a silhouette edge but crosses between the
centres, the search *walks* on: to the neighbour triangle across the edge (from the half-edge
pairing, ``edge_partners``), and its exit edge along the same line, up to ``_AA_WALK`` triangles.
nvdiffrast stops at the first triangle, which is right when triangles are larger than pixels;
on a finely tessellated surface (a marching-tets mesh: several triangles per pixel at the
outline) the pixel centre's own triangle is often not the one on the outline, and that pair got
no blend and no silhouette gradient at all. An edge is a silhouette edge when its neighbour
triangle across the edge lies on the same side of the edge as the triangle itself (it folds
away) or there is none. If it is closer to perpendicular to the pair than to
parallel (so each edge is treated in one direction only), its crossing at distance ``dc`` from
``P_in`` (in pixels) defines ``alpha = 0.5 - clamp(dc, 0, 1)``: for ``alpha > 0`` the edge cuts
``P_in``'s half and ``P_in`` moves towards ``P_out``'s colour, otherwise ``P_out`` is covered by the
triangle and moves towards ``P_in``'s: ``out[T] += alpha (c[P_out] - c[P_in])``, ``T = P_in`` if
``alpha > 0`` else ``P_out``. ``_aa_apply_kernel`` gathers the (up to four) pair contributions of
each pixel, so the forward pass needs no float atomics and is deterministic.

The backward pass (``_aa_bwd_kernel``) gathers the colour gradients the same way and pushes
``d loss / d alpha = g[T] . (c[P_out] - c[P_in])`` to the two edge vertices through the crossing
point ``xc = (x_a y_b - y_a x_b) / (y_b - y_a)`` of the edge ``(a, b)``:
``dxc/dx_a = y_b/D``, ``dxc/dx_b = -y_a/D``, ``dxc/dy_a = (xc - x_b)/D``, ``dxc/dy_b = (x_a - xc)/D``
with ``D = y_b - y_a``, then through the projection to clip space. Saturated pairs
(``|alpha| = 0.5``) carry no position gradient.

Determinism
-----------
All forward outputs are bit-reproducible (integer atomics only; gathers instead of float
atomics). The backward passes accumulate vertex (and ``interpolate``'s attribute) gradients with
float atomics, so on CUDA their last bits may vary from run to run, as in nvdiffrast.
"""

from __future__ import annotations

import torch

from havefun._warp import arr, device_of, launch, stream_of, wp

__all__ = [
    "any_nonfinite",
    "TILE_W",
    "TILE_H",
    "rasterize_fwd",
    "rasterize_bwd",
    "interpolate_fwd",
    "interpolate_bwd",
    "antialias_fwd",
    "antialias_bwd",
]

wp.set_module_options({"enable_backward": False})

TILE_W = 8  # work-item tile of a triangle's bounding box, pixels
TILE_H = 8
_TILE_W = wp.constant(TILE_W)
_TILE_H = wp.constant(TILE_H)
_AA_EPS = wp.constant(0.0625)  # accept edge crossings up to 1/16 pixel outside the pair
AA_WALK = 32  # triangles an antialiasing pair's search may cross to reach the silhouette edge
_AA_WALK = wp.constant(AA_WALK)
_KEY_EMPTY = 2**63 - 1  # depth-buffer key of an empty pixel


# ----------------------------------------------------------------------------------------- helpers
@wp.func_native(
    """
union { float f; int i; } u;
u.f = x;
return u.i;
"""
)
def _float_bits(x: float) -> int: ...


@wp.func
def _depth_key(zw: float, f: int) -> wp.int64:
    """64-bit depth-test key: the float's order-preserving bits in the high word, the id low."""
    bits = _float_bits(zw)
    if bits < 0:
        bits = bits ^ 2147483647
    return wp.int64(bits) * wp.int64(4294967296) + wp.int64(f)


@wp.func
def _to_pixel(p: wp.vec4, half_w: float, half_h: float) -> wp.vec2:
    iw = 1.0 / p[3]
    return wp.vec2((p[0] * iw + 1.0) * half_w, (p[1] * iw + 1.0) * half_h)


@wp.func
def _orient(a: wp.vec2, b: wp.vec2, c: wp.vec2) -> float:
    """Twice the signed area of (a, b, c), positive when counter-clockwise in (x, y)."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


@wp.func
def _bbox(s0: wp.vec2, s1: wp.vec2, s2: wp.vec2, width: int, height: int) -> wp.vec4i:
    """Pixels whose centres lie in the triangle's bounding box, clipped: (j0, j1, i0, i1) inclusive."""
    xmin = wp.min(wp.min(s0[0], s1[0]), s2[0])
    xmax = wp.max(wp.max(s0[0], s1[0]), s2[0])
    ymin = wp.min(wp.min(s0[1], s1[1]), s2[1])
    ymax = wp.max(wp.max(s0[1], s1[1]), s2[1])
    fw = float(width)
    fh = float(height)
    j0 = wp.max(int(wp.ceil(wp.clamp(xmin - 0.5, -1.0, fw))), 0)
    j1 = wp.min(int(wp.floor(wp.clamp(xmax - 0.5, -1.0, fw))), width - 1)
    i0 = wp.max(int(wp.ceil(wp.clamp(ymin - 0.5, -1.0, fh))), 0)
    i1 = wp.min(int(wp.floor(wp.clamp(ymax - 0.5, -1.0, fh))), height - 1)
    return wp.vec4i(j0, j1, i0, i1)


@wp.func
def _setup(p0: wp.vec4, p1: wp.vec4, p2: wp.vec4, width: int, height: int):
    """Project a triangle; returns (s0, s1, s2, bbox, area). bbox is empty (j1 < j0) if culled."""
    half_w = float(width) * 0.5
    half_h = float(height) * 0.5
    s0 = _to_pixel(p0, half_w, half_h)
    s1 = _to_pixel(p1, half_w, half_h)
    s2 = _to_pixel(p2, half_w, half_h)
    area = _orient(s0, s1, s2)
    bb = wp.vec4i(0, -1, 0, -1)
    if p0[3] > 0.0 and p1[3] > 0.0 and p2[3] > 0.0:
        if area != 0.0 and wp.isfinite(area):
            bb = _bbox(s0, s1, s2, width, height)
    return s0, s1, s2, bb, area


@wp.func
def _edge_setup(a: wp.vec2, b: wp.vec2, s: float):
    """Canonical form of the edge a->b of a triangle with orientation sign ``s``.

    Returns (origin, delta, sign, top_left) such that the interior-positive edge function is
    ``sign * (delta.x (py - origin.y) - delta.y (px - origin.x))`` -- bit-identical up to sign
    for the two triangles sharing the edge -- and ``top_left`` tells whether a centre exactly on
    the edge belongs to this triangle.
    """
    o = a
    d = b - a
    sg = s
    if a[0] > b[0] or (a[0] == b[0] and a[1] > b[1]):
        o = b
        d = a - b
        sg = -s
    dix = s * (b[0] - a[0])
    diy = s * (b[1] - a[1])
    tl = diy > 0.0 or (diy == 0.0 and dix > 0.0)
    return o, d, sg, tl


@wp.func
def _edge_eval(o: wp.vec2, d: wp.vec2, sg: float, px: float, py: float) -> float:
    return sg * (d[0] * (py - o[1]) - d[1] * (px - o[0]))


@wp.func
def _covers(e: float, tl: bool) -> bool:
    return e > 0.0 or (e == 0.0 and tl)


@wp.func
def _find_owner(scan: wp.array(dtype=wp.int64), item: wp.int64, hint: int) -> int:
    """Index of the first entry of the inclusive prefix sum ``scan`` greater than ``item``.

    ``hint`` is a lower bound of the answer (the owner of an earlier item); galloping from it makes
    a sequential walk O(1) per item and a far jump O(log distance).
    """
    n = scan.shape[0]
    lo = int(hint)
    if scan[lo] > item:
        return lo
    step = int(1)
    hi = lo + 1
    while hi < n - 1 and scan[hi] <= item:
        lo = hi
        step = step * 2
        hi = wp.min(lo + step, n - 1)
    # scan[lo] <= item < scan[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if scan[mid] <= item:
            lo = mid
        else:
            hi = mid
    return hi


@wp.kernel
def _fill_f32_kernel(a: wp.array(dtype=float), value: float, stride: int):
    for k in range(wp.tid(), a.shape[0], stride):
        a[k] = value


@wp.kernel
def _fill_i64_kernel(a: wp.array(dtype=wp.int64), value: wp.int64, stride: int):
    for k in range(wp.tid(), a.shape[0], stride):
        a[k] = value


@wp.kernel
def _nonfinite_kernel(a: wp.array(dtype=float), stride: int, flag: wp.array(dtype=wp.int32)):
    for k in range(wp.tid(), a.shape[0], stride):
        if not wp.isfinite(a[k]):
            flag[0] = 1


# ------------------------------------------------------------------------------------ rasterize
@wp.func
def _off_screen(p0: wp.vec4, p1: wp.vec4, p2: wp.vec4) -> bool:
    """All three vertices beyond one side of the view frustum (``|x| > w`` or ``|y| > w`` on the
    same side): a cheap early out for triangles that :func:`_setup` would cull anyway (their
    pixel-space box lies at least half a pixel outside the image), e.g. most of a crop's mesh."""
    if p0[0] > p0[3] and p1[0] > p1[3] and p2[0] > p2[3]:
        return True
    if p0[0] < -p0[3] and p1[0] < -p1[3] and p2[0] < -p2[3]:
        return True
    if p0[1] > p0[3] and p1[1] > p1[3] and p2[1] > p2[3]:
        return True
    return p0[1] < -p0[3] and p1[1] < -p1[3] and p2[1] < -p2[3]


@wp.kernel
def _count_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    height: int,
    width: int,
    counts: wp.array(dtype=wp.int32),
):
    b, f = wp.tid()
    idx = tri[f]
    p0 = pos[b, idx[0]]
    p1 = pos[b, idx[1]]
    p2 = pos[b, idx[2]]
    n = int(0)
    if not _off_screen(p0, p1, p2):
        s0, s1, s2, bb, area = _setup(p0, p1, p2, width, height)
        if bb[1] >= bb[0] and bb[3] >= bb[2]:
            n = ((bb[1] - bb[0]) // _TILE_W + 1) * ((bb[3] - bb[2]) // _TILE_H + 1)
    counts[b * tri.shape[0] + f] = n


@wp.func
def _raster_item(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    b: int,
    f: int,
    local: int,
    height: int,
    width: int,
    keys: wp.array3d(dtype=wp.int64),
):
    idx = tri[f]
    p0 = pos[b, idx[0]]
    p1 = pos[b, idx[1]]
    p2 = pos[b, idx[2]]
    s0, s1, s2, bb, area = _setup(p0, p1, p2, width, height)
    # tile of the bounding box handled by this item
    nx = (bb[1] - bb[0]) // _TILE_W + 1
    ty = local // nx
    tx = local - ty * nx
    j_lo = bb[0] + tx * _TILE_W
    j_hi = wp.min(j_lo + _TILE_W, bb[1] + 1)
    i_lo = bb[2] + ty * _TILE_H
    i_hi = wp.min(i_lo + _TILE_H, bb[3] + 1)

    s = wp.sign(area)
    o0, d0, g0, tl0 = _edge_setup(s1, s2, s)
    o1, d1, g1, tl1 = _edge_setup(s2, s0, s)
    o2, d2, g2, tl2 = _edge_setup(s0, s1, s)
    z0 = p0[2] / p0[3]
    z1 = p1[2] / p1[3]
    z2 = p2[2] / p2[3]
    for i in range(i_lo, i_hi):
        py = float(i) + 0.5
        for j in range(j_lo, j_hi):
            px = float(j) + 0.5
            e0 = _edge_eval(o0, d0, g0, px, py)
            e1 = _edge_eval(o1, d1, g1, px, py)
            e2 = _edge_eval(o2, d2, g2, px, py)
            if _covers(e0, tl0) and _covers(e1, tl1) and _covers(e2, tl2):
                den = e0 + e1 + e2
                if den > 0.0:
                    # exact for constant depth, so coplanar fronto-parallel ties reach the id rule
                    zw = z0 + (e1 * (z1 - z0) + e2 * (z2 - z0)) / den
                    if wp.isfinite(zw):
                        wp.atomic_min(keys, b, i, j, _depth_key(zw, f))


@wp.kernel
def _raster_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    scan: wp.array(dtype=wp.int64),
    n_threads: int,
    height: int,
    width: int,
    keys: wp.array3d(dtype=wp.int64),
):
    tid = wp.tid()
    n_faces = tri.shape[0]
    total = scan[scan.shape[0] - 1]
    item = wp.int64(tid)
    hint = int(0)
    while item < total:
        t = _find_owner(scan, item, hint)
        hint = t
        start = wp.int64(0)
        if t > 0:
            start = scan[t - 1]
        b = t // n_faces
        _raster_item(pos, tri, b, t - b * n_faces, int(item - start), height, width, keys)
        item = item + wp.int64(n_threads)


@wp.func
def _clip_bary(p0: wp.vec4, p1: wp.vec4, p2: wp.vec4, px: float, py: float) -> wp.vec3:
    """Perspective-correct barycentrics (lambda_0, lambda_1, lambda_2) at NDC (px, py)."""
    a0 = p0[0] - px * p0[3]
    a1 = p1[0] - px * p1[3]
    a2 = p2[0] - px * p2[3]
    b0 = p0[1] - py * p0[3]
    b1 = p1[1] - py * p1[3]
    b2 = p2[1] - py * p2[3]
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    inv = 1.0 / (c0 + c1 + c2)
    return wp.vec3(c0 * inv, c1 * inv, c2 * inv)


@wp.kernel
def _resolve_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    keys: wp.array3d(dtype=wp.int64),
    key_empty: wp.int64,
    rast: wp.array3d(dtype=wp.vec4),
):
    b, i, j = wp.tid()
    key = keys[b, i, j]
    if key == key_empty:
        rast[b, i, j] = wp.vec4(0.0)
        return
    f = int(key & wp.int64(4294967295))
    idx = tri[f]
    p0 = pos[b, idx[0]]
    p1 = pos[b, idx[1]]
    p2 = pos[b, idx[2]]
    px = (2.0 * float(j) + 1.0) / float(keys.shape[2]) - 1.0
    py = (2.0 * float(i) + 1.0) / float(keys.shape[1]) - 1.0
    lam = _clip_bary(p0, p1, p2, px, py)
    zc = lam[0] * p0[2] + lam[1] * p1[2] + lam[2] * p2[2]
    wc = lam[0] * p0[3] + lam[1] * p1[3] + lam[2] * p2[3]
    rast[b, i, j] = wp.vec4(lam[0], lam[1], zc / wc, float(f + 1))


@wp.kernel
def _rasterize_bwd_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    rast: wp.array3d(dtype=wp.vec4),
    grad_rast: wp.array3d(dtype=wp.vec4),
    grad_pos: wp.array2d(dtype=wp.vec4),
):
    b, i, j = wp.tid()
    f = int(rast[b, i, j][3]) - 1
    if f < 0:
        return
    g = grad_rast[b, i, j]
    gu = g[0]
    gv = g[1]
    gz = g[2]
    if gu == 0.0 and gv == 0.0 and gz == 0.0:
        return
    idx = tri[f]
    p0 = pos[b, idx[0]]
    p1 = pos[b, idx[1]]
    p2 = pos[b, idx[2]]
    px = (2.0 * float(j) + 1.0) / float(rast.shape[2]) - 1.0
    py = (2.0 * float(i) + 1.0) / float(rast.shape[1]) - 1.0
    a0 = p0[0] - px * p0[3]
    a1 = p1[0] - px * p1[3]
    a2 = p2[0] - px * p2[3]
    b0 = p0[1] - py * p0[3]
    b1 = p1[1] - py * p1[3]
    b2 = p2[1] - py * p2[3]
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    inv_d = 1.0 / (c0 + c1 + c2)
    l0 = c0 * inv_d
    l1 = c1 * inv_d
    l2 = c2 * inv_d
    wc = l0 * p0[3] + l1 * p1[3] + l2 * p2[3]
    zw = (l0 * p0[2] + l1 * p1[2] + l2 * p2[2]) / wc
    gzw = gz / wc  # d zw / d(sum l z) ; d zw / d(sum l w) = -zw / wc
    # gradient w.r.t. the barycentrics lambda_k (u = l0, v = l1, z/w through all three)
    gl0 = gu + gzw * (p0[2] - zw * p0[3])
    gl1 = gv + gzw * (p1[2] - zw * p1[3])
    gl2 = gzw * (p2[2] - zw * p2[3])
    # lambda_k = c_k / D  ->  d/dc_k = (gl_k - sum_m gl_m lambda_m) / D
    sdot = gl0 * l0 + gl1 * l1 + gl2 * l2
    gc0 = (gl0 - sdot) * inv_d
    gc1 = (gl1 - sdot) * inv_d
    gc2 = (gl2 - sdot) * inv_d
    # c0 = a1 b2 - a2 b1, c1 = a2 b0 - a0 b2, c2 = a0 b1 - a1 b0
    ga0 = gc2 * b1 - gc1 * b2
    ga1 = gc0 * b2 - gc2 * b0
    ga2 = gc1 * b0 - gc0 * b1
    gb0 = gc1 * a2 - gc2 * a1
    gb1 = gc2 * a0 - gc0 * a2
    gb2 = gc0 * a1 - gc1 * a0
    # a_k = x_k - px w_k, b_k = y_k - py w_k; direct z/w terms on z_k and w_k
    wp.atomic_add(grad_pos, b, idx[0], wp.vec4(ga0, gb0, gzw * l0, -px * ga0 - py * gb0 - gzw * zw * l0))
    wp.atomic_add(grad_pos, b, idx[1], wp.vec4(ga1, gb1, gzw * l1, -px * ga1 - py * gb1 - gzw * zw * l1))
    wp.atomic_add(grad_pos, b, idx[2], wp.vec4(ga2, gb2, gzw * l2, -px * ga2 - py * gb2 - gzw * zw * l2))


# ---------------------------------------------------------------------------------- interpolate
@wp.kernel
def _interpolate_fwd_kernel(
    attr: wp.array3d(dtype=float),
    attr_batched: int,
    rast: wp.array3d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    out: wp.array4d(dtype=float),
):
    b, i, j = wp.tid()
    n_ch = out.shape[3]
    r = rast[b, i, j]
    f = int(r[3]) - 1
    if f < 0:
        for c in range(n_ch):
            out[b, i, j, c] = 0.0
        return
    ba = b * attr_batched
    idx = tri[f]
    u = r[0]
    v = r[1]
    t = 1.0 - u - v
    for c in range(n_ch):
        out[b, i, j, c] = u * attr[ba, idx[0], c] + v * attr[ba, idx[1], c] + t * attr[ba, idx[2], c]


@wp.kernel
def _interpolate_bwd_kernel(
    attr: wp.array3d(dtype=float),
    attr_batched: int,
    rast: wp.array3d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    grad_out: wp.array4d(dtype=float),
    want_attr: int,
    want_rast: int,
    grad_attr: wp.array3d(dtype=float),
    grad_rast: wp.array3d(dtype=wp.vec4),
):
    b, i, j = wp.tid()
    n_ch = grad_out.shape[3]
    r = rast[b, i, j]
    f = int(r[3]) - 1
    if f < 0:
        if want_rast != 0:
            grad_rast[b, i, j] = wp.vec4(0.0)
        return
    ba = b * attr_batched
    idx = tri[f]
    u = r[0]
    v = r[1]
    t = 1.0 - u - v
    gu = float(0.0)
    gv = float(0.0)
    for c in range(n_ch):
        g = grad_out[b, i, j, c]
        if g != 0.0:
            if want_rast != 0:
                a2 = attr[ba, idx[2], c]
                gu += g * (attr[ba, idx[0], c] - a2)
                gv += g * (attr[ba, idx[1], c] - a2)
            if want_attr != 0:
                wp.atomic_add(grad_attr, ba, idx[0], c, u * g)
                wp.atomic_add(grad_attr, ba, idx[1], c, v * g)
                wp.atomic_add(grad_attr, ba, idx[2], c, t * g)
    if want_rast != 0:
        grad_rast[b, i, j] = wp.vec4(gu, gv, 0.0, 0.0)


# ------------------------------------------------------------------------------------ antialias
@wp.func
def _silhouette(
    pos: wp.array2d(dtype=wp.vec4), tri: wp.array(dtype=wp.vec3i), b: int, p: int, qa: wp.vec2, qb: wp.vec2, area: float,
    half_w: float, half_h: float, cx: float, cy: float,
) -> bool:
    """Edge (qa, qb) of a triangle of signed area ``area`` is a silhouette edge when the vertex of
    its partner half-edge ``p`` (= 3 t' + k': vertex k' of triangle t', opposite the shared edge)
    lies on the triangle's side of the edge, or there is no partner (``p < 0``)."""
    if p < 0:
        return True
    o = tri[p // 3][p % 3]
    qo = _to_pixel(pos[b, o], half_w, half_h) - wp.vec2(cx, cy)
    return (_orient(qo, qa, qb) >= 0.0) == (area >= 0.0)


@wp.func
def _crossing(qa: wp.vec2, qb: wp.vec2, ds: float) -> float:
    """Signed distance ``ds * x`` of the crossing of edge (qa, qb) with the line y = 0, or -1e30."""
    if (qa[1] >= 0.0) == (qb[1] >= 0.0):
        return -1.0e30
    return ds * (qa[0] * qb[1] - qa[1] * qb[0]) / (qb[1] - qa[1])


@wp.func
def _swap_xy(q: wp.vec2, d: int) -> wp.vec2:
    if d == 1:
        return wp.vec2(q[1], q[0])
    return q


@wp.func
def _aa_analyse_pair(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    partner: wp.array(dtype=wp.vec3i),
    rast: wp.array3d(dtype=wp.vec4),
    b: int,
    i0: int,
    j0: int,
    d: int,
):
    """Analyse the pair (i0, j0) -- right (d = 0) or down (d = 1) neighbour. Returns (alpha, info)
    with info = tri * 8 + edge * 2 + (1 if the front triangle is the neighbour's); alpha 0: none.
    ``tri`` in info is the triangle of the silhouette edge, reached by walking from the front
    triangle across non-silhouette edges that cross between the two centres."""
    i1 = i0 + d
    j1 = j0 + 1 - d
    r0 = rast[b, i0, j0]
    r1 = rast[b, i1, j1]
    t0 = int(r0[3]) - 1
    t1 = int(r1[3]) - 1
    alpha = float(0.0)
    info = int(0)
    if t0 != t1:
        t = t0
        if t0 < 0:
            t = t1
        elif t1 >= 0:
            if r1[2] < r0[2] or (r1[2] == r0[2] and t1 < t0):
                t = t1
        in1 = int(0)
        if t == t1:
            in1 = 1
        ds = 1.0 - 2.0 * float(in1)
        half_w = float(rast.shape[2]) * 0.5
        half_h = float(rast.shape[1]) * 0.5
        cx = float(j0 + in1 * (1 - d)) + 0.5
        cy = float(i0 + in1 * d) + 0.5
        c = wp.vec2(cx, cy)
        for _step in range(_AA_WALK):
            idx = tri[t]
            q0 = _to_pixel(pos[b, idx[0]], half_w, half_h) - c
            q1 = _to_pixel(pos[b, idx[1]], half_w, half_h) - c
            q2 = _to_pixel(pos[b, idx[2]], half_w, half_h) - c
            area = _orient(q0, q1, q2)
            pt = partner[t]
            # the crossing towards the other pixel, in the frame where the pair is horizontal
            r0q = _swap_xy(q0, d)
            r1q = _swap_xy(q1, d)
            r2q = _swap_xy(q2, d)
            x0 = _crossing(r1q, r2q, ds)
            x1 = _crossing(r2q, r0q, ds)
            x2 = _crossing(r0q, r1q, ds)
            k = int(0)
            dc = x0
            qa = r1q
            qb = r2q
            if x1 > dc:
                k = 1
                dc = x1
                qa = r2q
                qb = r0q
            if x2 > dc:
                k = 2
                dc = x2
                qa = r0q
                qb = r1q
            if dc <= -_AA_EPS or dc >= 1.0 + _AA_EPS:
                break  # the triangle reaches past the other centre: no silhouette between them
            p = pt[k]
            sil = bool(False)
            if k == 0:
                sil = _silhouette(pos, tri, b, p, q1, q2, area, half_w, half_h, cx, cy)
            elif k == 1:
                sil = _silhouette(pos, tri, b, p, q2, q0, area, half_w, half_h, cx, cy)
            else:
                sil = _silhouette(pos, tri, b, p, q0, q1, area, half_w, half_h, cx, cy)
            if sil:
                steep = wp.abs(qb[1] - qa[1]) >= wp.abs(qb[0] - qa[0])
                if steep:
                    alpha = 0.5 - wp.clamp(dc, 0.0, 1.0)
                    info = t * 8 + k * 2 + in1
                break
            t = p // 3  # an inner edge between the centres: on to the triangle across it
    return alpha, info


@wp.kernel
def _aa_analyse_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    partner: wp.array(dtype=wp.vec3i),
    rast: wp.array3d(dtype=wp.vec4),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
):
    b, i, j = wp.tid()
    alpha_r = float(0.0)
    info_r = int(0)
    alpha_d = float(0.0)
    info_d = int(0)
    if j < rast.shape[2] - 1:
        alpha_r, info_r = _aa_analyse_pair(pos, tri, partner, rast, b, i, j, 0)
    if i < rast.shape[1] - 1:
        alpha_d, info_d = _aa_analyse_pair(pos, tri, partner, rast, b, i, j, 1)
    aa_alpha[b, i, j, 0] = alpha_r
    aa_info[b, i, j, 0] = info_r
    aa_alpha[b, i, j, 1] = alpha_d
    aa_info[b, i, j, 1] = info_d


@wp.func
def _pair_roles(i0: int, j0: int, d: int, info: int, alpha: float):
    """Pixel indices (row, col) of P_in, P_out and the target T of an analysed pair."""
    in1 = info & 1
    i1 = i0 + d
    j1 = j0 + 1 - d
    ii = i0
    ji = j0
    io = i1
    jo = j1
    if in1 == 1:
        ii = i1
        ji = j1
        io = i0
        jo = j0
    it = ii
    jt = ji
    if alpha < 0.0:
        it = io
        jt = jo
    return ii, ji, io, jo, it, jt


@wp.func
def _aa_gather(
    color: wp.array4d(dtype=float),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
    out: wp.array4d(dtype=float),
    b: int, i: int, j: int, i0: int, j0: int, d: int,
):
    alpha = aa_alpha[b, i0, j0, d]
    if alpha != 0.0:
        ii, ji, io, jo, it, jt = _pair_roles(i0, j0, d, aa_info[b, i0, j0, d], alpha)
        if it == i and jt == j:
            for c in range(out.shape[3]):
                out[b, i, j, c] = out[b, i, j, c] + alpha * (color[b, io, jo, c] - color[b, ii, ji, c])


@wp.kernel
def _aa_apply_kernel(
    color: wp.array4d(dtype=float),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
    out: wp.array4d(dtype=float),
):
    b, i, j = wp.tid()
    for c in range(out.shape[3]):
        out[b, i, j, c] = color[b, i, j, c]
    _aa_gather(color, aa_alpha, aa_info, out, b, i, j, i, j, 0)
    _aa_gather(color, aa_alpha, aa_info, out, b, i, j, i, j, 1)
    if j > 0:
        _aa_gather(color, aa_alpha, aa_info, out, b, i, j, i, j - 1, 0)
    if i > 0:
        _aa_gather(color, aa_alpha, aa_info, out, b, i, j, i - 1, j, 1)


@wp.func
def _aa_grad_color_pair(
    grad_out: wp.array4d(dtype=float),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
    grad_color: wp.array4d(dtype=float),
    b: int, i: int, j: int, i0: int, j0: int, d: int,
):
    alpha = aa_alpha[b, i0, j0, d]
    if alpha != 0.0:
        ii, ji, io, jo, it, jt = _pair_roles(i0, j0, d, aa_info[b, i0, j0, d], alpha)
        w = float(0.0)
        if io == i and jo == j:
            w = alpha
        if ii == i and ji == j:
            w = -alpha
        for c in range(grad_color.shape[3]):
            grad_color[b, i, j, c] = grad_color[b, i, j, c] + w * grad_out[b, it, jt, c]


@wp.func
def _aa_grad_pos_pair(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    color: wp.array4d(dtype=float),
    grad_out: wp.array4d(dtype=float),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
    grad_pos: wp.array2d(dtype=wp.vec4),
    b: int, i0: int, j0: int, d: int,
):
    alpha = aa_alpha[b, i0, j0, d]
    if alpha != 0.0 and wp.abs(alpha) < 0.5:
        info = aa_info[b, i0, j0, d]
        ii, ji, io, jo, it, jt = _pair_roles(i0, j0, d, info, alpha)
        g_alpha = float(0.0)
        for c in range(color.shape[3]):
            g_alpha += grad_out[b, it, jt, c] * (color[b, io, jo, c] - color[b, ii, ji, c])
        if g_alpha != 0.0:
            t = info // 8
            k = (info // 2) & 3
            ds = 1.0 - 2.0 * float(info & 1)
            half_w = float(color.shape[2]) * 0.5
            half_h = float(color.shape[1]) * 0.5
            ctr = wp.vec2(float(ji) + 0.5, float(ii) + 0.5)
            idx = tri[t]
            va = idx[(k + 1) % 3]
            vb = idx[(k + 2) % 3]
            pa = pos[b, va]
            pb = pos[b, vb]
            qa = _swap_xy(_to_pixel(pa, half_w, half_h) - ctr, d)
            qb = _swap_xy(_to_pixel(pb, half_w, half_h) - ctr, d)
            den = qb[1] - qa[1]
            if den != 0.0:
                inv = 1.0 / den
                xc = (qa[0] * qb[1] - qa[1] * qb[0]) * inv
                g_xc = -ds * g_alpha  # alpha = 0.5 - ds * xc
                ga = _swap_xy(wp.vec2(g_xc * qb[1] * inv, g_xc * (xc - qb[0]) * inv), d)
                gb = _swap_xy(wp.vec2(-g_xc * qa[1] * inv, g_xc * (qa[0] - xc) * inv), d)
                # pixel coords s = (x / w + 1) * half: ds/dx = half / w, ds/dw = -half x / w^2
                iwa = 1.0 / pa[3]
                iwb = 1.0 / pb[3]
                gax = ga[0] * half_w * iwa
                gay = ga[1] * half_h * iwa
                gbx = gb[0] * half_w * iwb
                gby = gb[1] * half_h * iwb
                wp.atomic_add(grad_pos, b, va, wp.vec4(gax, gay, 0.0, -(gax * pa[0] + gay * pa[1]) * iwa))
                wp.atomic_add(grad_pos, b, vb, wp.vec4(gbx, gby, 0.0, -(gbx * pb[0] + gby * pb[1]) * iwb))


@wp.kernel
def _aa_bwd_kernel(
    pos: wp.array2d(dtype=wp.vec4),
    tri: wp.array(dtype=wp.vec3i),
    color: wp.array4d(dtype=float),
    grad_out: wp.array4d(dtype=float),
    aa_alpha: wp.array4d(dtype=float),
    aa_info: wp.array4d(dtype=wp.int32),
    want_color: int,
    want_pos: int,
    grad_color: wp.array4d(dtype=float),
    grad_pos: wp.array2d(dtype=wp.vec4),
):
    b, i, j = wp.tid()
    if want_color != 0:
        for c in range(grad_color.shape[3]):
            grad_color[b, i, j, c] = grad_out[b, i, j, c]
        _aa_grad_color_pair(grad_out, aa_alpha, aa_info, grad_color, b, i, j, i, j, 0)
        _aa_grad_color_pair(grad_out, aa_alpha, aa_info, grad_color, b, i, j, i, j, 1)
        if j > 0:
            _aa_grad_color_pair(grad_out, aa_alpha, aa_info, grad_color, b, i, j, i, j - 1, 0)
        if i > 0:
            _aa_grad_color_pair(grad_out, aa_alpha, aa_info, grad_color, b, i, j, i - 1, j, 1)
    if want_pos != 0:
        _aa_grad_pos_pair(pos, tri, color, grad_out, aa_alpha, aa_info, grad_pos, b, i, j, 0)
        _aa_grad_pos_pair(pos, tri, color, grad_out, aa_alpha, aa_info, grad_pos, b, i, j, 1)


# ------------------------------------------------------------------------------------ launchers
def _raster_threads(device: str, n_items_hint: int) -> int:
    """Threads of the grid-stride raster launch: 1 on the (single-threaded) CPU; on CUDA enough
    to fill the GPU, about one per (view, triangle) for big meshes, capped."""
    if device == "cpu":
        return 1
    return int(min(max(n_items_hint, 1 << 16), 1 << 22))


def _filled(shape, dtype: torch.dtype, value, device: torch.device) -> torch.Tensor:
    """``torch.full``; on the CPU done by a Warp kernel.

    On the CPU, torch's multi-threaded fill stalls for milliseconds whenever another process holds
    the second core; the Warp fill is one tight single-threaded loop (grid-stride, 1 thread).
    """
    if torch.device(device).type == "cuda":
        # one torch launch costs the host far less than a Warp launch; the CPU reason does not apply
        return torch.full(shape, value, dtype=dtype, device=device)
    t = torch.empty(shape, dtype=dtype, device=device)
    n = t.numel()
    if n == 0:
        return t
    dev = device_of(t)
    threads = 1 if dev == "cpu" else min(n, 1 << 20)
    kernel = _fill_i64_kernel if dtype == torch.int64 else _fill_f32_kernel
    launch(kernel, threads, [arr(t.view(-1)), value, threads], dev, stream_of(t))
    return t


def _zeros_like(t: torch.Tensor) -> torch.Tensor:
    return _filled(t.shape, t.dtype, 0.0, t.device)


def any_nonfinite(t: torch.Tensor) -> bool:
    """Whether a float32 tensor holds a nan or inf (one host sync on CUDA; no torch threads)."""
    n = t.numel()
    if n == 0:
        return False
    dev = device_of(t)
    flag = torch.zeros(1, dtype=torch.int32, device=t.device)
    threads = 1 if dev == "cpu" else min(n, 1 << 18)
    launch(_nonfinite_kernel, threads, [arr(t.reshape(-1)), threads, arr(flag)], dev, stream_of(t))
    return bool(flag.item())


def rasterize_fwd(pos: torch.Tensor, tri: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``rast [B, H, W, 4]`` float32 of ``pos [B, V, 4]`` float32 and ``tri [F, 3]`` int32 (F, V > 0)."""
    B = pos.shape[0]
    F = tri.shape[0]
    dev = device_of(pos)
    stream = stream_of(pos)
    pos_wp = arr(pos, dtype=wp.vec4)
    tri_wp = arr(tri, dtype=wp.vec3i)
    counts = torch.empty(B * F, dtype=torch.int32, device=pos.device)
    launch(_count_kernel, (B, F), [pos_wp, tri_wp, height, width, arr(counts)], dev, stream)
    scan = torch.cumsum(counts, 0)  # int64, inclusive
    keys = _filled((B, height, width), torch.int64, _KEY_EMPTY, pos.device)
    keys_wp = arr(keys)
    n_threads = _raster_threads(dev, B * F)
    launch(
        _raster_kernel, n_threads, [pos_wp, tri_wp, arr(scan), n_threads, height, width, keys_wp], dev, stream
    )
    rast = torch.empty((B, height, width, 4), dtype=torch.float32, device=pos.device)
    rast_wp = arr(rast, dtype=wp.vec4)
    launch(_resolve_kernel, (B, height, width), [pos_wp, tri_wp, keys_wp, _KEY_EMPTY, rast_wp], dev, stream)
    return rast


def rasterize_bwd(pos: torch.Tensor, tri: torch.Tensor, rast: torch.Tensor, grad_rast: torch.Tensor) -> torch.Tensor:
    """``grad_pos [B, V, 4]`` from ``grad_rast [B, H, W, 4]`` (channels u, v, z/w; the id is ignored)."""
    B, H, W, _ = rast.shape
    dev = device_of(pos)
    grad_pos = _zeros_like(pos)
    launch(
        _rasterize_bwd_kernel,
        (B, H, W),
        [
            arr(pos, dtype=wp.vec4),
            arr(tri, dtype=wp.vec3i),
            arr(rast, dtype=wp.vec4),
            arr(grad_rast.float(), dtype=wp.vec4),
            arr(grad_pos, dtype=wp.vec4),
        ],
        dev,
        stream_of(pos),
    )
    return grad_pos


def _attr3(attr: torch.Tensor) -> tuple[torch.Tensor, int]:
    return (attr, 1) if attr.ndim == 3 else (attr[None], 0)


def interpolate_fwd(attr: torch.Tensor, rast: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """``out [B, H, W, C]`` from ``attr [B, V, C]`` or ``[V, C]`` (float32), ``rast``, ``tri``."""
    B, H, W, _ = rast.shape
    attr3, batched = _attr3(attr)
    out = torch.empty((B, H, W, attr3.shape[2]), dtype=torch.float32, device=rast.device)
    launch(
        _interpolate_fwd_kernel,
        (B, H, W),
        [arr(attr3), batched, arr(rast, dtype=wp.vec4), arr(tri, dtype=wp.vec3i), arr(out)],
        device_of(rast),
        stream_of(rast),
    )
    return out


def interpolate_bwd(
    attr: torch.Tensor, rast: torch.Tensor, tri: torch.Tensor, grad_out: torch.Tensor, want_attr: bool, want_rast: bool
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """(``grad_attr`` shaped like ``attr``, ``grad_rast [B, H, W, 4]`` with zero z and id channels)."""
    B, H, W, _ = rast.shape
    attr3, batched = _attr3(attr)
    grad_attr = _zeros_like(attr3) if want_attr else torch.zeros((1, 1, 1), device=rast.device)
    grad_rast = torch.empty_like(rast) if want_rast else torch.zeros((1, 1, 1, 4), device=rast.device)
    launch(
        _interpolate_bwd_kernel,
        (B, H, W),
        [
            arr(attr3),
            batched,
            arr(rast, dtype=wp.vec4),
            arr(tri, dtype=wp.vec3i),
            arr(grad_out.float()),
            int(want_attr),
            int(want_rast),
            arr(grad_attr),
            arr(grad_rast, dtype=wp.vec4),
        ],
        device_of(rast),
        stream_of(rast),
    )
    ga = (grad_attr if batched else grad_attr[0]) if want_attr else None
    return ga, (grad_rast if want_rast else None)


def antialias_fwd(
    color: torch.Tensor, rast: torch.Tensor, pos: torch.Tensor, tri: torch.Tensor, partner: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(``out [B, H, W, C]``, per-pair ``alpha [B, H, W, 2]``, ``info [B, H, W, 2]``)."""
    B, H, W, C = color.shape
    dev = device_of(color)
    stream = stream_of(color)
    aa_alpha = torch.empty((B, H, W, 2), dtype=torch.float32, device=color.device)
    aa_info = torch.empty((B, H, W, 2), dtype=torch.int32, device=color.device)
    pos_wp = arr(pos, dtype=wp.vec4)
    tri_wp = arr(tri, dtype=wp.vec3i)
    alpha_wp = arr(aa_alpha)
    info_wp = arr(aa_info)
    launch(
        _aa_analyse_kernel,
        (B, H, W),
        [pos_wp, tri_wp, arr(partner, dtype=wp.vec3i), arr(rast, dtype=wp.vec4), alpha_wp, info_wp],
        dev,
        stream,
    )
    out = torch.empty_like(color)
    launch(_aa_apply_kernel, (B, H, W), [arr(color), alpha_wp, info_wp, arr(out)], dev, stream)
    return out, aa_alpha, aa_info


def antialias_bwd(
    color: torch.Tensor,
    pos: torch.Tensor,
    tri: torch.Tensor,
    aa_alpha: torch.Tensor,
    aa_info: torch.Tensor,
    grad_out: torch.Tensor,
    want_color: bool,
    want_pos: bool,
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """(``grad_color [B, H, W, C]``, ``grad_pos [B, V, 4]``) of the antialias forward pass."""
    B, H, W, C = color.shape
    grad_color = torch.empty_like(color) if want_color else torch.zeros((1, 1, 1, 1), device=color.device)
    grad_pos = _zeros_like(pos) if want_pos else torch.zeros((1, 1, 4), device=color.device)
    launch(
        _aa_bwd_kernel,
        (B, H, W),
        [
            arr(pos, dtype=wp.vec4),
            arr(tri, dtype=wp.vec3i),
            arr(color),
            arr(grad_out.float()),
            arr(aa_alpha),
            arr(aa_info),
            int(want_color),
            int(want_pos),
            arr(grad_color),
            arr(grad_pos, dtype=wp.vec4),
        ],
        device_of(color),
        stream_of(color),
    )
    return (grad_color if want_color else None), (grad_pos if want_pos else None)


# ------------------------------------------------------------------------------- edge topology
@wp.kernel
def _half_edges_kernel(tri: wp.array(dtype=wp.vec3i), lo: wp.array(dtype=wp.int32), hi: wp.array(dtype=wp.int32)):
    """End points (smaller in ``lo``, larger in ``hi``) of the half-edges ``h = 3t + k`` (the edge
    of ``t`` facing its vertex ``k``); -1 for all three of a degenerate triangle."""
    t = wp.tid()
    f = tri[t]
    bad = f[0] == f[1] or f[1] == f[2] or f[2] == f[0]
    for k in range(3):
        a = f[(k + 1) % 3]
        b = f[(k + 2) % 3]
        if bad:
            lo[3 * t + k] = -1
            hi[3 * t + k] = -1
        else:
            lo[3 * t + k] = wp.min(a, b)
            hi[3 * t + k] = wp.max(a, b)


@wp.kernel
def _pair_half_edges_kernel(
    lo: wp.array(dtype=wp.int32),  # [3F]
    hi: wp.array(dtype=wp.int32),  # [3F]
    n_verts: int,
    start: wp.array(dtype=wp.int32),  # [V + 1] scratch
    bucket: wp.array(dtype=wp.int32),  # [3F] scratch
    partner: wp.array(dtype=wp.int32),  # [3F] out: the paired half-edge or -1
):
    """The pairing of the stable-sort twin (``_raster_ref.edge_partners``), sequentially (one
    thread, for the CPU): among the half-edges of one undirected edge, in increasing ``h``, each is
    paired with the next one and the last with the one before it, as adjacent entries of the
    stably sorted key list are. The half-edges are bucketed by their smaller end point (a stable
    counting sort), then matched by the larger one inside each (small) bucket."""
    n = lo.shape[0]
    for v in range(n_verts + 1):
        start[v] = 0
    for h in range(n):
        partner[h] = -1
        if lo[h] >= 0:
            start[lo[h] + 1] = start[lo[h] + 1] + 1
    for v in range(n_verts):
        start[v + 1] = start[v + 1] + start[v]
    for h in range(n):  # stable scatter; start[v] ends as the end of bucket v
        a = lo[h]
        if a >= 0:
            bucket[start[a]] = h
            start[a] = start[a] + 1
    begin = int(0)
    for v in range(n_verts):
        end = start[v]
        for i in range(begin, end):
            h = bucket[i]
            b = hi[h]
            for j in range(i + 1, end):
                g = bucket[j]
                if hi[g] == b:
                    partner[h] = g  # the next of its key
                    if partner[g] < 0:
                        partner[g] = h  # until g finds its own next: the one before it
                    break
        begin = end


def edge_partners_cpu(tri: torch.Tensor, n_verts: int) -> torch.Tensor:
    """``partner [F, 3]`` int32 of ``tri [F, 3]`` int32 (contiguous, on the CPU, indices in
    ``[0, n_verts)``): the same result as the torch twin, by a counting sort instead of a sort."""
    F = tri.shape[0]
    partner = torch.empty((F, 3), dtype=torch.int32)
    if F == 0:
        return partner
    n = 3 * F
    scratch = torch.empty(n_verts + 1 + 3 * n, dtype=torch.int32)
    start, lo, hi, bucket = scratch.split([n_verts + 1, n, n, n])
    tri_wp = arr(tri, dtype=wp.vec3i)
    launch(_half_edges_kernel, F, [tri_wp, arr(lo), arr(hi)], "cpu")
    launch(_pair_half_edges_kernel, 1, [arr(lo), arr(hi), int(n_verts), arr(start), arr(bucket), arr(partner.view(-1))], "cpu")
    return partner

