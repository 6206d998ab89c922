"""Multi-resolution hash encoding (Instant-NGP, Müller et al. 2022) as a differentiable Warp op.

:func:`hash_encode` maps points of the unit cube to the concatenated, trilinearly interpolated
features of ``L`` grids of growing resolution. Coarse levels whose ``(R + 1)^3`` vertices fit in the
level's ``T`` table rows are indexed densely (one row per vertex, no collisions); finer levels use
the Instant-NGP spatial hash ``(i * 1 XOR j * 2654435761 XOR k * 805459861) mod T`` (uint32).

Forward and backward are Warp kernels (:mod:`havefun.texture._hashgrid_wp`) that run on the
device of the tensors, on torch's current CUDA stream; :func:`hash_encode_ref`
(:mod:`havefun.texture._hashgrid_ref`) is the plain-torch twin with identical semantics.
"""

from __future__ import annotations

import math
import numbers
import threading
from typing import Sequence, Union

import torch
from torch.autograd.function import once_differentiable

from havefun import _warp
from havefun.texture._hashgrid_ref import PRIMES, hash_encode_ref

try:  # jaxtyping is optional: annotations only
    from jaxtyping import Float
except ImportError:  # pragma: no cover
    Float = None

__all__ = [
    "hash_encode",
    "hash_encode_ref",
    "level_resolutions",
    "dense_levels",
    "PRIMES",
]

Resolutions = Union[Sequence[int], torch.Tensor]

_FLOATS = (torch.float32, torch.float64)
_MAX_TABLE_SIZE = 2**31 - 1  # rows are indexed with int32


def level_resolutions(n_levels: int = 16, base_res: int = 16, max_res: int = 2048) -> list[int]:
    """Geometric grid resolutions from ``base_res`` to ``max_res`` over ``n_levels`` (Instant-NGP Eq. 2-3).

    ``R_l = round(base_res * b^l)`` with ``b = (max_res / base_res)^(1 / (n_levels - 1))``; the first
    is ``base_res`` and the last ``max_res`` exactly. The default gives
    ``[16, 22, 31, 42, 58, 81, 111, 154, 213, 294, 406, 562, 776, 1072, 1482, 2048]`` (``b ≈ 1.38``);
    with ``T = 2^19`` the first five are dense.
    ``n_levels = 1`` gives ``[base_res]``.
    """
    for name, v in (("n_levels", n_levels), ("base_res", base_res), ("max_res", max_res)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"level_resolutions(): {name} must be a positive int, got {v!r}")
    if max_res < base_res:
        raise ValueError(
            f"level_resolutions(): max_res must be >= base_res, got max_res={max_res} < base_res={base_res}"
        )
    if n_levels == 1:
        return [base_res]
    b = math.exp((math.log(max_res) - math.log(base_res)) / (n_levels - 1))
    return [int(round(base_res * b**level)) for level in range(n_levels)]


def dense_levels(resolutions: Sequence[int], table_size: int) -> list[bool]:
    """Which levels are indexed densely: ``(R + 1)^3 <= table_size`` (the others are hashed)."""
    return [(int(r) + 1) ** 3 <= int(table_size) for r in resolutions]


_VALID_RES: set = set()  # resolution tuples that passed validation (the check runs on every call)


def _as_resolutions(resolutions: Resolutions, n_levels: int) -> tuple[int, ...]:
    fn = "hash_encode()"
    if type(resolutions) in (tuple, list):
        key = tuple(resolutions)
        if len(key) == n_levels and key in _VALID_RES and all(type(v) is int for v in key):
            return key
    if isinstance(resolutions, torch.Tensor):
        if resolutions.ndim != 1 or resolutions.dtype.is_complex or resolutions.dtype == torch.bool:
            raise ValueError(
                f"{fn}: resolutions must be a 1-D int or float tensor of length L={n_levels}, "
                f"got {resolutions.dtype} {tuple(resolutions.shape)}"
            )
        values = resolutions.detach().cpu().tolist()
    else:
        try:
            values = list(resolutions)
        except TypeError:
            raise TypeError(
                f"{fn}: resolutions must be a sequence or 1-D tensor of L ints, got {type(resolutions).__name__}"
            ) from None
    if len(values) != n_levels:
        raise ValueError(
            f"{fn}: resolutions must have one entry per table level (L={n_levels}), got {len(values)}"
        )
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v != int(v) or v < 1:
            raise ValueError(f"{fn}: resolutions must be positive integers, got {values}")
        if v > 2**30:
            raise ValueError(f"{fn}: resolutions must be <= 2^30, got {int(v)}")
        out.append(int(v))
    out = tuple(out)
    if len(_VALID_RES) < 256:
        _VALID_RES.add(out)
    return out


def _validate(x, table, resolutions, backend: str, check_nan: bool) -> tuple[int, ...]:
    fn = "hash_encode()"
    if backend not in ("warp", "torch"):
        raise ValueError(f"{fn}: backend must be 'warp' or 'torch', got {backend!r}")
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{fn}: x must be a torch.Tensor, got {type(x).__name__}")
    if not isinstance(table, torch.Tensor):
        raise TypeError(f"{fn}: table must be a torch.Tensor, got {type(table).__name__}")
    if x.ndim != 2 or x.shape[1] != 3 or x.dtype not in _FLOATS:
        raise ValueError(
            f"{fn}: x must be a float32 or float64 tensor of shape [N, 3], got {x.dtype} {tuple(x.shape)}"
        )
    if table.ndim != 3 or table.dtype not in _FLOATS or min(table.shape) < 1:
        raise ValueError(
            f"{fn}: table must be a float32 or float64 tensor of shape [L, T, F] with L, T, F >= 1, "
            f"got {table.dtype} {tuple(table.shape)}"
        )
    if table.shape[1] > _MAX_TABLE_SIZE:
        raise ValueError(f"{fn}: table size T must be < 2^31, got {table.shape[1]}")
    if x.dtype != table.dtype:
        raise ValueError(
            f"{fn}: x and table must have the same dtype, got x {x.dtype} and table {table.dtype}; "
            f"cast x with x.to(table.dtype)"
        )
    if x.device != table.device:
        raise ValueError(
            f"{fn}: x and table must be on the same device, got x on {x.device} and table on {table.device}"
        )
    if backend == "warp" and x.device.type not in ("cpu", "cuda"):
        raise ValueError(f"{fn}: the warp backend supports cpu and cuda tensors, got {x.device}")
    res = _as_resolutions(resolutions, table.shape[0])
    if check_nan and x.numel() > 0 and bool(torch.isnan(x).any()):
        raise ValueError(f"{fn}: x contains NaN ({int(torch.isnan(x).any(dim=1).sum())} of {x.shape[0]} points)")
    return res


# (resolutions, T, device) -> (res_l int32, strides_l int32) on the device
_LEVEL_CACHE: dict = {}
_LEVEL_LOCK = threading.Lock()


def _level_tensors(res: tuple[int, ...], size: int, device: torch.device):
    key = (res, size, str(device))
    hit = _LEVEL_CACHE.get(key)
    if hit is None:
        strides = [r + 1 if d else 0 for r, d in zip(res, dense_levels(res, size))]
        hit = (
            torch.tensor(res, dtype=torch.int32, device=device),
            torch.tensor(strides, dtype=torch.int32, device=device),
        )
        with _LEVEL_LOCK:
            if len(_LEVEL_CACHE) > 64:
                _LEVEL_CACHE.clear()
            _LEVEL_CACHE[key] = hit
    return hit


# Levels encoded by one kernel thread, per device type (None: all levels); one launch covers all
# levels either way, in level-major order (thread (chunk, n) encodes point n at the levels of chunk).
# CPU: chunks of 4 levels: the threads sweep a few levels' tables at a time, which stay in cache
# (measured 1.5-2x faster than one thread walking all 16 levels), while sharing the per-point work.
# CUDA: one thread per (level, point), for parallelism and per-level L2 locality.
_LEVELS_PER_THREAD = {"cpu": 4, "cuda": 1}


def _levels_per_thread(device: torch.device, n_levels: int) -> int:
    lpt = _LEVELS_PER_THREAD.get(device.type)
    return n_levels if lpt is None else max(1, min(int(lpt), n_levels))


def _launch(kernel, x, n_levels, inputs) -> None:
    lpt = _levels_per_thread(x.device, n_levels)
    _warp.launch(
        kernel,
        dim=((n_levels + lpt - 1) // lpt, x.shape[0]),
        inputs=[inputs[0], inputs[1], inputs[2], inputs[3], lpt, *inputs[4:]],
        device=_warp.device_of(x),
        stream=_warp.stream_of(x),
    )


def _launch_fwd(x, table, res_t, strides_t):
    """Forward kernel; all tensors contiguous, on one device, of one float dtype."""
    from havefun.texture._hashgrid_wp import FWD_KERNELS

    n, (n_levels, _, n_feat) = x.shape[0], table.shape
    out = torch.empty(n, n_levels * n_feat, dtype=table.dtype, device=table.device)
    if n == 0:
        return out
    kernel = FWD_KERNELS[_warp.wp.float32 if x.dtype == torch.float32 else _warp.wp.float64]
    _launch(kernel, x, n_levels, [_warp.arr(x), _warp.arr(table), _warp.arr(res_t), _warp.arr(strides_t), _warp.arr(out)])
    return out


def _launch_bwd(x, table, res_t, strides_t, grad_out, need_x: bool, need_table: bool):
    """Backward kernel -> (grad_x or None, grad_table or None); inputs as for :func:`_launch_fwd`."""
    from havefun.texture._hashgrid_wp import BWD_KERNELS

    n, n_levels = x.shape[0], table.shape[0]
    grad_table = torch.zeros_like(table) if need_table else None
    grad_x = torch.zeros_like(x) if need_x else None
    if n == 0 or not (need_x or need_table):
        return grad_x, grad_table
    # placeholders for the gradients that are not wanted (never written by the kernel)
    gt = grad_table if need_table else table.new_zeros(1, 1, 1)
    gx = grad_x if need_x else x.new_zeros(1, 3)
    kernel = BWD_KERNELS[_warp.wp.float32 if x.dtype == torch.float32 else _warp.wp.float64]
    inputs = [_warp.arr(x), _warp.arr(table), _warp.arr(res_t), _warp.arr(strides_t), _warp.arr(grad_out)]
    _launch(kernel, x, n_levels, [*inputs, int(need_table), int(need_x), _warp.arr(gt), _warp.arr(gx)])
    return grad_x, grad_table


class _HashEncodeFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, table, res_t, strides_t):
        x = x.detach().contiguous()
        table_d = table.detach().contiguous()
        ctx.save_for_backward(x, table_d, res_t, strides_t)
        return _launch_fwd(x, table_d, res_t, strides_t)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        x, table, res_t, strides_t = ctx.saved_tensors
        need_x, need_table = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_out = grad_out.to(table.dtype).contiguous()
        grad_x, grad_table = _launch_bwd(x, table, res_t, strides_t, grad_out, bool(need_x), bool(need_table))
        return grad_x, grad_table, None, None


def hash_encode(
    x: "Float[torch.Tensor, 'N 3']",
    table: "Float[torch.Tensor, 'L T F']",
    resolutions: Resolutions,
    backend: str = "warp",
    check_nan: bool = True,
) -> "Float[torch.Tensor, 'N LF']":
    """Multi-resolution hash encoding of points in the unit cube (differentiable w.r.t. ``x`` and ``table``).

    Args:
        x: ``[N, 3]`` float32 or float64 positions, meant to lie in ``[0, 1]^3``. Points outside are
            **clamped** to the cube (so they take the features of the nearest boundary point) and
            receive a zero gradient w.r.t. the clamped coordinates; ±inf are clamped too; NaN is an
            error (see ``check_nan``).
        table: ``[L, T, F]`` feature table of the same dtype and device as ``x``; level ``l`` reads
            ``table[l]``. Dense levels (``(R_l + 1)^3 <= T``) use only the first ``(R_l + 1)^3`` rows.
        resolutions: ``L`` positive integer grid resolutions ``R_l`` (a sequence or a 1-D int/float
            tensor with integral values; see :func:`level_resolutions`). Level ``l`` has grid vertices
            ``0..R_l`` per axis at spacing ``1 / R_l``.
        backend: ``"warp"`` (Warp kernels, CPU or CUDA following the tensors; launched on torch's
            current stream) or ``"torch"`` (the plain-torch twin :func:`hash_encode_ref`).
        check_nan: reject NaN in ``x`` (costs one device sync on CUDA; pass ``False`` inside CUDA
            graphs or hot loops whose inputs are known to be finite; the kernels then treat NaN as 0).

    Returns:
        ``[N, L * F]`` features of ``x``'s dtype, level-major (``out[:, l * F + f]``).

    Gradients: w.r.t. ``table`` the weighted cotangents are scattered with atomic adds (on CUDA the
    order of float additions, hence the last bits, may vary run to run; on CPU it is deterministic);
    w.r.t. ``x`` the derivative of the trilinear weights, ``R_l * dw/dt``, computed only when ``x``
    requires grad (at a cell boundary the derivative of the cell on the upper side is taken).
    Double backward is not supported.

    Raises:
        TypeError, ValueError: on bad types, shapes, dtypes, devices, resolutions or NaN.
    """
    res = _validate(x, table, resolutions, backend, check_nan)
    if backend == "torch":
        return hash_encode_ref(x, table, res)
    res_t, strides_t = _level_tensors(res, table.shape[1], table.device)
    return _HashEncodeFn.apply(x, table, res_t, strides_t)
