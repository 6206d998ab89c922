"""A fast drop-in for Anny's MakeHuman target reader, used only while HaveFun builds Anny.

Anny 0.6's ``anny.models.full_model.load_blend_shape`` parses each gzipped ``.target.gz`` file
(lines ``vertex_id dx dy dz``) in Python, one ``torch.as_tensor`` per line: building the body
model reads 1,136 such files (~7 million lines), which is ~90 % of its first-build time on a 2-core
machine (profiled: 490 s of 544 s for the hand model on an AMD EPYC under load). This module reads
the same files with NumPy's C parser and gives the identical tensor (same float parsing and
rounding, the last line of a repeated vertex id wins, as in the original's in-order assignment).

:func:`fast_target_reader` swaps it in for the duration of a ``with`` block and restores Anny's
own function afterwards; :func:`load_blend_shape_ref` is Anny's function, the reference that
``tests/body/test_anny_fast.py`` compares against on real target files.
"""

from __future__ import annotations

import contextlib
import gzip
from typing import Iterator

import numpy as np
import torch

__all__ = ["load_blend_shape_fast", "fast_target_reader", "load_blend_shape_ref"]


def _read_target(filename) -> tuple[np.ndarray, np.ndarray]:
    """(ids [N] int64, offsets [N, 3] float64) of a MakeHuman ``.target.gz`` file."""
    with gzip.open(filename, "rb") as f:
        raw = f.read()
    # whitespace-separated numbers, 4 a line (NumPy's C text parser; correctly rounded like float())
    flat = np.fromstring(raw.decode("ascii"), dtype=np.float64, sep=" ")
    if flat.size % 4:
        raise ValueError(f"{filename}: expected 4 numbers a line (vertex id, dx, dy, dz), got {flat.size} numbers")
    table = flat.reshape(-1, 4)
    ids = table[:, 0].astype(np.int64)
    if not np.array_equal(ids, table[:, 0]):
        raise ValueError(f"{filename}: non-integer vertex id")
    return ids, table[:, 1:]


def load_blend_shape_fast(filename, vertices_count, world_transformation, dtype):
    """Same signature and result as ``anny.models.full_model.load_blend_shape``."""
    ids, offsets = _read_target(filename)
    if len(ids) and (ids.min() < 0 or ids.max() >= vertices_count):
        raise ValueError(f"{filename}: vertex id out of range [0, {vertices_count})")
    # a repeated id keeps its last line (the original assigns line by line)
    _, first_in_reversed = np.unique(ids[::-1], return_index=True)
    keep = len(ids) - 1 - first_in_reversed
    blend = torch.zeros((vertices_count, 3), dtype=dtype)
    if len(keep):
        blend[torch.from_numpy(ids[keep])] = torch.from_numpy(offsets[keep]).to(dtype)
    return world_transformation.apply(blend)


def load_blend_shape_ref(filename, vertices_count, world_transformation, dtype):
    """Anny's own reader (the reference)."""
    from anny.models import full_model

    return getattr(full_model, "_havefun_original_load_blend_shape", full_model.load_blend_shape)(
        filename, vertices_count, world_transformation, dtype)


@contextlib.contextmanager
def fast_target_reader() -> Iterator[None]:
    """Within the block, Anny builds read target files with :func:`load_blend_shape_fast`."""
    from anny.models import full_model

    original = full_model.load_blend_shape
    if original is load_blend_shape_fast:  # nested use
        yield
        return
    full_model._havefun_original_load_blend_shape = original
    full_model.load_blend_shape = load_blend_shape_fast
    try:
        yield
    finally:
        full_model.load_blend_shape = original
