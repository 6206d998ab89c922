"""Shared Warp plumbing: one-time initialisation, device mapping and torch interop.

Every Warp op in the package goes through these helpers so that

* Warp is initialised lazily and quietly, exactly once;
* the Warp device always follows the device of the torch tensors (``cpu`` or ``cuda:N``);
* launches on CUDA run on torch's current stream (so they order correctly with torch ops);
* tensors handed to Warp are contiguous and of the dtype the kernel expects.
"""

from __future__ import annotations

import os
import threading

import torch

__all__ = ["wp", "init", "device_of", "to_wp", "launch", "stream_of"]

import warp as wp  # noqa: E402  (re-exported)

# Quiet (warnings and errors only) before anything can initialise Warp: a kernel launch or a
# wp.Mesh initialises it lazily. HAVEFUN_WARP_VERBOSE=1 keeps Warp's start-up and module messages.
if os.environ.get("HAVEFUN_WARP_VERBOSE", "0") != "1":
    wp.config.log_level = getattr(wp, "LOG_WARNING", 30)

_LOCK = threading.Lock()
_INITIALISED = False


def init() -> None:
    """Initialise Warp once (quietly unless ``HAVEFUN_WARP_VERBOSE=1``)."""
    global _INITIALISED
    if _INITIALISED:
        return
    with _LOCK:
        if _INITIALISED:
            return
        wp.init()
        _INITIALISED = True


def device_of(t: torch.Tensor) -> str:
    """Warp device string for a torch tensor's device (``"cpu"`` or ``"cuda:N"``)."""
    init()
    if t.device.type == "cpu":
        return "cpu"
    if t.device.type == "cuda":
        index = t.device.index if t.device.index is not None else torch.cuda.current_device()
        return f"cuda:{index}"
    raise ValueError(f"Warp ops support cpu and cuda tensors, got a tensor on {t.device}")


_DTYPES = {
    wp.float32: torch.float32,
    wp.float64: torch.float64,
    wp.int32: torch.int32,
    wp.int64: torch.int64,
    wp.uint32: torch.int32,
    wp.uint64: torch.int64,
}


def to_wp(t: torch.Tensor, dtype=None, requires_grad: bool = False):
    """Wrap a torch tensor as a Warp array without copying (made contiguous first).

    ``dtype`` may be a Warp vector/matrix type (e.g. ``wp.vec3``) when the trailing
    dimension(s) of ``t`` match it. The tensor is detached: gradients are handled by the
    torch autograd wrappers of each op, never by Warp's tape.
    """
    init()
    t = t.detach()
    if not t.is_contiguous():
        t = t.contiguous()
    return wp.from_torch(t, dtype=dtype, requires_grad=requires_grad)


def stream_of(t: torch.Tensor):
    """Warp stream matching torch's current stream for the tensor's device (None on CPU)."""
    if t.device.type == "cuda":
        return wp.stream_from_torch(torch.cuda.current_stream(t.device))
    return None


def launch(kernel, dim, inputs, device: str, stream=None, **kwargs) -> None:
    """``wp.launch`` on ``device``; on CUDA on the given (torch-derived) stream."""
    init()
    if device == "cpu" or stream is None:
        wp.launch(kernel, dim=dim, inputs=inputs, device=device, **kwargs)
    else:
        wp.launch(kernel, dim=dim, inputs=inputs, device=device, stream=stream, **kwargs)
