"""Tests of ``havefun.render.interpolate``: Warp vs torch twin, exact values and gradients
(attr exactly, rast (u, v) against the twin and finite differences), shared / batched attributes,
validation."""

from __future__ import annotations

import pytest
import torch

from havefun.render.rasterize import interpolate, rasterize

from .scenes import random_scene

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _explicit(attr, rast, tri):
    """Loop-free but independent formula: per-pixel weights scattered into a [B, H, W, V] matrix."""
    B, H, W, _ = rast.shape
    V = attr.shape[-2]
    fid = rast[..., 3].long() - 1
    cov = fid >= 0
    idx = tri.long()[fid.clamp(min=0)]  # [B, H, W, 3]
    u, v = rast[..., 0], rast[..., 1]
    lam = torch.stack([u, v, 1 - u - v], -1) * cov[..., None]
    wts = torch.zeros(B, H, W, V, dtype=attr.dtype, device=attr.device)
    wts.scatter_add_(-1, idx, lam.to(attr.dtype))
    a = attr if attr.ndim == 3 else attr[None].expand(B, -1, -1)
    return torch.einsum("bhwv,bvc->bhwc", wts, a)


@pytest.mark.parametrize("device", DEVICES)
class TestInterpolate:
    @pytest.mark.parametrize("batched", [False, True])
    def test_forward_matches_twin_and_formula(self, device, batched):
        pos, tri, g = random_scene()
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        attr = torch.rand((2, 24, 5) if batched else (24, 5), generator=g).to(device)
        out = interpolate(attr, rast, tri)
        assert out.shape == (2, 24, 32, 5) and out.dtype == torch.float32
        torch.testing.assert_close(out, interpolate(attr, rast, tri, backend="torch"), atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(out, _explicit(attr, rast, tri), atol=1e-5, rtol=1e-5)
        assert torch.all(out[rast[..., 3] == 0] == 0)

    def test_constant_attribute(self, device):
        pos, tri, _ = random_scene(seed=1)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        out = interpolate(torch.full((24, 2), 3.5, device=device), rast, tri)
        cov = rast[..., 3] > 0
        torch.testing.assert_close(out[cov], torch.full_like(out[cov], 3.5))

    def test_other_index_buffer(self, device):
        # interpolate may use another topology (e.g. UV faces) with the same triangle ids
        pos, tri, g = random_scene(seed=2)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        uv_tri = torch.arange(30, dtype=torch.int32, device=device).view(10, 3)
        uv = torch.rand(30, 2, generator=g).to(device)
        torch.testing.assert_close(interpolate(uv, rast, uv_tri), _explicit(uv, rast, uv_tri), atol=1e-5, rtol=1e-5)

    def test_empty(self, device):
        rast = torch.zeros(1, 4, 5, 4, device=device)
        out = interpolate(torch.rand(3, 2, device=device), rast, torch.zeros((0, 3), dtype=torch.int32, device=device))
        assert out.shape == (1, 4, 5, 2) and torch.all(out == 0)

    @pytest.mark.parametrize("batched", [False, True])
    def test_grad_attr_exact(self, device, batched):
        pos, tri, g = random_scene(seed=3)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        attr = torch.rand((2, 24, 3) if batched else (24, 3), generator=g).to(device).requires_grad_(True)
        cot = torch.randn(2, 24, 32, 3, generator=g).to(device)
        (grad,) = torch.autograd.grad((interpolate(attr, rast, tri) * cot).sum(), attr)
        # the output is linear in attr: the exact gradient is the transposed weight matrix
        a = attr.detach().clone().requires_grad_(True)
        (expected,) = torch.autograd.grad((_explicit(a, rast, tri) * cot).sum(), a)
        torch.testing.assert_close(grad, expected, atol=1e-4, rtol=1e-5)

    def test_grad_rast_vs_twin(self, device):
        pos, tri, g = random_scene(seed=4)
        pos, tri = pos.to(device), tri.to(device)
        rast0 = rasterize(pos, tri, (24, 32))
        attr = torch.rand(24, 4, generator=g).to(device)
        cot = torch.randn(2, 24, 32, 4, generator=g).to(device)
        grads = []
        for backend in ("warp", "torch"):
            rast = rast0.clone().requires_grad_(True)
            (gr,) = torch.autograd.grad((interpolate(attr, rast, tri, backend=backend) * cot).sum(), rast)
            grads.append(gr)
        assert grads[1][..., :2].abs().max() > 0.1
        torch.testing.assert_close(grads[0], grads[1], atol=1e-5, rtol=1e-5)
        assert torch.all(grads[0][..., 2:] == 0)  # no gradient to z/w and the triangle id

    def test_grad_rast_finite_differences(self, device):
        pos, tri, g = random_scene(seed=5)
        pos, tri = pos.to(device), tri.to(device)
        rast0 = rasterize(pos, tri, (24, 32))
        attr = torch.rand(24, 2, generator=g).to(device)
        cot = torch.randn(2, 24, 32, 2, generator=g).to(device)
        rast = rast0.clone().requires_grad_(True)
        (gr,) = torch.autograd.grad((interpolate(attr, rast, tri) * cot).sum(), rast)
        cov = (rast0[..., 3] > 0).nonzero()[:6]
        h = 1e-2
        for b, i, j in cov.tolist():
            for c in (0, 1):
                d = torch.zeros_like(rast0)
                d[b, i, j, c] = h
                fd = ((interpolate(attr, rast0 + d, tri) - interpolate(attr, rast0 - d, tri)) * cot).sum() / (2 * h)
                assert float(gr[b, i, j, c]) == pytest.approx(float(fd), rel=1e-3, abs=1e-4)

    def test_gradcheck_float64_twin(self, device):
        pos, tri, g = random_scene(seed=6, V=8, F=3)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (6, 7)).double()
        attr = torch.rand(2, 8, 2, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
        uv = rast[..., :2].clone().requires_grad_(True)
        rest = rast[..., 2:]
        assert torch.autograd.gradcheck(
            lambda a, t: interpolate(a, torch.cat([t, rest], -1), tri, backend="torch"), (attr, uv), eps=1e-6
        )

    def test_float64_attr_is_cast(self, device):
        pos, tri, g = random_scene(seed=7)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        attr = torch.rand(24, 3, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
        out = interpolate(attr, rast, tri)
        assert out.dtype == torch.float32
        out.sum().backward()
        assert attr.grad.dtype == torch.float64 and attr.grad.abs().sum() > 0


class TestValidation:
    def setup_method(self):
        self.rast = torch.zeros(2, 4, 5, 4)
        self.tri = torch.tensor([[0, 1, 2]], dtype=torch.int32)
        self.attr = torch.rand(3, 2)

    def test_attr(self):
        with pytest.raises(ValueError, match=r"interpolate\(\): attr must have shape \[B, V, C\] or \[V, C\], got torch.float32 \(3,\)"):
            interpolate(torch.rand(3), self.rast, self.tri)
        with pytest.raises(TypeError, match="attr must be a float32 or float64 tensor"):
            interpolate(self.attr.half(), self.rast, self.tri)
        with pytest.raises(TypeError, match="attr must be a torch.Tensor"):
            interpolate([[0.0, 1.0]], self.rast, self.tri)

    def test_rast(self):
        with pytest.raises(ValueError, match=r"rast must have shape \[B, H, W, 4\]"):
            interpolate(self.attr, self.rast[..., :3], self.tri)
        with pytest.raises(ValueError, match="rast has batch size 2, expected 3"):
            interpolate(torch.rand(3, 3, 2), self.rast, self.tri)
        with pytest.raises(ValueError, match="rast is on meta but the other inputs are on cpu"):
            interpolate(self.attr, self.rast.to("meta"), self.tri)

    def test_tri(self):
        with pytest.raises(ValueError, match=r"interpolate\(\): tri indices must be in \[0, 2\]"):
            interpolate(self.attr, self.rast, torch.tensor([[0, 1, 3]], dtype=torch.int32))
        with pytest.raises(ValueError, match="tri must be an int32 tensor"):
            interpolate(self.attr, self.rast, self.tri.long())
