"""Inputs the rasterizer tests (test_rasterize, test_antialias, test_interpolate) share."""

from __future__ import annotations

import torch


def clip_from_pixels(pix_nx2, H: int, W: int, z_ndc=0.0, w=1.0) -> torch.Tensor:
    """Clip-space points ``[N, 4]`` whose pixel coordinates (x right, y = row down) are ``pix``."""
    pix = torch.as_tensor(pix_nx2, dtype=torch.float64)
    n = pix.shape[0]
    z = torch.as_tensor(z_ndc, dtype=torch.float64).expand(n)
    w = torch.as_tensor(w, dtype=torch.float64).expand(n)
    x_ndc = 2.0 * pix[:, 0] / W - 1.0
    y_ndc = 2.0 * pix[:, 1] / H - 1.0
    return torch.stack([x_ndc * w, y_ndc * w, z * w, w], -1).float()


def random_scene(B=2, V=24, F=10, seed=0, spread=1.2):
    """``(pos [B, V, 4] clip space, tri [F, 3] int32, generator)``: random triangles, x and y within
    ``±spread`` in NDC, w in [1, 2), z in [-0.9, 0.9]; the generator goes on for the test's own draws."""
    g = torch.Generator().manual_seed(seed)
    xy = (torch.rand(B, V, 2, generator=g) * 2 - 1) * spread
    w = torch.rand(B, V, 1, generator=g) + 1.0
    z = torch.rand(B, V, 1, generator=g) * 1.8 - 0.9
    pos = torch.cat([xy * w, z * w, w], -1)
    tri = torch.stack([torch.randperm(V, generator=g)[:3] for _ in range(F)]).int()
    return pos, tri, g
