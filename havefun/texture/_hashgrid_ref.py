"""Plain-torch twin of the multi-resolution hash encoding (the reference the Warp kernels are tested against).

Same semantics as :mod:`havefun.texture._hashgrid_wp` (see :func:`havefun.texture.hash_encode`):
clamp to ``[0, 1]``, ``pos = x * R``, ``cell = min(floor(pos), R - 1)``, dense indexing when
``(R + 1)^3 <= T``, the Instant-NGP spatial hash otherwise, trilinear weights. Gradients come from
torch autograd (``floor`` and the indices carry none; ``clamp`` passes the gradient for
``0 <= x <= 1``), which is exactly what the Warp backward computes.

Vectorised over points, a Python loop over levels and the 8 corners: fine for tests and small
inputs, slow and memory-hungry for big ones.
"""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["hash_encode_ref", "PRIMES"]

#: Instant-NGP's primes of the spatial hash, for the x, y, z grid coordinates.
PRIMES = (1, 2654435761, 805459861)
_MASK32 = 0xFFFFFFFF


def _corner_index(corner_nx3: torch.Tensor, res: int, size: int) -> torch.Tensor:
    """Row of the level's table for integer grid corners ``[N, 3]`` (int64) -> ``[N]`` int64."""
    if (res + 1) ** 3 <= size:
        stride = res + 1
        return corner_nx3[:, 0] + stride * (corner_nx3[:, 1] + stride * corner_nx3[:, 2])
    h = (
        ((corner_nx3[:, 0] * PRIMES[0]) & _MASK32)
        ^ ((corner_nx3[:, 1] * PRIMES[1]) & _MASK32)
        ^ ((corner_nx3[:, 2] * PRIMES[2]) & _MASK32)
    )
    return h % size


def hash_encode_ref(x: torch.Tensor, table: torch.Tensor, resolutions: Sequence[int]) -> torch.Tensor:
    """Reference hash encoding, differentiable w.r.t. ``x`` and ``table`` by torch autograd.

    Args:
        x: ``[N, 3]`` float positions in ``[0, 1]^3`` (clamped), same dtype/device as ``table``.
        table: ``[L, T, F]`` float feature table (level ``l`` uses ``table[l]``).
        resolutions: ``L`` positive ints, the grid resolution ``R`` of each level.

    Returns:
        ``[N, L * F]``: level-major features (``out[:, l * F + f]``).

    No input validation: call :func:`havefun.texture.hash_encode` with ``backend="torch"`` for that.
    """
    n_levels, size, n_feat = table.shape
    xc_nx3 = x.clamp(0.0, 1.0)
    bits_8x3 = torch.tensor(
        [[c & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], device=x.device, dtype=torch.int64
    )
    feats = []
    for level in range(n_levels):
        res = int(resolutions[level])
        pos_nx3 = xc_nx3 * res
        cell_nx3 = torch.floor(pos_nx3.detach()).to(torch.int64).clamp(max=res - 1)
        t_nx3 = pos_nx3 - cell_nx3.to(pos_nx3.dtype)
        acc_nxf = torch.zeros(x.shape[0], n_feat, dtype=table.dtype, device=table.device)
        for c in range(8):
            bits = bits_8x3[c]
            idx_n = _corner_index(cell_nx3 + bits, res, size)
            w_nx3 = torch.where(bits.bool(), t_nx3, 1.0 - t_nx3)
            w_n = w_nx3[:, 0] * w_nx3[:, 1] * w_nx3[:, 2]
            acc_nxf = acc_nxf + w_n[:, None] * table[level][idx_n]
        feats.append(acc_nxf)
    return torch.cat(feats, dim=-1)
