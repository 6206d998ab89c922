"""Shared Warp plumbing: one-time initialisation, device mapping and torch interop.

Every Warp op in the package goes through these helpers so that

* Warp is initialised lazily and quietly, exactly once;
* the Warp device always follows the device of the torch tensors (``cpu`` or ``cuda:N``);
* launches on CUDA run on torch's current stream (so they order correctly with torch ops);
* tensors handed to Warp are contiguous and of the dtype the kernel expects;
* the per-launch host cost stays small: kernel arguments are low-level array descriptors
  (:func:`arr`) rather than ``wp.array`` objects, and torch's streams are wrapped once, not per call.
"""

from __future__ import annotations

import os
import threading

import torch

__all__ = ["wp", "init", "device_of", "to_wp", "arr", "Arg", "launch", "stream_of"]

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


# (device index, cuda stream handle) -> warp.Stream: torch's stream is wrapped once, not per call
_STREAMS: dict = {}


def stream_of(t: torch.Tensor):
    """Warp stream matching torch's current stream for the tensor's device (None on CPU); cached."""
    if t.device.type != "cuda":
        return None
    ts = torch.cuda.current_stream(t.device)
    key = (ts.device_index, ts.cuda_stream)
    s = _STREAMS.get(key)
    if s is None:
        init()
        s = wp.stream_from_torch(ts)
        with _LOCK:
            if len(_STREAMS) > 64:
                _STREAMS.clear()
            _STREAMS[key] = s
    return s


class Arg:
    """A kernel argument made from a torch tensor: Warp's low-level array descriptor (much cheaper
    to build and to pack than a ``wp.array``) together with the tensor it points into, which this
    object keeps alive until the launch that receives it has been enqueued. Made by :func:`arr`."""

    __slots__ = ("tensor", "ctype")

    def __init__(self, tensor: torch.Tensor, ctype):
        self.tensor = tensor
        self.ctype = ctype


def arr(t: torch.Tensor, dtype=None) -> Arg:
    """A launch argument for ``t`` (detached, made contiguous), optionally viewed as the Warp
    vector/matrix ``dtype`` (e.g. ``wp.vec3``, consuming the trailing dimension).

    Only for :func:`launch` inputs of kernels with concrete (non-generic) argument types; use
    :func:`to_wp` where Warp needs a real array (``wp.Mesh``, generic kernels).
    """
    t = t.detach()
    if not t.is_contiguous():
        t = t.contiguous()
    return Arg(t, wp.from_torch(t, dtype=dtype, return_ctype=True))


def launch(kernel, dim, inputs, device: str, stream=None, **kwargs) -> None:
    """``wp.launch`` on ``device``; on CUDA on the given (torch-derived) stream.

    ``inputs`` may hold :class:`Arg` items (from :func:`arr`): they are passed as descriptors while
    the list keeps their tensors alive.
    """
    init()
    args = [a.ctype if type(a) is Arg else a for a in inputs]
    if device == "cpu" or stream is None:
        wp.launch(kernel, dim=dim, inputs=args, device=device, **kwargs)
    else:
        wp.launch(kernel, dim=dim, inputs=args, device=device, stream=stream, **kwargs)
