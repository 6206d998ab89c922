"""Render a driven avatar to frames, MP4 videos (imageio-ffmpeg), turntables and contact sheets.

Frames are rendered with :func:`havefun.render.render_mesh` (the project's rasterizer) with fixed
world lights and a white background; colours come from the avatar's UV texture, or from its colour
field evaluated once at the canonical vertices (per-vertex colours, interpolated).

Cameras follow docs/conventions.md (OpenCV). A camera is fitted once to the whole motion (every
frame in view), either fixed (``orbit_deg=0``) or orbiting about +Y.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
import torch

from havefun.motion.drive import DrivableMesh
from havefun.motion.motion import Motion
from havefun.plots import contact_sheet
from havefun.io import atomic_path
from havefun.render import Cameras, intrinsics_from_fov, look_at, render_mesh, spherical_to_cartesian

__all__ = [
    "fit_cameras",
    "render_frames",
    "render_motion",
    "write_video",
    "render_motion_video",
    "render_turntable",
    "contact_sheet",
    "DEFAULT_LIGHTS",
]

#: world-fixed directional lights (directions towards the lights, colours) and the ambient term
DEFAULT_LIGHTS = (
    torch.tensor([[0.4, 0.7, 1.0], [-0.6, 0.3, -0.8], [0.0, -1.0, 0.3]]),
    torch.tensor([[0.55, 0.55, 0.53], [0.25, 0.26, 0.28], [0.08, 0.08, 0.08]]),
    0.45,
)


def fit_cameras(
    points: torch.Tensor,
    azimuth_deg: Union[float, Sequence[float], torch.Tensor],
    *,
    polar_deg: float = 85.0,
    fov_y_deg: float = 30.0,
    width: int = 512,
    height: int = 512,
    margin: float = 1.1,
):
    """Cameras looking at the centre of ``points [N, 3]`` from each azimuth, at the smallest
    distance (shared by all) that keeps every point inside the image with ``margin``.

    Azimuth 0 looks at the front of a canonical body (+Z), polar is measured from +Y (90 = the
    horizon). Returns :class:`havefun.render.Cameras` with one camera per azimuth.
    """
    pts = points.detach().reshape(-1, 3).float().cpu()
    if pts.shape[0] == 0 or not bool(torch.isfinite(pts).all()):
        raise ValueError(f"fit_cameras(): points must be a non-empty finite [N, 3] tensor, got {tuple(points.shape)}")
    lo, hi = pts.min(0).values, pts.max(0).values
    target = (lo + hi) / 2
    azim = torch.as_tensor(azimuth_deg, dtype=torch.float32).reshape(-1)
    dirs = spherical_to_cartesian(torch.full_like(azim, polar_deg), azim, torch.ones_like(azim))  # [B, 3] target -> eye
    tan_y = math.tan(math.radians(fov_y_deg) / 2) / margin
    tan_x = tan_y * width / height
    rel = pts - target
    dist = 0.0
    for d in dirs:
        f = -d  # forward
        r = torch.cross(f, torch.tensor([0.0, 1.0, 0.0]), dim=0)
        r = r / r.norm().clamp_min(1e-9)
        u = torch.cross(r, f, dim=0)
        x, y, z = rel @ r, rel @ u, rel @ f
        need = torch.maximum(x.abs() / tan_x, y.abs() / tan_y) - z
        dist = max(dist, float(need.max()))
    dist = max(dist, 1e-3 + float((rel.norm(dim=1)).max()))
    eye = target + dirs * dist
    K = intrinsics_from_fov(fov_y_deg, width, height)
    w2c = look_at(eye, target.expand_as(eye))
    return Cameras(K=K.expand(len(eye), 3, 3).clone(), w2c=w2c, width=width, height=height, near=0.01, far=dist * 4 + 10)


def render_frames(
    mesh: DrivableMesh,
    verts_tv3: torch.Tensor,
    cameras,
    *,
    lights=DEFAULT_LIGHTS,
    background=(1.0, 1.0, 1.0),
    batch_size: int = 4,
    supersample: int = 1,
) -> np.ndarray:
    """Render posed vertices ``[T, V, 3]`` with one camera per frame (or one camera for all).

    Returns uint8 ``[T, H, W, 3]`` images.
    """
    if verts_tv3.ndim != 3 or verts_tv3.shape[1:] != mesh.verts.shape:
        raise ValueError(f"render_frames(): verts must be [T, V={mesh.num_verts}, 3], got {tuple(verts_tv3.shape)}")
    T = verts_tv3.shape[0]
    if len(cameras) not in (1, T):
        raise ValueError(f"render_frames(): need 1 or T={T} cameras, got {len(cameras)}")
    colors = mesh.render_kwargs()
    if supersample > 1:
        cameras = cameras.resize(cameras.width * supersample, cameras.height * supersample)
    out = []
    with torch.no_grad():
        for s in range(0, T, batch_size):
            e = min(s + batch_size, T)
            cams = cameras[s:e] if len(cameras) == T else type(cameras).cat([cameras] * (e - s))
            r = render_mesh(verts_tv3[s:e].to(mesh.verts.device), mesh.faces, cams.to(mesh.verts.device), lights=lights, background=background, **colors)
            rgb = r.rgb.clamp(0, 1)
            if supersample > 1:
                rgb = torch.nn.functional.avg_pool2d(rgb.permute(0, 3, 1, 2), supersample).permute(0, 2, 3, 1)
            out.append((rgb.cpu().numpy() * 255).round().astype(np.uint8))
    return np.concatenate(out, 0)


def render_motion(
    mesh: DrivableMesh,
    motion: Motion,
    *,
    resolution: int = 512,
    azimuth_deg: float = 0.0,
    orbit_deg: float = 0.0,
    polar_deg: float = 85.0,
    fov_y_deg: float = 30.0,
    verts_tv3: Optional[torch.Tensor] = None,
    **kw,
) -> np.ndarray:
    """Drive ``mesh`` with ``motion`` and render every frame: uint8 ``[T, H, W, 3]``.

    The camera is fitted to the whole motion; with ``orbit_deg`` it turns that many degrees about
    +Y over the clip (starting at ``azimuth_deg``).
    """
    if verts_tv3 is None:
        verts_tv3 = mesh.drive(motion)
    T = verts_tv3.shape[0]
    azim = azimuth_deg + torch.arange(T, dtype=torch.float32) * (orbit_deg / max(T, 1))
    step = max(1, verts_tv3.shape[1] // 4000)
    cams = fit_cameras(verts_tv3[:, ::step], azim if orbit_deg else [azimuth_deg], polar_deg=polar_deg,
                       fov_y_deg=fov_y_deg, width=resolution, height=resolution)
    return render_frames(mesh, verts_tv3, cams, **kw)


def write_video(frames: np.ndarray, path, fps: float, quality: int = 8) -> Path:
    """Write uint8 ``[T, H, W, 3]`` frames as an H.264 MP4 (imageio-ffmpeg), atomically.

    H and W should be multiples of 16 (the encoder's macroblock; others are padded by ffmpeg).
    """
    import imageio.v2 as imageio

    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"write_video(): frames must be uint8 [T, H, W, 3], got {frames.dtype} {frames.shape}")
    path = Path(path)
    with atomic_path(path) as tmp:
        try:
            writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=float(fps), codec="libx264", quality=quality,
                                        pixelformat="yuv420p", macro_block_size=16, ffmpeg_log_level="error")
        except (ImportError, ValueError, RuntimeError) as e:  # pragma: no cover - depends on the install
            raise RuntimeError(f"write_video(): cannot open an FFMPEG writer ({e}); install imageio-ffmpeg (pip install imageio-ffmpeg)") from e
        with writer:
            for f in frames:
                writer.append_data(f)
        _check_video(tmp, len(frames))
    return path


def _check_video(path: Path, num_frames: int) -> None:
    """Raise ``OSError`` unless ``path`` holds ``num_frames`` frames.

    imageio-ffmpeg does not look at ffmpeg's exit status: on a full disk ffmpeg prints "No space left
    on device", writes an empty or truncated file and the writer returns as if all went well. The
    frames are counted by ffmpeg without decoding (``-c copy``, ~50 ms); the atomic writer then keeps
    the earlier video and reports ``cannot write PATH: CAUSE`` (the file system's state: full, read-only).
    """
    import errno
    import os
    import stat

    import imageio_ffmpeg

    try:
        st = os.stat(path)
        got = imageio_ffmpeg.count_frames_and_secs(str(path))[0] if stat.S_ISREG(st.st_mode) and st.st_size > 0 else 0
    except (OSError, RuntimeError):  # RuntimeError: ffmpeg could not read it
        got = 0
    if got != num_frames:
        raise OSError(errno.EIO, f"ffmpeg wrote {got} of {num_frames} frames (its messages above say why)")


def render_motion_video(mesh: DrivableMesh, motion: Motion, path, *, fps: Optional[float] = None, **kw) -> Path:
    """Drive, render and write ``motion`` as an MP4 at ``path`` (``fps`` defaults to the motion's).

    Keyword arguments go to :func:`render_motion` (resolution, azimuth_deg, orbit_deg, ...).
    """
    frames = render_motion(mesh, motion, **kw)
    return write_video(frames, path, fps or motion.fps)


def render_turntable(
    mesh: DrivableMesh,
    path=None,
    *,
    num_frames: int = 72,
    fps: float = 24.0,
    resolution: int = 512,
    polar_deg: float = 80.0,
    fov_y_deg: float = 30.0,
    **kw,
) -> np.ndarray:
    """A 360° orbit of the canonical avatar (``num_frames`` views, azimuth 0 = the front).

    Writes an MP4 when ``path`` is given; returns the uint8 ``[num_frames, H, W, 3]`` frames.
    """
    azim = torch.arange(num_frames, dtype=torch.float32) * (360.0 / num_frames)
    cams = fit_cameras(mesh.verts, azim, polar_deg=polar_deg, fov_y_deg=fov_y_deg, width=resolution, height=resolution)
    frames = render_frames(mesh, mesh.verts[None].expand(num_frames, -1, -1), cams, **kw)
    if path is not None:
        write_video(frames, path, fps)
    return frames
