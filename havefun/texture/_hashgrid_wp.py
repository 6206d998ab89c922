"""Warp kernels of the multi-resolution hash encoding (forward, and adjoints w.r.t. table and x).

One launch covers all levels. The launch grid is ``(n_chunks, N)``: thread ``(chunk, n)`` encodes
point ``n`` at the levels ``[chunk * levels_per_thread, (chunk + 1) * levels_per_thread)``, so
consecutive threads work on one level's slice of the table (which stays in cache: the L2 on CUDA,
the CPU's caches on the serial CPU backend). The public wrapper picks ``levels_per_thread = 1`` on
CUDA and ``4`` on the CPU (sharing the per-point work among a few levels).

Semantics (identical to :func:`havefun.texture._hashgrid_ref.hash_encode_ref`):

* ``x`` is clamped to ``[0, 1]`` (NaN is treated as 0 so an index can never go out of bounds,
  although the public op rejects NaN before it gets here);
* level ``l`` of resolution ``R`` has grid vertices ``0..R`` per axis, ``pos = x * R``,
  ``cell = min(floor(pos), R - 1)``, ``t = pos - cell`` in ``[0, 1]`` (``x = 1`` lands in the last
  cell with ``t = 1``);
* a level is dense when ``stride = R + 1 > 0`` is passed (the host sets it iff ``(R + 1)^3 <= T``):
  ``index = i + stride * (j + stride * k)``; otherwise hashed:
  ``index = (i * 1 XOR j * 2654435761 XOR k * 805459861) mod T`` in uint32 arithmetic;
* trilinear weights ``w = prod_d (t_d if corner bit d else 1 - t_d)`` for corner ``c = bx + 2 by + 4 bz``.

The kernels are generic over the scalar type (float32 and float64 overloads) and are compiled
without Warp's own adjoints: the backward pass is the explicit ``hash_encode_bwd_kernel``.
"""

from __future__ import annotations

from typing import Any

from havefun import _warp
from havefun._warp import wp

_warp.init()

__all__ = ["hash_encode_fwd_kernel", "hash_encode_bwd_kernel", "FWD_KERNELS", "BWD_KERNELS"]

_PRIME_Y = wp.constant(wp.uint32(2654435761))
_PRIME_Z = wp.constant(wp.uint32(805459861))

_vec8i = wp.types.vector(length=8, dtype=wp.int32)


@wp.func
def _clamp01(v: Any):
    zero = type(v)(0.0)
    one = type(v)(1.0)
    r = v
    if not (r >= zero):  # also catches NaN
        r = zero
    if r > one:
        r = one
    return r


@wp.func
def _inside01(v: Any):
    # 1 where the clamp passes the gradient through (0 <= v <= 1, as torch.clamp), else 0
    zero = type(v)(0.0)
    one = type(v)(1.0)
    if v >= zero and v <= one:
        return one
    return zero


@wp.func
def _cell(p: Any, res: wp.int32):
    c = wp.int32(wp.floor(p))
    return wp.min(c, res - 1)


@wp.func
def _corner_index(i: wp.int32, j: wp.int32, k: wp.int32, stride: wp.int32, size: wp.int32):
    if stride > 0:
        return i + stride * (j + stride * k)
    h = wp.uint32(i) ^ (wp.uint32(j) * _PRIME_Y) ^ (wp.uint32(k) * _PRIME_Z)
    t = wp.uint32(size)
    if (t & (t - wp.uint32(1))) == wp.uint32(0):
        # a power-of-two table (every TextureField's): the same ``mod T`` as a mask, not a division
        # (the loop-invariant test is hoisted; 8 integer divisions per level were ~25 % of the CPU time)
        return wp.int32(h & (t - wp.uint32(1)))
    return wp.int32(h % t)


@wp.func
def _corner_indices(ci: wp.int32, cj: wp.int32, ck: wp.int32, stride: wp.int32, size: wp.int32):
    idx = _vec8i()
    for c in range(8):
        idx[c] = _corner_index(ci + (c & 1), cj + ((c >> 1) & 1), ck + ((c >> 2) & 1), stride, size)
    return idx


@wp.kernel(enable_backward=False)
def hash_encode_fwd_kernel(
    x: wp.array2d(dtype=Any),  # [N, 3] in [0, 1]^3 (clamped)
    table: wp.array3d(dtype=Any),  # [L, T, F]
    resolutions: wp.array(dtype=wp.int32),  # [L]
    strides: wp.array(dtype=wp.int32),  # [L]: R + 1 for dense levels, 0 for hashed ones
    levels_per_thread: wp.int32,
    out: wp.array2d(dtype=Any),  # [N, L * F]
):
    chunk, n = wp.tid()
    n_levels = table.shape[0]
    size = table.shape[1]
    n_feat = table.shape[2]

    px = _clamp01(x[n, 0])
    py = _clamp01(x[n, 1])
    pz = _clamp01(x[n, 2])
    one = type(px)(1.0)

    l_begin = chunk * levels_per_thread
    l_end = wp.min(l_begin + levels_per_thread, n_levels)
    for l in range(l_begin, l_end):
        res = resolutions[l]
        rf = type(px)(res)
        sx = px * rf
        sy = py * rf
        sz = pz * rf
        ci = _cell(sx, res)
        cj = _cell(sy, res)
        ck = _cell(sz, res)
        tx = sx - type(px)(ci)
        ty = sy - type(px)(cj)
        tz = sz - type(px)(ck)
        idx = _corner_indices(ci, cj, ck, strides[l], size)
        # trilinear weights of the corners c = bx + 2 by + 4 bz (the same products as the twin)
        ux = one - tx
        uy = one - ty
        uz = one - tz
        w0 = ux * uy * uz
        w1 = tx * uy * uz
        w2 = ux * ty * uz
        w3 = tx * ty * uz
        w4 = ux * uy * tz
        w5 = tx * uy * tz
        w6 = ux * ty * tz
        w7 = tx * ty * tz
        for f in range(n_feat):
            out[n, l * n_feat + f] = (
                w0 * table[l, idx[0], f]
                + w1 * table[l, idx[1], f]
                + w2 * table[l, idx[2], f]
                + w3 * table[l, idx[3], f]
                + w4 * table[l, idx[4], f]
                + w5 * table[l, idx[5], f]
                + w6 * table[l, idx[6], f]
                + w7 * table[l, idx[7], f]
            )


@wp.kernel(enable_backward=False)
def hash_encode_bwd_kernel(
    x: wp.array2d(dtype=Any),  # [N, 3]
    table: wp.array3d(dtype=Any),  # [L, T, F] (read only for the x gradient)
    resolutions: wp.array(dtype=wp.int32),  # [L]
    strides: wp.array(dtype=wp.int32),  # [L]
    levels_per_thread: wp.int32,
    grad_out: wp.array2d(dtype=Any),  # [N, L * F]
    need_table_grad: wp.int32,
    need_x_grad: wp.int32,
    grad_table: wp.array3d(dtype=Any),  # [L, T, F], accumulated with atomic adds
    grad_x: wp.array2d(dtype=Any),  # [N, 3], accumulated with atomic adds
):
    chunk, n = wp.tid()
    n_levels = table.shape[0]
    size = table.shape[1]
    n_feat = table.shape[2]

    x0 = x[n, 0]
    x1 = x[n, 1]
    x2 = x[n, 2]
    px = _clamp01(x0)
    py = _clamp01(x1)
    pz = _clamp01(x2)
    zero = type(px)(0.0)
    one = type(px)(1.0)
    gx = zero
    gy = zero
    gz = zero

    l_begin = chunk * levels_per_thread
    l_end = wp.min(l_begin + levels_per_thread, n_levels)
    for l in range(l_begin, l_end):
        res = resolutions[l]
        rf = type(px)(res)
        sx = px * rf
        sy = py * rf
        sz = pz * rf
        ci = _cell(sx, res)
        cj = _cell(sy, res)
        ck = _cell(sz, res)
        tx = sx - type(px)(ci)
        ty = sy - type(px)(cj)
        tz = sz - type(px)(ck)
        idx = _corner_indices(ci, cj, ck, strides[l], size)
        ux = one - tx
        uy = one - ty
        uz = one - tz
        w0 = ux * uy * uz
        w1 = tx * uy * uz
        w2 = ux * ty * uz
        w3 = tx * ty * uz
        w4 = ux * uy * tz
        w5 = tx * uy * tz
        w6 = ux * ty * tz
        w7 = tx * ty * tz
        s0 = zero
        s1 = zero
        s2 = zero
        s3 = zero
        s4 = zero
        s5 = zero
        s6 = zero
        s7 = zero
        for f in range(n_feat):
            g = grad_out[n, l * n_feat + f]
            if need_x_grad != 0:
                # s_c = sum_f g_f * table[c, f]: the cotangent projected on each corner's features
                s0 += g * table[l, idx[0], f]
                s1 += g * table[l, idx[1], f]
                s2 += g * table[l, idx[2], f]
                s3 += g * table[l, idx[3], f]
                s4 += g * table[l, idx[4], f]
                s5 += g * table[l, idx[5], f]
                s6 += g * table[l, idx[6], f]
                s7 += g * table[l, idx[7], f]
            if need_table_grad != 0:
                wp.atomic_add(grad_table, l, idx[0], f, w0 * g)
                wp.atomic_add(grad_table, l, idx[1], f, w1 * g)
                wp.atomic_add(grad_table, l, idx[2], f, w2 * g)
                wp.atomic_add(grad_table, l, idx[3], f, w3 * g)
                wp.atomic_add(grad_table, l, idx[4], f, w4 * g)
                wp.atomic_add(grad_table, l, idx[5], f, w5 * g)
                wp.atomic_add(grad_table, l, idx[6], f, w6 * g)
                wp.atomic_add(grad_table, l, idx[7], f, w7 * g)
        if need_x_grad != 0:
            # d/dt of the trilinear interpolation of the corner values s_c, times dt/dx = R
            dtx = uy * uz * (s1 - s0) + ty * uz * (s3 - s2) + uy * tz * (s5 - s4) + ty * tz * (s7 - s6)
            dty = ux * uz * (s2 - s0) + tx * uz * (s3 - s1) + ux * tz * (s6 - s4) + tx * tz * (s7 - s5)
            dtz = ux * uy * (s4 - s0) + tx * uy * (s5 - s1) + ux * ty * (s6 - s2) + tx * ty * (s7 - s3)
            gx += dtx * rf
            gy += dty * rf
            gz += dtz * rf

    if need_x_grad != 0:
        wp.atomic_add(grad_x, n, 0, gx * _inside01(x0))
        wp.atomic_add(grad_x, n, 1, gy * _inside01(x1))
        wp.atomic_add(grad_x, n, 2, gz * _inside01(x2))


#: Concrete overloads per scalar type (launching these skips Warp's overload resolution).
FWD_KERNELS = {}
BWD_KERNELS = {}
for _dtype in (wp.float32, wp.float64):
    FWD_KERNELS[_dtype] = wp.overload(
        hash_encode_fwd_kernel,
        {
            "x": wp.array2d(dtype=_dtype),
            "table": wp.array3d(dtype=_dtype),
            "out": wp.array2d(dtype=_dtype),
        },
    )
    BWD_KERNELS[_dtype] = wp.overload(
        hash_encode_bwd_kernel,
        {
            "x": wp.array2d(dtype=_dtype),
            "table": wp.array3d(dtype=_dtype),
            "grad_out": wp.array2d(dtype=_dtype),
            "grad_table": wp.array3d(dtype=_dtype),
            "grad_x": wp.array2d(dtype=_dtype),
        },
    )
del _dtype
