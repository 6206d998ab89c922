"""Texture baking: parametrise an arbitrary mesh into a UV atlas (xatlas) and bake a colour field into it.

The reconstructed DMTet mesh has no UVs and its colour is a field ``color_fn(points) -> rgb`` over
canonical space. For export we need a UV texture: :func:`uv_atlas` cuts the mesh into charts and
packs them into the unit square (xatlas), :func:`bake_texture` rasterises the atlas with the
project's rasterizer (each texel gets the canonical surface point under it), evaluates the colour
field there and grows the charts' colours into the padding so bilinear lookups and mipmaps near
seams stay clean. Meshes that already carry a UV texture (the Anny template) are passed through.

UVs follow the project's OBJ convention (v = 0 at the bottom row of the image, docs/BODY_MODELS.md);
the glTF writer flips v.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np
import torch

from havefun.data.benchmark.appearance import dilate_texture, texel_attributes
from havefun.motion.drive import evaluate_color_fn

__all__ = ["BakedTexture", "uv_atlas", "bake_texture", "resolve_texture"]


@dataclass
class BakedTexture:
    """A UV texture for a mesh.

    Attributes:
        uv: float32 ``[T, 2]`` in [0, 1], OBJ convention (v = 0 at the bottom image row).
        face_uv: int64 ``[F, 3]`` indices into ``uv``, corner by corner with the mesh's faces.
        image: float32 ``[R, R, 3]`` in [0, 1], row 0 at the top.
    """

    uv: torch.Tensor
    face_uv: torch.Tensor
    image: torch.Tensor

    def png_bytes(self) -> bytes:
        """The image as PNG bytes (8-bit RGB; values written as they are, as the renders are)."""
        import imageio.v3 as iio

        img = (self.image.detach().cpu().clamp(0, 1).numpy() * 255).round().astype(np.uint8)
        return iio.imwrite("<bytes>", img, extension=".png")


def _check_mesh(fn: str, verts, faces) -> None:
    if not isinstance(verts, torch.Tensor) or verts.ndim != 2 or verts.shape[1] != 3 or not verts.is_floating_point():
        raise ValueError(f"{fn}: verts must be a float tensor [V, 3], got {getattr(verts, 'shape', type(verts).__name__)}")
    if not isinstance(faces, torch.Tensor) or faces.ndim != 2 or faces.shape[1] != 3 or faces.is_floating_point():
        raise ValueError(f"{fn}: faces must be an integer tensor [F, 3], got {getattr(faces, 'shape', type(faces).__name__)}")
    if faces.shape[0] == 0:
        raise ValueError(f"{fn}: the mesh has no faces")


def uv_atlas(verts: torch.Tensor, faces: torch.Tensor, *, resolution: int = 1024, padding: int = 4, max_iterations: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """UV-parametrise a triangle mesh with xatlas.

    Args:
        verts: float ``[V, 3]``; faces: int ``[F, 3]``.
        resolution: the texture size the atlas is packed for; padding: texels between charts.
        max_iterations: xatlas chart-growing iterations (1 is fast and fine for baking).
    Returns:
        ``(uv float32 [T, 2], face_uv int64 [F, 3])``, OBJ convention (v up). Faces keep their order.
    Raises:
        ImportError: xatlas is not installed (``pip install xatlas``).
    """
    fn = "uv_atlas()"
    _check_mesh(fn, verts, faces)
    try:
        import xatlas
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError(f"{fn}: needs the xatlas package (pip install xatlas)") from e
    v = verts.detach().cpu().numpy().astype(np.float32)
    f = faces.detach().cpu().numpy().astype(np.uint32)
    atlas = xatlas.Atlas()
    atlas.add_mesh(v, f)
    co = xatlas.ChartOptions()
    co.max_iterations = int(max_iterations)
    po = xatlas.PackOptions()
    po.resolution = int(resolution)
    po.padding = int(padding)
    po.bilinear = True
    po.create_image = False
    atlas.generate(co, po)
    _vmap, idx, uv = atlas[0]
    if idx.shape != f.shape:
        raise RuntimeError(f"{fn}: xatlas returned {idx.shape[0]} faces for {f.shape[0]}")
    # xatlas keeps the face order; flip v so that v = 0 is the bottom row (its v grows downwards)
    uv = uv.astype(np.float32).copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    return torch.from_numpy(uv), torch.from_numpy(idx.astype(np.int64))


def bake_texture(
    verts: torch.Tensor,
    faces: torch.Tensor,
    uv: torch.Tensor,
    face_uv: torch.Tensor,
    color_fn: Callable[[torch.Tensor], torch.Tensor],
    resolution: int = 1024,
    *,
    dilate: int = 16,
    chunk: int = 1 << 16,
) -> torch.Tensor:
    """Bake ``color_fn`` (canonical points ``[N, 3]`` -> rgb ``[N, 3]`` in [0, 1]) into a UV texture.

    Each covered texel takes the colour at the surface point its centre maps to (the UV layout is
    rasterised with :func:`havefun.render.rasterize`, positions interpolated with the barycentrics);
    empty texels near the charts get the average of their covered neighbours (``dilate`` rings),
    the rest a mid grey.

    Returns:
        float32 ``[R, R, 3]`` (row 0 = the top of the image, v = 1).
    """
    fn = "bake_texture()"
    _check_mesh(fn, verts, faces)
    if not isinstance(uv, torch.Tensor) or uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"{fn}: uv must be a float tensor [T, 2], got {getattr(uv, 'shape', type(uv).__name__)}")
    if not isinstance(face_uv, torch.Tensor) or tuple(face_uv.shape) != tuple(faces.shape):
        raise ValueError(f"{fn}: face_uv must be [F={faces.shape[0]}, 3] like faces, got {getattr(face_uv, 'shape', type(face_uv).__name__)}")
    if not callable(color_fn):
        raise TypeError(f"{fn}: color_fn must be callable, got {type(color_fn).__name__}")
    if resolution < 8:
        raise ValueError(f"{fn}: resolution must be >= 8, got {resolution}")
    dev = verts.device
    pos, covered = texel_attributes(uv.to(dev).float(), face_uv.to(dev), faces.to(dev), verts.detach().float(), int(resolution))
    tex = torch.full((resolution, resolution, 3), 0.5, dtype=torch.float32, device=dev)
    pts = pos[covered]
    if pts.shape[0]:
        tex[covered] = evaluate_color_fn(color_fn, pts, chunk).to(dev)
    tex_np = dilate_texture(tex.cpu().numpy(), covered.cpu().numpy(), iterations=int(dilate))
    return torch.from_numpy(np.ascontiguousarray(tex_np)).float()


def resolve_texture(mesh, resolution: int = 1024, *, atlas: Optional[tuple[torch.Tensor, torch.Tensor]] = None) -> Optional[BakedTexture]:
    """The UV texture of a :class:`havefun.motion.DrivableMesh` for export.

    A mesh with its own UV texture is passed through; a mesh with ``color_fn`` is parametrised
    (``atlas = (uv, face_uv)`` if given, else :func:`uv_atlas`) and baked at ``resolution``;
    a mesh with neither gives None (the exporters then use a plain grey material).
    """
    if mesh.texture is not None:
        return BakedTexture(mesh.uv.detach().float().cpu(), mesh.face_uv.detach().long().cpu(), mesh.texture.detach().float().cpu())
    if mesh.color_fn is None:
        return None
    uv, face_uv = atlas if atlas is not None else uv_atlas(mesh.verts, mesh.faces, resolution=resolution)
    img = bake_texture(mesh.verts, mesh.faces, uv, face_uv, mesh.color_fn, resolution)
    return BakedTexture(uv.float().cpu(), face_uv.long().cpu(), img)
