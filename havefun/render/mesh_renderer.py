"""Render a (posed) triangle mesh to RGB, mask, depth and normal images.

Built only from the rasterizer's primitives (``rasterize``, ``interpolate``, ``antialias``), so every
output is differentiable w.r.t. vertex positions and colours, silhouettes included.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from havefun._tensor_cache import TensorCache
from havefun.render.camera import Cameras
from havefun.render.rasterize import antialias, interpolate, rasterize

__all__ = ["vertex_normals", "vertex_normals_ref", "face_normals", "sample_texture", "render_mesh", "RenderOutput", "lambert_shading"]


def face_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unnormalised face normals ``[..., F, 3]`` (length = 2 × area), right-hand rule."""
    f = faces.long()
    v0, v1, v2 = verts[..., f[:, 0], :], verts[..., f[:, 1], :], verts[..., f[:, 2], :]
    return torch.cross(v1 - v0, v2 - v0, dim=-1)


def vertex_normals_ref(verts: torch.Tensor, faces: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Plain-torch twin of :func:`vertex_normals` (autograd through one ``index_add``)."""
    fn = face_normals(verts, faces)
    f = faces.long()
    # one scatter of the 3F corner contributions (corner 0 of every face, then corner 1, then 2:
    # each vertex sums its contributions in the same order as three separate index_adds would)
    vn = torch.zeros_like(verts).index_add(-2, f.t().reshape(-1), torch.cat([fn, fn, fn], dim=-2))
    return vn / vn.norm(dim=-1, keepdim=True).clamp_min(eps)


def _index_range(faces: torch.Tensor) -> tuple[int, int]:
    if faces.numel() == 0:
        return 0, -1
    mm = torch.stack([faces.min(), faces.max()]).cpu()
    return int(mm[0]), int(mm[1])


_faces_range = TensorCache(_index_range)  # validated once per faces tensor (object and version)


class _FaceNormalAccFn(torch.autograd.Function):
    """``acc [U, V, 3]``: per vertex, the sum of its faces' unnormalised normals (Warp kernels)."""

    @staticmethod
    def forward(ctx, verts, faces):
        # Warp loads at the first Warp launch (as in rasterize._wp()): the torch backend does not need it
        from havefun import _warp
        from havefun.render._normals_wp import ACC_KERNELS

        verts = verts.detach().contiguous()
        vtype = _warp.wp.vec3 if verts.dtype == torch.float32 else _warp.wp.vec3d
        acc = torch.zeros_like(verts)
        if faces.shape[0] and verts.shape[0]:
            _warp.launch(ACC_KERNELS[vtype], dim=(verts.shape[0], faces.shape[0]),
                         inputs=[_warp.arr(verts, vtype), _warp.arr(faces, _warp.wp.vec3i), _warp.arr(acc, vtype)],
                         device=_warp.device_of(verts), stream=_warp.stream_of(verts))
        ctx.save_for_backward(verts, faces)
        return acc

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_acc):
        from havefun import _warp
        from havefun.render._normals_wp import ACC_BWD_KERNELS

        verts, faces = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        vtype = _warp.wp.vec3 if verts.dtype == torch.float32 else _warp.wp.vec3d
        grad_acc = grad_acc.to(verts.dtype).contiguous()
        grad = torch.zeros_like(verts)
        if faces.shape[0] and verts.shape[0]:
            _warp.launch(ACC_BWD_KERNELS[vtype], dim=(verts.shape[0], faces.shape[0]),
                         inputs=[_warp.arr(verts, vtype), _warp.arr(faces, _warp.wp.vec3i), _warp.arr(grad_acc, vtype), _warp.arr(grad, vtype)],
                         device=_warp.device_of(verts), stream=_warp.stream_of(verts))
        return grad, None


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor, eps: float = 1e-12, backend: str = "torch") -> torch.Tensor:
    """Area-weighted unit vertex normals ``[..., V, 3]`` of ``verts [..., V, 3]``, ``faces [F, 3]``
    (0 for a vertex without faces).

    ``backend="warp"``: the per-face sums are Warp kernels (forward and its adjoint; forward ~5x,
    backward ~2x faster than torch's ``index_add`` on the CPU, normalisation included), for
    float32/float64 on cpu/cuda: what the reconstruction's renders use. ``"torch"`` (the default,
    and any other dtype or device): :func:`vertex_normals_ref`, bit-stable for data generation and
    export. The two agree to float rounding (the sums run in another order).
    """
    if backend not in ("warp", "torch"):
        raise ValueError(f"vertex_normals(): backend must be 'warp' or 'torch', got {backend!r}")
    if verts.ndim < 2 or verts.shape[-1] != 3 or faces.ndim != 2 or faces.shape[-1] != 3:
        raise ValueError(f"vertex_normals(): verts must be [..., V, 3] and faces [F, 3], got {tuple(verts.shape)} and {tuple(faces.shape)}")
    if backend == "torch" or verts.dtype not in (torch.float32, torch.float64) or verts.device.type not in ("cpu", "cuda"):
        return vertex_normals_ref(verts, faces, eps)
    if faces.is_floating_point():
        raise ValueError(f"vertex_normals(): faces must be an integer tensor, got {faces.dtype}")
    lo, hi = _faces_range(faces)
    if lo < 0 or hi >= verts.shape[-2]:
        raise IndexError(f"vertex_normals(): face indices must be in [0, {verts.shape[-2] - 1}], got values in [{lo}, {hi}]")
    f32 = faces if faces.dtype == torch.int32 and faces.is_contiguous() else faces.to(torch.int32).contiguous()
    acc = _FaceNormalAccFn.apply(verts.reshape(-1, verts.shape[-2], 3), f32.to(verts.device)).reshape(verts.shape)
    return acc / acc.norm(dim=-1, keepdim=True).clamp_min(eps)


def sample_texture(texture: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear lookup of ``texture [Ht, Wt, C]`` (or ``[B, Ht, Wt, C]``) at ``uv [B, H, W, 2]``.

    ``uv`` in ``[0, 1]`` with ``v = 0`` at the bottom row of the texture image (the OBJ/glTF-from-OBJ
    convention Anny's UVs follow); wraps nothing, clamps at the border.
    """
    if texture.ndim == 3:
        texture = texture[None].expand(uv.shape[0], -1, -1, -1)
    grid = torch.stack([uv[..., 0] * 2.0 - 1.0, (1.0 - uv[..., 1]) * 2.0 - 1.0], dim=-1)
    out = F.grid_sample(
        texture.permute(0, 3, 1, 2), grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return out.permute(0, 2, 3, 1)


def lambert_shading(
    normals: torch.Tensor,
    light_dirs: torch.Tensor,
    light_colors: torch.Tensor,
    ambient: float,
) -> torch.Tensor:
    """Lambertian irradiance ``[..., 3]`` for unit ``normals [..., 3]`` under directional lights.

    ``light_dirs [L, 3]`` point from the surface towards the lights (world frame), ``light_colors
    [L, 3]``; ``ambient`` is added to every channel.
    """
    d = light_dirs / light_dirs.norm(dim=-1, keepdim=True)
    cos = (normals[..., None, :] * d).sum(-1).clamp_min(0.0)  # [..., L]
    return ambient + cos @ light_colors


@dataclass
class RenderOutput:
    """Images of one render call (``B`` views, ``H × W`` pixels).

    rgb: ``[B, H, W, 3]`` composited over the background; mask: ``[B, H, W, 1]`` coverage
    (antialiased when requested); depth: ``[B, H, W, 1]`` camera-space z in metres (0 on the
    background); normal: ``[B, H, W, 3]`` unit world normals (0 on the background);
    rast: the rasterizer output ``[B, H, W, 4]``.
    """

    rgb: torch.Tensor
    mask: torch.Tensor
    depth: torch.Tensor
    normal: torch.Tensor
    rast: torch.Tensor


def render_mesh(
    verts: torch.Tensor,
    faces: torch.Tensor,
    cameras: Cameras,
    *,
    vertex_colors: Optional[torch.Tensor] = None,
    uv: Optional[torch.Tensor] = None,
    face_uv: Optional[torch.Tensor] = None,
    texture: Optional[torch.Tensor] = None,
    color_fn: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
    canonical: Optional[torch.Tensor] = None,
    background=(1.0, 1.0, 1.0),
    antialias_edges: bool = True,
    lights: Optional[tuple[torch.Tensor, torch.Tensor, float]] = None,
    mesh_index: Optional[torch.Tensor] = None,
    normals: Optional[torch.Tensor] = None,
    normals_backend: str = "torch",
) -> RenderOutput:
    """Render ``verts`` (world coordinates, ``[V, 3]`` or one mesh per view ``[B, V, 3]``).

    Colour comes from ``vertex_colors [V|B,V, 3]``; or from ``texture [Ht, Wt, 3]`` through
    ``uv [T, 2]`` and ``face_uv [F, 3]``; or from a colour field ``color_fn(points [N, 3]) -> [N, 3]``
    queried at each covered pixel's point of ``canonical [V, 3]`` (the mesh in its canonical space,
    interpolated with the posed mesh's barycentrics: the texture-field lookup of paper Eq. 9);
    with none of them, a flat grey. ``lights = (dirs [L,3], colors [L,3], ambient)`` multiplies the
    colour by Lambertian irradiance (world normals). ``mesh_index [B]`` (long): view ``b`` shows the
    posed mesh ``verts[mesh_index[b]]`` of ``verts [U, V, 3]`` (views sharing a pose share one mesh, so
    its normals are computed once). ``normals``: the unit vertex normals of ``verts`` (its shape),
    when the caller has them already (e.g. from an earlier call with the same posed mesh);
    ``normals_backend``: the ``backend`` of :func:`vertex_normals` that computes them otherwise.
    """
    B = len(cameras)
    faces_i32 = faces.to(device=verts.device, dtype=torch.int32).contiguous()
    vn = None
    if mesh_index is not None:
        if verts.ndim != 3 or mesh_index.ndim != 1 or mesh_index.shape[0] != B:
            raise ValueError(f"render_mesh(): with mesh_index [B={B}], verts must be [U, V, 3], got verts {tuple(verts.shape)}, "
                             f"mesh_index {tuple(mesh_index.shape)}")
        mesh_index = mesh_index.to(device=verts.device, dtype=torch.long)
        vn = (vertex_normals(verts, faces_i32, backend=normals_backend) if normals is None else normals).index_select(0, mesh_index)
        verts = verts.index_select(0, mesh_index)
    elif normals is not None:
        vn = normals[None].expand(B, -1, -1) if normals.ndim == 2 else normals
    if verts.ndim == 2:
        verts = verts[None].expand(B, -1, -1)
    if verts.ndim != 3 or verts.shape[0] != B or verts.shape[-1] != 3:
        raise ValueError(f"render_mesh(): verts must be [V, 3] or [{B}, V, 3], got {tuple(verts.shape)}")
    pos_clip = cameras.project(verts).contiguous()
    rast = rasterize(pos_clip, faces_i32, cameras.resolution)
    covered = (rast[..., 3:4] > 0).to(verts.dtype)
    if texture is not None and (uv is None or face_uv is None):
        raise ValueError("render_mesh(): a texture needs uv [T, 2] and face_uv [F, 3]")
    if texture is None and color_fn is not None and canonical is None:
        raise ValueError("render_mesh(): color_fn needs canonical [V, 3] points to query it at")

    # every per-vertex attribute on the mesh's own faces in one interpolate call (channels are
    # interpolated independently, so this equals one call per attribute): canonical points or
    # vertex colours, normals, camera depth
    if vn is None:
        vn = vertex_normals(verts, faces_i32, backend=normals_backend)
    # camera-space depth = clip w (the projection's last row is (0, 0, 1, 0)): no second transform
    cam_z = pos_clip[..., 3:4]
    attrs = [vn, cam_z]
    if texture is None and color_fn is not None:
        attrs.insert(0, canonical.to(verts.dtype)[None].expand(B, -1, -1) if canonical.ndim == 2 else canonical.to(verts.dtype))
    elif texture is None and vertex_colors is not None:
        vc = vertex_colors.to(verts.dtype)
        attrs.insert(0, vc[None].expand(B, -1, -1) if vc.ndim == 2 else vc)
    widths = [a.shape[-1] for a in attrs]
    interp = interpolate(torch.cat(attrs, dim=-1).contiguous(), rast, faces_i32).split(widths, dim=-1)
    normal, depth = interp[-2], interp[-1]

    if texture is not None:
        uv_img = interpolate(uv.to(verts.dtype).contiguous(), rast, face_uv.to(torch.int32).contiguous())
        color = sample_texture(texture.to(verts.dtype), uv_img)
    elif color_fn is not None:
        points = interp[0]
        # the covered pixels by index (gather / scatter: cheaper than boolean-mask indexing)
        hit = (rast[..., 3] > 0).reshape(-1).nonzero().squeeze(1)
        color = torch.zeros(B * rast.shape[1] * rast.shape[2], 3, dtype=verts.dtype, device=verts.device)
        if hit.numel():
            color = color.index_copy(0, hit, color_fn(points.reshape(-1, points.shape[-1]).index_select(0, hit)).to(verts.dtype))
        color = color.reshape(*rast.shape[:3], 3)
    elif vertex_colors is not None:
        color = interp[0]
    else:
        color = torch.full((*rast.shape[:3], 3), 0.7, dtype=verts.dtype, device=verts.device)

    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-12) * covered
    if lights is not None:
        dirs, cols, amb = lights
        color = color * lambert_shading(normal, dirs.to(verts), cols.to(verts), amb)
    depth = depth * covered

    bg = torch.as_tensor(background, dtype=verts.dtype, device=verts.device)
    rgb = color * covered + bg * (1.0 - covered)
    mask = covered
    if antialias_edges:
        # colour and coverage in one pass (antialias treats channels independently)
        C = rgb.shape[-1]
        aa = antialias(torch.cat([rgb, mask], dim=-1), rast, pos_clip, faces_i32)
        rgb, mask = aa[..., :C], aa[..., C:]
    return RenderOutput(rgb=rgb, mask=mask, depth=depth, normal=normal, rast=rast)
