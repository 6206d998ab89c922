"""A small cache of values derived from a tensor's content, keyed by the tensor object and its version."""

from __future__ import annotations

import weakref
from typing import Callable

import torch

__all__ = ["TensorCache"]


class TensorCache:
    """Small cache of values derived from a tensor's content (e.g. the edge topology of ``tri``).

    Keyed by the tensor object (weakly referenced) and its version counter, so an in-place edit
    or a new tensor at a recycled address never hits a stale entry.
    """

    def __init__(self, fn: Callable[[torch.Tensor], object], max_entries: int = 32):
        self._fn = fn
        self._max = max_entries
        self._entries: dict[int, tuple[weakref.ref, int, object]] = {}

    def __call__(self, t: torch.Tensor):
        try:
            version = t._version
        except RuntimeError:  # inference tensors have no version counter
            return self._fn(t)
        key = id(t)
        hit = self._entries.get(key)
        if hit is not None and hit[0]() is t and hit[1] == version:
            return hit[2]
        value = self._fn(t)
        if len(self._entries) >= self._max:
            self._entries.pop(next(iter(self._entries)))
        entries = self._entries
        self._entries[key] = (weakref.ref(t, lambda _r, k=key: entries.pop(k, None)), version, value)
        return value
