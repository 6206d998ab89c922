"""Differentiable rasterization primitives in the spirit of nvdiffrast: ``rasterize``,
``interpolate`` and ``antialias``.

Each is a validated public function over a private ``torch.autograd.Function`` whose forward and
backward passes are Warp kernels (:mod:`havefun.render._raster_wp`, whose docstring explains the
algorithms: tile binning by prefix sum, the deterministic 64-bit depth test, the analytic
gradients). ``backend="torch"`` runs the plain-torch twins of :mod:`havefun.render._raster_ref`
instead (slow; differentiable through autograd; used by the tests).

Conventions (docs/conventions.md): ``pos_clip [B, V, 4]`` homogeneous clip coordinates; pixel row
``i`` at ``y_ndc = (2i + 1)/H - 1`` (row 0 at ``y_ndc = -1``), column ``j`` at ``x_ndc = (2j+1)/W - 1``;
``rast [B, H, W, 4] = (u, v, z/w, triangle_id + 1)`` with zeros on the background; the smallest
``z/w`` wins and equal depths go to the smaller triangle id; triangles with a vertex at ``w <= 0``
are culled (no near-plane clipping); both windings are drawn.

dtypes: the Warp backend computes in float32; float64 ``pos_clip``/``attr``/``color`` are accepted
and cast (gradients flow back in the input dtype). The torch backend computes in the input dtype
(float32 or float64: ``gradcheck``). Triangle ids are stored as float32, so ``F < 2**24``.

Gradients: ``rasterize`` maps the gradient of ``(u, v, z/w)`` to ``pos_clip``; ``interpolate``
gives gradients w.r.t. ``attr`` and ``rast[..., :2]``; ``antialias`` gives gradients w.r.t.
``color`` and ``pos_clip`` (the silhouette edges' vertices). The coverage (which triangle is seen
at a pixel) carries no gradient; silhouette gradients come from ``antialias`` only.
"""

from __future__ import annotations

import numbers

import torch

from havefun._tensor_cache import TensorCache
from havefun.render import _raster_ref as _ref

__all__ = ["rasterize", "interpolate", "antialias", "edge_partners", "edge_topology"]

_MAX_FACES = 1 << 24  # triangle ids + 1 must be exact in float32
_BACKENDS = ("warp", "torch")


def _wp():
    """The Warp kernels, imported lazily (the torch backend does not need Warp to load)."""
    from havefun.render import _raster_wp

    return _raster_wp


# ------------------------------------------------------------------------- per-tensor caches
def _index_range(tri: torch.Tensor) -> tuple[int, int]:
    if tri.numel() == 0:
        return 0, -1
    mm = torch.stack([tri.min(), tri.max()]).cpu()
    return int(mm[0]), int(mm[1])


_tri_range = TensorCache(_index_range)
def _edge_partners(tri: torch.Tensor) -> torch.Tensor:
    tri = tri.detach()
    if tri.device.type == "cpu" and tri.dtype == torch.int32 and tri.ndim == 2 and tri.shape[1] == 3 and tri.shape[0] > 0:
        lo, hi = _tri_range(tri)
        if lo >= 0:
            # a counting sort in Warp kernels (one thread): the same result, ~4x faster than the sort
            return _wp().edge_partners_cpu(tri.contiguous(), hi + 1)
    return _ref.edge_partners(tri)


_partners = TensorCache(_edge_partners)


def edge_partners(tri: torch.Tensor) -> torch.Tensor:
    """The partner half-edge of each edge of each triangle, ``[F, 3]`` int32, -1 on boundary edges.

    ``partner[t, k] = 3 t' + k'``: triangle ``t'`` shares the edge of triangle ``t`` that faces
    its vertex ``k``, and ``k'`` is its own vertex facing that edge. ``antialias`` walks across
    them. Cached per ``tri`` tensor (object and version), so calling ``antialias`` every iteration
    with the same faces builds it once.
    """
    return _partners(tri)


def edge_topology(tri: torch.Tensor) -> torch.Tensor:
    """Opposite vertex across each edge of each triangle, ``[F, 3]`` int32, -1 on boundary edges.

    ``opp[t, k]`` belongs to the edge of triangle ``t`` that faces its vertex ``k``: the vertex of
    its partner half-edge (:func:`edge_partners`, whose cache it shares).
    """
    return _ref.opposite_vertices(tri, edge_partners(tri))


# ----------------------------------------------------------------------------------- validation
def _shape(t: torch.Tensor) -> str:
    return f"{t.dtype} {tuple(t.shape)}"


def _check_backend(fn: str, backend: str) -> None:
    if backend not in _BACKENDS:
        raise ValueError(f"{fn}(): backend must be one of {_BACKENDS}, got {backend!r}")


def _check_tensor(fn: str, name: str, t, expected: str) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{fn}(): {name} must be a torch.Tensor ({expected}), got {type(t).__name__}")


def _check_float(fn: str, name: str, t: torch.Tensor, expected: str) -> None:
    if t.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"{fn}(): {name} must be a float32 or float64 tensor of shape {expected}, got {_shape(t)}")


def _nonfinite(t: torch.Tensor) -> bool:
    if t.dtype == torch.float32:
        return _wp().any_nonfinite(t)  # single-threaded on the CPU: no torch-thread stalls
    return not bool(torch.isfinite(t).all())


# one check (and one host sync on CUDA) per tensor: antialias() re-uses rasterize()'s verdict
_nonfinite_cached = TensorCache(_nonfinite)


def _has_nonfinite(t: torch.Tensor, backend: str) -> bool:
    if backend == "torch":
        return not bool(torch.isfinite(t).all())
    return _nonfinite_cached(t)


def _check_pos(fn: str, pos: torch.Tensor, backend: str) -> None:
    _check_tensor(fn, "pos_clip", pos, "[B, V, 4]")
    if pos.ndim != 3 or pos.shape[-1] != 4:
        hint = "; add the batch dimension with pos_clip[None]" if pos.ndim == 2 and pos.shape[-1] == 4 else ""
        raise ValueError(f"{fn}(): pos_clip must have shape [B, V, 4], got {_shape(pos)}{hint}")
    _check_float(fn, "pos_clip", pos, "[B, V, 4]")
    if pos.device.type not in ("cpu", "cuda"):
        raise ValueError(f"{fn}(): pos_clip must be on a cpu or cuda device, got {pos.device}")
    if pos.numel() > 0 and _has_nonfinite(pos, backend):
        raise ValueError(f"{fn}(): pos_clip has non-finite values (nan or inf)")


def _check_tri(fn: str, tri: torch.Tensor, device: torch.device, n_verts: int | None) -> None:
    _check_tensor(fn, "tri", tri, "int32 [F, 3]")
    if tri.ndim != 2 or tri.shape[1] != 3 or tri.dtype != torch.int32:
        raise ValueError(f"{fn}(): tri must be an int32 tensor of shape [F, 3], got {_shape(tri)}; use tri.int()")
    if tri.device != device:
        raise ValueError(f"{fn}(): tri is on {tri.device} but the other inputs are on {device}")
    if tri.shape[0] >= _MAX_FACES:
        raise ValueError(f"{fn}(): tri has {tri.shape[0]} triangles, at most {_MAX_FACES - 1} are supported")
    if n_verts is not None and tri.shape[0] > 0:
        lo, hi = _tri_range(tri)
        if lo < 0 or hi >= n_verts:
            raise ValueError(
                f"{fn}(): tri indices must be in [0, {n_verts - 1}] (V = {n_verts}), got values in [{lo}, {hi}]"
            )


def _check_resolution(fn: str, resolution) -> tuple[int, int]:
    ok = isinstance(resolution, (tuple, list, torch.Size)) and len(resolution) == 2
    ok = ok and all(isinstance(r, numbers.Integral) and not isinstance(r, bool) and int(r) > 0 for r in resolution)
    if not ok:
        raise ValueError(f"{fn}(): resolution must be a pair of positive ints (height, width), got {resolution!r}")
    return int(resolution[0]), int(resolution[1])


def _check_rast(fn: str, rast: torch.Tensor, device: torch.device, batch: int | None) -> None:
    _check_tensor(fn, "rast", rast, "[B, H, W, 4]")
    if rast.ndim != 4 or rast.shape[-1] != 4:
        raise ValueError(f"{fn}(): rast must have shape [B, H, W, 4] (the output of rasterize()), got {_shape(rast)}")
    _check_float(fn, "rast", rast, "[B, H, W, 4]")
    if rast.device != device:
        raise ValueError(f"{fn}(): rast is on {rast.device} but the other inputs are on {device}")
    if batch is not None and rast.shape[0] != batch:
        raise ValueError(f"{fn}(): rast has batch size {rast.shape[0]}, expected {batch}")


# ------------------------------------------------------------------------------ autograd glue
class _RasterizeFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, pos, tri, height: int, width: int):
        rast = _wp().rasterize_fwd(pos.contiguous(), tri.contiguous(), height, width)
        ctx.save_for_backward(pos, tri, rast)
        return rast

    @staticmethod
    def backward(ctx, grad_rast):
        if not ctx.needs_input_grad[0]:
            return None, None, None, None
        pos, tri, rast = ctx.saved_tensors
        grad_pos = _wp().rasterize_bwd(pos.contiguous(), tri.contiguous(), rast, grad_rast.contiguous())
        return grad_pos, None, None, None


class _InterpolateFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, attr, rast, tri):
        attr, rast, tri = attr.contiguous(), rast.contiguous(), tri.contiguous()
        ctx.save_for_backward(attr, rast, tri)
        return _wp().interpolate_fwd(attr, rast, tri)

    @staticmethod
    def backward(ctx, grad_out):
        want_attr, want_rast = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        if not (want_attr or want_rast):
            return None, None, None
        attr, rast, tri = ctx.saved_tensors
        grad_attr, grad_rast = _wp().interpolate_bwd(attr, rast, tri, grad_out.contiguous(), want_attr, want_rast)
        return grad_attr, grad_rast, None


class _AntialiasFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, color, rast, pos, tri, partner):
        color, rast, pos, tri = color.contiguous(), rast.contiguous(), pos.contiguous(), tri.contiguous()
        out, aa_alpha, aa_info = _wp().antialias_fwd(color, rast, pos, tri, partner)
        ctx.save_for_backward(color, pos, tri, aa_alpha, aa_info)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        want_color, want_pos = ctx.needs_input_grad[0], ctx.needs_input_grad[2]
        if not (want_color or want_pos):
            return None, None, None, None, None
        color, pos, tri, aa_alpha, aa_info = ctx.saved_tensors
        grad_color, grad_pos = _wp().antialias_bwd(
            color, pos, tri, aa_alpha, aa_info, grad_out.contiguous(), want_color, want_pos
        )
        return grad_color, None, grad_pos, None, None


# ------------------------------------------------------------------------------ public functions
def rasterize(
    pos_clip: torch.Tensor, tri: torch.Tensor, resolution: tuple[int, int], *, backend: str = "warp"
) -> torch.Tensor:
    """Rasterize triangles: which triangle is seen at each pixel centre, and where.

    Args:
        pos_clip: ``[B, V, 4]`` float32 (float64 is cast) homogeneous clip-space vertex positions,
            one set per view (the batch); cpu or cuda, the output follows.
        tri: ``[F, 3]`` int32 vertex indices, same device. ``F = 0`` gives an empty image.
        resolution: ``(H, W)`` in pixels.
        backend: ``"warp"`` (kernels) or ``"torch"`` (reference twin, computes in pos_clip's dtype).

    Returns:
        ``rast [B, H, W, 4]`` float32: perspective-correct barycentrics ``(u, v)`` of the triangle's
        vertices 0 and 1 (vertex 2 has ``1 - u - v``), ``z/w`` (NDC depth) and ``triangle_id + 1``;
        all zeros where no triangle covers the pixel centre. Differentiable w.r.t. ``pos_clip``
        through ``(u, v, z/w)``.
    """
    fn = "rasterize"
    _check_backend(fn, backend)
    _check_pos(fn, pos_clip, backend)
    _check_tri(fn, tri, pos_clip.device, pos_clip.shape[1])
    H, W = _check_resolution(fn, resolution)
    B, V = pos_clip.shape[:2]
    if backend == "torch":
        return _ref.rasterize_ref(pos_clip, tri, (H, W))
    pos32 = pos_clip.float()
    if B == 0 or V == 0 or tri.shape[0] == 0:
        return torch.zeros((B, H, W, 4), dtype=torch.float32, device=pos_clip.device) + 0.0 * pos32.sum()
    return _RasterizeFn.apply(pos32, tri, H, W)


def interpolate(attr: torch.Tensor, rast: torch.Tensor, tri: torch.Tensor, *, backend: str = "warp") -> torch.Tensor:
    """Interpolate per-vertex attributes at the pixels of ``rast``.

    Args:
        attr: ``[B, V, C]`` (one set per view) or ``[V, C]`` (shared) float32 (float64 is cast).
        rast: ``[B, H, W, 4]`` output of :func:`rasterize`.
        tri: ``[F, 3]`` int32 indices into ``attr``'s vertices (may differ from the rasterized
            triangles' indices, e.g. UV faces, as long as the triangle ids correspond).
        backend: ``"warp"`` or ``"torch"``.

    Returns:
        ``[B, H, W, C]`` float32, ``u a_0 + v a_1 + (1 - u - v) a_2`` of the pixel's triangle, 0 on the
        background. Differentiable w.r.t. ``attr`` and ``rast[..., :2]``.
    """
    fn = "interpolate"
    _check_backend(fn, backend)
    _check_tensor(fn, "attr", attr, "[B, V, C] or [V, C]")
    if attr.ndim not in (2, 3):
        raise ValueError(f"{fn}(): attr must have shape [B, V, C] or [V, C], got {_shape(attr)}")
    _check_float(fn, "attr", attr, "[B, V, C] or [V, C]")
    if attr.device.type not in ("cpu", "cuda"):
        raise ValueError(f"{fn}(): attr must be on a cpu or cuda device, got {attr.device}")
    _check_rast(fn, rast, attr.device, attr.shape[0] if attr.ndim == 3 else None)
    V = attr.shape[-2]
    _check_tri(fn, tri, attr.device, V)
    B, H, W, _ = rast.shape
    C = attr.shape[-1]
    if backend == "torch":
        return _ref.interpolate_ref(attr, rast, tri)
    attr32 = attr.float()
    if B == 0 or C == 0 or tri.shape[0] == 0 or V == 0:
        return torch.zeros((B, H, W, C), dtype=torch.float32, device=attr.device) + 0.0 * attr32.sum()
    return _InterpolateFn.apply(attr32, rast.float(), tri)


def antialias(
    color: torch.Tensor, rast: torch.Tensor, pos_clip: torch.Tensor, tri: torch.Tensor, *, backend: str = "warp"
) -> torch.Tensor:
    """Analytic antialiasing of silhouette edges (Laine et al. 2020; nvdiffrast's ``antialias``).

    Wherever two horizontally or vertically adjacent pixels see different triangles (or one sees
    the background), the silhouette edge crossing between the pixel centres blends the two
    colours by its coverage. The edge is searched from the front triangle across the inner edges
    between the centres (up to 32 triangles), so a finely tessellated surface (several triangles
    per pixel, as marching tets gives) is antialiased along its whole outline; nvdiffrast looks
    at the front triangle's own edges only. This is what makes the image (e.g. a mask) depend
    continuously on the vertex positions, hence silhouette gradients.

    Args:
        color: ``[B, H, W, C]`` float32 (float64 is cast) image to antialias, e.g. shaded colour.
        rast: ``[B, H, W, 4]`` the :func:`rasterize` output the image was made from.
        pos_clip: ``[B, V, 4]`` the clip-space positions given to :func:`rasterize`.
        tri: ``[F, 3]`` int32 the triangles given to :func:`rasterize` (its edge topology is built
            once per tensor and cached).
        backend: ``"warp"`` or ``"torch"``.

    Returns:
        ``[B, H, W, C]`` float32, differentiable w.r.t. ``color`` and ``pos_clip`` (not ``rast``).
    """
    fn = "antialias"
    _check_backend(fn, backend)
    _check_tensor(fn, "color", color, "[B, H, W, C]")
    if color.ndim != 4:
        raise ValueError(f"{fn}(): color must have shape [B, H, W, C], got {_shape(color)}")
    _check_float(fn, "color", color, "[B, H, W, C]")
    _check_pos(fn, pos_clip, backend)
    if color.device != pos_clip.device:
        raise ValueError(f"{fn}(): color is on {color.device} but pos_clip is on {pos_clip.device}")
    if pos_clip.shape[0] != color.shape[0]:
        raise ValueError(f"{fn}(): pos_clip has batch size {pos_clip.shape[0]}, color has {color.shape[0]}")
    _check_rast(fn, rast, color.device, color.shape[0])
    if rast.shape[1:3] != color.shape[1:3]:
        raise ValueError(
            f"{fn}(): rast has resolution {tuple(rast.shape[1:3])} but color has {tuple(color.shape[1:3])}"
        )
    _check_tri(fn, tri, color.device, pos_clip.shape[1])
    partner = edge_partners(tri)
    if backend == "torch":
        return _ref.antialias_ref(color, rast, pos_clip, tri, partner)
    color32 = color.float()
    B, H, W, C = color.shape
    if B == 0 or C == 0 or tri.shape[0] == 0 or pos_clip.shape[1] == 0:
        return color32 + 0.0 * pos_clip.float().sum()
    return _AntialiasFn.apply(color32, rast.float(), pos_clip.float(), tri, partner)
