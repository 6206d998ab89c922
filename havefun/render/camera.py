"""Pinhole cameras in the OpenCV convention, and the view sets of the benchmarks.

Conventions (docs/conventions.md): camera frame +X right, +Y down, +Z forward; extrinsics are
world-to-camera 4×4 matrices; intrinsics are in pixels with the top-left pixel's centre at
(0.5, 0.5). :meth:`Cameras.project` gives the clip-space positions that
:func:`havefun.render.rasterize` takes, with image rows following NDC y downwards, so a point at
pixel ``(u, v)`` lands at ``x_ndc = 2u/W - 1, y_ndc = 2v/H - 1`` and renders come out upright.

Spherical viewpoints (used by the view layouts and by the Zero123 relative-view condition):
``polar`` is the angle from the world +Y axis (90° = the horizon), ``azimuth`` turns about +Y
from the +Z axis (the front of a canonical body) towards +X, both in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import torch

__all__ = [
    "Cameras",
    "intrinsics_from_fov",
    "look_at",
    "spherical_to_cartesian",
    "cameras_from_spherical",
    "orbit_cameras",
    "sphere_cameras",
    "fibonacci_sphere",
]


def _as_batch(x, n: int, dim: int, name: str, dtype=torch.float32, device=None) -> torch.Tensor:
    t = torch.as_tensor(x, dtype=dtype, device=device)
    if t.ndim == 1:
        t = t.expand(n, dim) if t.shape[0] == dim else t
    if t.ndim != 2 or t.shape[-1] != dim:
        raise ValueError(f"{name} must have shape [{dim}] or [B, {dim}], got {tuple(t.shape)}")
    return t


def intrinsics_from_fov(fov_y_deg: float, width: int, height: int) -> torch.Tensor:
    """Intrinsics ``K [3, 3]`` (pixels) of a centred pinhole with vertical field of view ``fov_y_deg``.

    Square pixels (``fx = fy``), principal point at the image centre.
    """
    if not (0.0 < fov_y_deg < 180.0):
        raise ValueError(f"intrinsics_from_fov(): fov_y_deg must be in (0, 180), got {fov_y_deg}")
    if width <= 0 or height <= 0:
        raise ValueError(f"intrinsics_from_fov(): width and height must be positive, got {width}x{height}")
    f = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2.0)
    return torch.tensor([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> torch.Tensor:
    """World-to-camera matrices ``[B, 4, 4]`` of cameras at ``eye`` looking at ``target``.

    OpenCV frame: the camera +Z points from ``eye`` to ``target``, +Y points along ``-up`` projected
    on the image plane (so world up is image up). ``eye``/``target``/``up``: ``[3]`` or ``[B, 3]``.
    """
    eye = torch.as_tensor(eye, dtype=torch.float32)
    eye = eye[None] if eye.ndim == 1 else eye
    n = eye.shape[0]
    target = _as_batch(target, n, 3, "look_at(): target", device=eye.device)
    up = _as_batch(up, n, 3, "look_at(): up", device=eye.device)
    eye = _as_batch(eye, n, 3, "look_at(): eye")
    forward = target - eye
    norm = forward.norm(dim=-1, keepdim=True)
    if (norm < 1e-9).any():
        raise ValueError("look_at(): eye and target coincide")
    z = forward / norm
    x = torch.cross(-up, z, dim=-1)  # right = down × forward (x = y × z)
    xn = x.norm(dim=-1, keepdim=True)
    # Looking straight along the up axis: pick any perpendicular right vector.
    degenerate = (xn < 1e-6).squeeze(-1)
    if degenerate.any():
        alt = torch.tensor([0.0, 0.0, 1.0], device=eye.device).expand_as(z)
        x = torch.where(degenerate[:, None], torch.cross(alt, z, dim=-1), x)
        xn = x.norm(dim=-1, keepdim=True)
    x = x / xn
    y = torch.cross(z, x, dim=-1)
    R = torch.stack([x, y, z], dim=1)  # rows are camera axes in world coordinates
    t = -(R @ eye[..., None])[..., 0]
    w2c = torch.eye(4).repeat(n, 1, 1).to(eye.device)
    w2c[:, :3, :3] = R
    w2c[:, :3, 3] = t
    return w2c


def spherical_to_cartesian(polar_deg, azimuth_deg, radius) -> torch.Tensor:
    """Points ``[..., 3]`` at ``(polar, azimuth, radius)`` (degrees, see module docstring)."""
    polar = torch.deg2rad(torch.as_tensor(polar_deg, dtype=torch.float32))
    azim = torch.deg2rad(torch.as_tensor(azimuth_deg, dtype=torch.float32))
    radius = torch.as_tensor(radius, dtype=torch.float32)
    s = torch.sin(polar)
    return torch.stack(
        torch.broadcast_tensors(radius * s * torch.sin(azim), radius * torch.cos(polar), radius * s * torch.cos(azim)),
        dim=-1,
    )


@dataclass
class Cameras:
    """A batch of ``B`` pinhole cameras sharing one image size.

    Attributes:
        K: float32 ``[B, 3, 3]`` intrinsics in pixels.
        w2c: float32 ``[B, 4, 4]`` world-to-camera extrinsics (OpenCV frame).
        width, height: image size in pixels.
        near, far: clip planes in metres (depth range of the rasterizer's z/w).
    """

    K: torch.Tensor
    w2c: torch.Tensor
    width: int
    height: int
    near: float = 0.05
    far: float = 100.0

    def __post_init__(self) -> None:
        if self.K.ndim == 2:
            self.K = self.K[None]
        if self.w2c.ndim == 2:
            self.w2c = self.w2c[None]
        if self.K.shape[-2:] != (3, 3) or self.w2c.shape[-2:] != (4, 4):
            raise ValueError(
                f"Cameras: K must be [B, 3, 3] and w2c [B, 4, 4], got {tuple(self.K.shape)} and {tuple(self.w2c.shape)}"
            )
        if self.K.shape[0] != self.w2c.shape[0]:
            if self.K.shape[0] == 1:
                self.K = self.K.expand(self.w2c.shape[0], 3, 3)
            else:
                raise ValueError(
                    f"Cameras: K and w2c batch sizes differ ({self.K.shape[0]} vs {self.w2c.shape[0]})"
                )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"Cameras: image size must be positive, got {self.width}x{self.height}")
        if not (0.0 < self.near < self.far):
            raise ValueError(f"Cameras: need 0 < near < far, got near={self.near}, far={self.far}")
        if not (torch.isfinite(self.K).all() and torch.isfinite(self.w2c).all()):
            raise ValueError("Cameras: K and w2c must be finite")
        self.K = self.K.float()
        self.w2c = self.w2c.float().to(self.K.device)
        self.width, self.height = int(self.width), int(self.height)

    # ----------------------------------------------------------------------------- batch utils
    def __len__(self) -> int:
        return self.w2c.shape[0]

    def __getitem__(self, idx) -> "Cameras":
        if isinstance(idx, int):
            idx = slice(idx, idx + 1) if idx != -1 else slice(-1, None)
        return replace(self, K=self.K[idx], w2c=self.w2c[idx])

    @property
    def device(self) -> torch.device:
        return self.w2c.device

    @property
    def resolution(self) -> tuple[int, int]:
        """``(H, W)`` as the rasterizer takes it."""
        return (self.height, self.width)

    def to(self, device) -> "Cameras":
        return replace(self, K=self.K.to(device), w2c=self.w2c.to(device))

    @staticmethod
    def cat(cams: Sequence["Cameras"]) -> "Cameras":
        if not cams:
            raise ValueError("Cameras.cat(): empty sequence")
        c0 = cams[0]
        for c in cams[1:]:
            if (c.width, c.height, c.near, c.far) != (c0.width, c0.height, c0.near, c0.far):
                raise ValueError("Cameras.cat(): cameras must share image size and clip planes")
        return replace(c0, K=torch.cat([c.K for c in cams]), w2c=torch.cat([c.w2c for c in cams]))

    @property
    def centers(self) -> torch.Tensor:
        """Camera centres in world coordinates ``[B, 3]``."""
        R = self.w2c[:, :3, :3]
        t = self.w2c[:, :3, 3]
        return -(R.transpose(1, 2) @ t[..., None])[..., 0]

    @property
    def c2w(self) -> torch.Tensor:
        return torch.linalg.inv(self.w2c)

    # ----------------------------------------------------------------------------- projection
    def projection(self) -> torch.Tensor:
        """Camera-to-clip matrices ``[B, 4, 4]`` (see docs/conventions.md)."""
        B = len(self)
        fx, fy = self.K[:, 0, 0], self.K[:, 1, 1]
        cx, cy = self.K[:, 0, 2], self.K[:, 1, 2]
        skew = self.K[:, 0, 1]
        n, f = self.near, self.far
        P = torch.zeros(B, 4, 4, device=self.device)
        P[:, 0, 0] = 2.0 * fx / self.width
        P[:, 0, 1] = 2.0 * skew / self.width
        P[:, 0, 2] = 2.0 * cx / self.width - 1.0
        P[:, 1, 1] = 2.0 * fy / self.height
        P[:, 1, 2] = 2.0 * cy / self.height - 1.0
        P[:, 2, 2] = (f + n) / (f - n)
        P[:, 2, 3] = -2.0 * f * n / (f - n)
        P[:, 3, 2] = 1.0
        return P

    def full_matrix(self) -> torch.Tensor:
        """World-to-clip matrices ``[B, 4, 4]``."""
        return self.projection() @ self.w2c

    def world_to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """``points [N, 3]`` or ``[B, N, 3]`` to camera coordinates ``[B, N, 3]``."""
        points = self._check_points(points, "world_to_camera")
        R = self.w2c[:, None, :3, :3]
        return (R @ points[..., None])[..., 0] + self.w2c[:, None, :3, 3]

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Clip-space positions ``[B, N, 4]`` of world points ``[N, 3]`` or ``[B, N, 3]``.

        Differentiable w.r.t. the points (and the camera tensors).
        """
        points = self._check_points(points, "project")
        homo = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
        return homo @ self.full_matrix().transpose(1, 2)

    def project_pixels(self, points: torch.Tensor) -> torch.Tensor:
        """Pixel coordinates ``(u, v)`` ``[B, N, 2]`` and nothing else (no clipping)."""
        cam = self.world_to_camera(points)
        uv = cam @ self.K.transpose(1, 2)
        return uv[..., :2] / uv[..., 2:3].clamp_min(1e-9)

    def _check_points(self, points: torch.Tensor, fn: str) -> torch.Tensor:
        if points.ndim == 2:
            points = points[None].expand(len(self), -1, -1)
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"Cameras.{fn}(): points must be [N, 3] or [B, N, 3], got {tuple(points.shape)}")
        if points.shape[0] != len(self):
            raise ValueError(
                f"Cameras.{fn}(): points batch {points.shape[0]} does not match the {len(self)} cameras"
            )
        return points.to(self.w2c.dtype)

    # ----------------------------------------------------------------------------- image ops
    def crop(self, x0, y0, w: int, h: int, out_w: int | None = None, out_h: int | None = None) -> "Cameras":
        """Cameras of the crop ``[x0, x0+w) × [y0, y0+h)`` (pixels, per camera or shared), resized to
        ``out_w × out_h`` (default: the crop size). The extrinsics are unchanged."""
        out_w = int(out_w or w)
        out_h = int(out_h or h)
        x0 = torch.as_tensor(x0, dtype=torch.float32, device=self.device).expand(len(self))
        y0 = torch.as_tensor(y0, dtype=torch.float32, device=self.device).expand(len(self))
        sx, sy = out_w / float(w), out_h / float(h)
        K = self.K.clone()
        K[:, 0, 0] *= sx
        K[:, 0, 1] *= sx
        K[:, 0, 2] = (K[:, 0, 2] - x0) * sx
        K[:, 1, 1] *= sy
        K[:, 1, 2] = (K[:, 1, 2] - y0) * sy
        return replace(self, K=K, width=out_w, height=out_h)

    def resize(self, out_w: int, out_h: int) -> "Cameras":
        """Cameras of the same view at another image size."""
        return self.crop(0.0, 0.0, self.width, self.height, out_w, out_h)


def cameras_from_spherical(
    polar_deg,
    azimuth_deg,
    radius,
    *,
    target=(0.0, 0.0, 0.0),
    fov_y_deg: float = 30.0,
    width: int = 512,
    height: int = 512,
    near: float = 0.05,
    far: float = 100.0,
) -> Cameras:
    """Cameras at spherical positions around ``target`` (degrees; see module docstring)."""
    polar = torch.as_tensor(polar_deg, dtype=torch.float32).reshape(-1)
    azim = torch.as_tensor(azimuth_deg, dtype=torch.float32).reshape(-1)
    radius = torch.as_tensor(radius, dtype=torch.float32).reshape(-1)
    polar, azim, radius = torch.broadcast_tensors(polar, azim, radius)
    target = torch.as_tensor(target, dtype=torch.float32)
    eye = spherical_to_cartesian(polar, azim, radius) + target
    K = intrinsics_from_fov(fov_y_deg, width, height)
    w2c = look_at(eye, target.expand_as(eye))
    return Cameras(K=K.expand(len(eye), 3, 3).clone(), w2c=w2c, width=width, height=height, near=near, far=far)


def orbit_cameras(n: int, radius: float, *, polar_deg: float = 90.0, start_azimuth_deg: float = 0.0, **kw) -> Cameras:
    """``n`` cameras evenly spaced in azimuth on a circle of constant polar angle (a turntable)."""
    if n <= 0:
        raise ValueError(f"orbit_cameras(): n must be positive, got {n}")
    azim = start_azimuth_deg + torch.arange(n, dtype=torch.float32) * (360.0 / n)
    return cameras_from_spherical(torch.full((n,), float(polar_deg)), azim, radius, **kw)


def fibonacci_sphere(n: int, polar_range_deg: tuple[float, float] = (0.0, 180.0)) -> tuple[torch.Tensor, torch.Tensor]:
    """``(polar_deg [n], azimuth_deg [n])`` of ``n`` near-uniform directions (golden-angle spiral).

    Directions are uniform in solid angle within the polar band ``polar_range_deg`` (cos-spaced),
    the first one nearest the top; azimuth 0 (the front) is always among them for even coverage
    from the front.
    """
    if n <= 0:
        raise ValueError(f"fibonacci_sphere(): n must be positive, got {n}")
    lo, hi = polar_range_deg
    if not (0.0 <= lo < hi <= 180.0):
        raise ValueError(f"fibonacci_sphere(): need 0 <= lo < hi <= 180, got {polar_range_deg}")
    c_hi, c_lo = math.cos(math.radians(lo)), math.cos(math.radians(hi))
    i = torch.arange(n, dtype=torch.float64)
    cos_p = c_hi - (i + 0.5) / n * (c_hi - c_lo)
    polar = torch.rad2deg(torch.arccos(cos_p))
    golden = math.pi * (3.0 - math.sqrt(5.0))
    azim = torch.rad2deg(torch.remainder(i * golden, 2 * math.pi))
    azim = torch.where(azim > 180.0, azim - 360.0, azim)
    return polar.float(), azim.float()


def sphere_cameras(n: int = 24, radius: float = 3.2, *, polar_range_deg=(30.0, 150.0), **kw) -> Cameras:
    """``n`` sphere-distributed cameras looking at ``target`` (the evaluation views: 24 by default).

    The default band of polar angles 30°–150° keeps views from straight above/below out, as a
    camera rig around a standing person would; pass ``(0, 180)`` for the full sphere.
    """
    polar, azim = fibonacci_sphere(n, polar_range_deg)
    return cameras_from_spherical(polar, azim, radius, **kw)
