"""Tests of ``havefun.render.rasterize``: Warp kernels vs the torch twin, hand-built cases with
exact expectations (coverage, conventions, depth test, culling), gradients, input validation."""

from __future__ import annotations

import pytest
import torch

from havefun.render.rasterize import interpolate, rasterize

from .scenes import clip_from_pixels, random_scene

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


# ----------------------------------------------------------------------------------------- helpers
def boundary_band(ids_a: torch.Tensor, ids_b: torch.Tensor) -> torch.Tensor:
    """Pixels next to an id discontinuity in either image (4-neighbourhood), [B, H, W] bool."""
    band = torch.zeros_like(ids_a, dtype=torch.bool)
    for ids in (ids_a, ids_b):
        dx = ids[:, :, 1:] != ids[:, :, :-1]
        dy = ids[:, 1:, :] != ids[:, :-1, :]
        band[:, :, 1:] |= dx
        band[:, :, :-1] |= dx
        band[:, 1:, :] |= dy
        band[:, :-1, :] |= dy
    return band


def assert_rast_close(ra: torch.Tensor, rb: torch.Tensor, max_flip_share=0.01, atol=1e-5):
    """Ids identical except a small share of boundary pixels; (u, v, z/w) tight where ids agree."""
    ia, ib = ra[..., 3], rb[..., 3]
    differ = ia != ib
    band = boundary_band(ia, ib)
    assert not bool((differ & ~band).any()), "id mismatch away from triangle edges"
    assert differ.float().mean() <= max_flip_share
    same = ~differ
    torch.testing.assert_close(ra[same][:, :3], rb[same][:, :3], atol=atol, rtol=1e-4)


def ids(rast: torch.Tensor) -> torch.Tensor:
    return rast[..., 3].long() - 1


# ------------------------------------------------------------------------------ warp vs reference
@pytest.mark.parametrize("device", DEVICES)
class TestAgainstReference:
    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_random_scene(self, device, seed):
        pos, tri, _ = random_scene(seed=seed)
        pos, tri = pos.to(device), tri.to(device)
        r_wp = rasterize(pos, tri, (24, 32))
        r_ref = rasterize(pos, tri, (24, 32), backend="torch")
        assert r_wp.shape == (2, 24, 32, 4) and r_wp.dtype == torch.float32
        assert (r_wp[..., 3] > 0).float().mean() > 0.2  # the scene is not empty
        assert_rast_close(r_wp, r_ref)

    def test_many_small_and_big_triangles(self, device):
        # big triangles span many 8x8 tiles (work items); small ones one
        pos, tri, _ = random_scene(B=2, V=60, F=40, seed=3, spread=1.5)
        pos, tri = pos.to(device), tri.to(device)
        r_wp = rasterize(pos, tri, (40, 56))
        r_ref = rasterize(pos, tri, (40, 56), backend="torch")
        assert_rast_close(r_wp, r_ref)

    def test_mostly_off_screen_like_a_crop(self, device):
        # a crop's view: most triangles beyond one side of the frustum (the count kernel's early
        # out), some straddling it; and the same vertices snapped to just outside each border
        pos, tri, _ = random_scene(B=3, V=200, F=300, seed=7, spread=4.0)
        edge = pos.clone()
        edge[..., 0] = torch.where(edge[..., 0].abs() > edge[..., 3], torch.sign(edge[..., 0]) * edge[..., 3] * 1.0001, edge[..., 0])
        for p in (pos, edge):
            p, t = p.to(device), tri.to(device)
            r_wp = rasterize(p, t, (16, 20))
            assert torch.equal(r_wp[..., 3] > 0, rasterize(p, t, (16, 20), backend="torch")[..., 3] > 0)
            assert_rast_close(r_wp, rasterize(p, t, (16, 20), backend="torch"))

    def test_deterministic(self, device):
        pos, tri, _ = random_scene(seed=4, F=30)
        pos, tri = pos.to(device), tri.to(device)
        a = rasterize(pos, tri, (24, 32))
        b = rasterize(pos, tri, (24, 32))
        assert torch.equal(a, b)

    def test_batch_matches_single_views(self, device):
        pos, tri, _ = random_scene(seed=5)
        pos, tri = pos.to(device), tri.to(device)
        both = rasterize(pos, tri, (24, 32))
        for b in range(2):
            assert torch.equal(both[b], rasterize(pos[b : b + 1], tri, (24, 32))[0])

    def test_float64_input_is_cast(self, device):
        pos, tri, _ = random_scene(seed=6)
        pos, tri = pos.to(device), tri.to(device)
        r64 = rasterize(pos.double(), tri, (24, 32))
        assert r64.dtype == torch.float32
        assert torch.equal(r64, rasterize(pos, tri, (24, 32)))


# -------------------------------------------------------------------------------- exact hand cases
@pytest.mark.parametrize("backend", ["warp", "torch"])
@pytest.mark.parametrize("device", DEVICES)
class TestHandBuilt:
    def test_single_triangle_coverage_and_barycentrics(self, device, backend):
        H, W = 8, 10
        pix = torch.tensor([[1.1, 1.2], [8.9, 1.2], [1.1, 6.9]], dtype=torch.float64)
        pos = clip_from_pixels(pix, H, W, z_ndc=0.25)[None].to(device)
        tri = torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (H, W), backend=backend).cpu()
        jj, ii = torch.meshgrid(torch.arange(W), torch.arange(H), indexing="xy")
        cx, cy = jj + 0.5, ii + 0.5

        def edge(a, b):  # twice the signed area of (a, b, centre)
            return (b[0] - a[0]) * (cy - a[1]) - (b[1] - a[1]) * (cx - a[0])

        d1, d2 = pix[1] - pix[0], pix[2] - pix[0]
        area = float(d1[0] * d2[1] - d1[1] * d2[0])
        l0 = edge(pix[1], pix[2]) / area
        l1 = edge(pix[2], pix[0]) / area
        l2 = edge(pix[0], pix[1]) / area
        inside = (l0 > 0) & (l1 > 0) & (l2 > 0)
        assert inside.sum() > 10
        assert torch.equal(rast[0, ..., 3] > 0, inside)
        assert torch.all(rast[0, ..., 3][inside] == 1.0)
        # w = 1: perspective-correct barycentrics are the screen-space ones
        torch.testing.assert_close(rast[0, ..., 0][inside], l0[inside].float(), atol=1e-5, rtol=0)
        torch.testing.assert_close(rast[0, ..., 1][inside], l1[inside].float(), atol=1e-5, rtol=0)
        torch.testing.assert_close(rast[0, ..., 2][inside], torch.full_like(rast[0, ..., 2][inside], 0.25))
        assert torch.all(rast[0][~inside] == 0)

    def test_pixel_row_convention(self, device, backend):
        # a tiny triangle around the centre of pixel (row 2, column 5): row i at y_ndc = (2i+1)/H - 1
        H, W = 6, 8
        c = torch.tensor([5.5, 2.5])
        pix = torch.stack([c + torch.tensor([-0.2, -0.2]), c + torch.tensor([0.3, -0.1]), c + torch.tensor([0.0, 0.3])])
        pos = clip_from_pixels(pix, H, W)[None].to(device)
        rast = rasterize(pos, torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device), (H, W), backend=backend)
        covered = (rast[0, ..., 3] > 0).nonzero().tolist()
        assert covered == [[2, 5]]
        # y_ndc of row 2
        assert abs(float(pos[0, :, 1].mean()) - ((2 * 2 + 1) / H - 1)) < 0.1

    @pytest.mark.parametrize("order", [0, 1])
    def test_occlusion_nearer_wins(self, device, backend, order):
        H, W = 16, 16
        big = [[-2.0, -2.0], [40.0, -2.0], [-2.0, 40.0]]
        near = clip_from_pixels(big, H, W, z_ndc=0.1, w=2.0)
        far = clip_from_pixels([[3.3, 3.1], [14.2, 4.4], [5.1, 13.7]], H, W, z_ndc=0.6, w=1.5)
        pos = torch.cat([near, far] if order == 0 else [far, near])[None].to(device)
        tri = torch.tensor([[0, 1, 2], [3, 4, 5]], dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (H, W), backend=backend)
        near_id = 0 if order == 0 else 1
        assert torch.all(ids(rast) == near_id)
        # move the far one in front: it shows where it covers
        pos2 = pos.clone()
        far_slice = slice(3, 6) if order == 0 else slice(0, 3)
        pos2[0, far_slice, 2] = -0.5 * pos2[0, far_slice, 3]
        rast2 = rasterize(pos2, tri, (H, W), backend=backend)
        assert 0 < int((ids(rast2) == 1 - near_id).sum()) < H * W

    def test_equal_depth_smaller_id_wins(self, device, backend):
        H, W = 12, 12
        a = clip_from_pixels([[-1.0, -1.0], [20.0, -1.0], [-1.0, 20.0]], H, W, z_ndc=0.3)
        b = clip_from_pixels([[13.0, -1.0], [13.0, 13.0], [-8.0, 13.0]], H, W, z_ndc=0.3)
        pos = torch.cat([a, b])[None].to(device)
        ta = torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device)
        tb = torch.tensor([[3, 4, 5]], dtype=torch.int32, device=device)
        in_a = ids(rasterize(pos, ta, (H, W), backend=backend)) == 0
        in_b = ids(rasterize(pos, tb, (H, W), backend=backend)) == 0
        assert int((in_a & in_b).sum()) > 5 and int((in_b & ~in_a).sum()) > 5
        for first, second, m_first, m_second in ((ta, tb, in_a, in_b), (tb, ta, in_b, in_a)):
            tri = torch.cat([first, second, first, second])  # the duplicates 2, 3 lose their ties too
            i = ids(rasterize(pos, tri, (H, W), backend=backend))
            assert torch.all(i[m_first] == 0)
            assert torch.all(i[m_second & ~m_first] == 1)
            assert torch.all(i[~m_first & ~m_second] == -1)

    def test_identical_triangles_tie(self, device, backend):
        H, W = 8, 8
        p = clip_from_pixels([[0.5, 0.7], [7.7, 1.0], [2.0, 7.6]], H, W, z_ndc=-0.2, w=1.7)
        pos = torch.cat([p, p])[None].to(device)
        tri = torch.tensor([[3, 4, 5], [0, 1, 2], [4, 5, 3]], dtype=torch.int32, device=device)
        i = ids(rasterize(pos, tri, (H, W), backend=backend))
        assert torch.all(i[i >= 0] == 0) and int((i == 0).sum()) > 10

    def test_empty_mesh(self, device, backend):
        pos = torch.rand(2, 5, 4, device=device) + 0.5
        tri = torch.zeros((0, 3), dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (7, 9), backend=backend)
        assert rast.shape == (2, 7, 9, 4) and torch.all(rast == 0)
        pos0 = torch.zeros((1, 0, 4), device=device)
        assert torch.all(rasterize(pos0, tri, (3, 4), backend=backend) == 0)

    @pytest.mark.parametrize("w_bad", [0.0, -1.0, -1e-6])
    def test_behind_camera_culled(self, device, backend, w_bad):
        H, W = 8, 8
        pos = clip_from_pixels([[1.0, 1.0], [7.0, 1.0], [1.0, 7.0]], H, W)
        pos[2] = torch.tensor([0.1, 0.1, 0.1, w_bad])
        tri = torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device)
        assert torch.all(rasterize(pos[None].to(device), tri, (H, W), backend=backend) == 0)

    def test_degenerate_triangles(self, device, backend):
        H, W = 8, 8
        pos = clip_from_pixels([[1.0, 1.0], [4.0, 4.0], [7.0, 7.0], [6.5, 1.5]], H, W)[None].to(device)
        tri = torch.tensor([[0, 1, 2], [0, 0, 3], [3, 3, 3], [1, 3, 1]], dtype=torch.int32, device=device)
        assert torch.all(rasterize(pos, tri, (H, W), backend=backend) == 0)

    def test_off_screen(self, device, backend):
        H, W = 8, 8
        pos = torch.cat([
            clip_from_pixels([[9.0, 1.0], [15.0, 1.0], [9.0, 7.0]], H, W),  # right of the image
            clip_from_pixels([[1.0, -9.0], [7.0, -9.0], [1.0, -0.6]], H, W),  # above (ends before row 0's centres)
            clip_from_pixels([[-1e6, 1.0], [-9e5, 1.0], [-1e6, 9.0]], H, W),  # far left, huge coordinates
        ])[None].to(device)
        tri = torch.arange(9, dtype=torch.int32, device=device).view(3, 3)
        assert torch.all(rasterize(pos, tri, (H, W), backend=backend) == 0)

    def test_partially_off_screen(self, device, backend):
        H, W = 8, 12
        pix = torch.tensor([[-5.2, -3.1], [20.3, 2.2], [2.4, 10.9]], dtype=torch.float64)
        pos = clip_from_pixels(pix, H, W)[None].to(device)
        rast = rasterize(pos, torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device), (H, W), backend=backend)
        jj, ii = torch.meshgrid(torch.arange(W) + 0.5, torch.arange(H) + 0.5, indexing="xy")
        side = lambda a, b: (b[0] - a[0]) * (ii - a[1]) - (b[1] - a[1]) * (jj - a[0])  # noqa: E731
        e = torch.stack([side(pix[1], pix[2]), side(pix[2], pix[0]), side(pix[0], pix[1])])
        inside = (e > 0).all(0) | (e < 0).all(0)
        assert 0 < int(inside.sum()) < H * W
        assert torch.equal(rast[0, ..., 3].cpu() > 0, inside)

    def test_watertight_shared_edges_and_vertices(self, device, backend):
        # a fan around a vertex exactly at a pixel centre, with edges through pixel centres:
        # every pixel is covered by exactly one triangle (rasterized one at a time)
        H, W = 9, 9
        c = [4.5, 4.5]
        ring = [[-3.0, -3.0], [4.5, -3.0], [12.0, -3.0], [12.0, 4.5], [12.0, 12.0], [4.5, 12.0], [-3.0, 12.0],
                [-3.0, 4.5], [1.5, 1.5]]
        pts = [c] + ring[:8]
        pos = clip_from_pixels(pts, H, W, z_ndc=0.0, w=1.0)[None].to(device)
        tri = [[0, 1 + k, 1 + (k + 1) % 8] for k in range(8)]
        tri_t = torch.tensor(tri, dtype=torch.int32, device=device)
        total = torch.zeros(H, W, dtype=torch.long)
        for k in range(8):
            r = rasterize(pos, tri_t[k : k + 1], (H, W), backend=backend)
            total += (r[0, ..., 3] > 0).long().cpu()
        assert torch.all(total == 1), total
        assert torch.all(rasterize(pos, tri_t, (H, W), backend=backend)[..., 3] > 0)

    def test_perspective_correct(self, device, backend):
        # interpolating the clip coordinates themselves must give points on each pixel's ray
        H, W = 16, 20
        pix = torch.tensor([[0.3, 0.2], [19.6, 3.0], [6.0, 15.8]], dtype=torch.float64)
        pos = clip_from_pixels(pix, H, W, z_ndc=torch.tensor([0.1, 0.7, -0.4]), w=torch.tensor([1.0, 4.0, 2.0]))
        pos = pos[None].to(device)
        tri = torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (H, W), backend=backend)
        p = interpolate(pos[0], rast, tri, backend=backend)[0].cpu()
        cov = rast[0, ..., 3].cpu() > 0
        jj, ii = torch.meshgrid(torch.arange(W), torch.arange(H), indexing="xy")
        x_ndc = (2 * jj + 1) / W - 1.0
        y_ndc = (2 * ii + 1) / H - 1.0
        torch.testing.assert_close((p[..., 0] / p[..., 3])[cov], x_ndc[cov].float(), atol=2e-5, rtol=0)
        torch.testing.assert_close((p[..., 1] / p[..., 3])[cov], y_ndc[cov].float(), atol=2e-5, rtol=0)
        torch.testing.assert_close((p[..., 2] / p[..., 3])[cov], rast[0, ..., 2].cpu()[cov], atol=2e-5, rtol=0)
        # and it is not the affine (screen-space) interpolation
        assert float((rast[0, ..., 0].cpu()[cov] - _affine_u(pix, jj, ii)[cov]).abs().max()) > 0.05


def _affine_u(pix, jj, ii):
    cx, cy = jj + 0.5, ii + 0.5
    a = (pix[1] - pix[0])[0] * (pix[2] - pix[0])[1] - (pix[1] - pix[0])[1] * (pix[2] - pix[0])[0]
    e0 = (pix[2][0] - pix[1][0]) * (cy - pix[1][1]) - (pix[2][1] - pix[1][1]) * (cx - pix[1][0])
    return (e0 / a).float()


# ------------------------------------------------------------------------------------- gradients
def _fd_scene(device):
    """Two overlapping triangles with perspective whose edges pass at least 0.25 px (0.12 px at half
    the resolution) from every pixel centre: small perturbations do not change the coverage."""
    H, W = 20, 24
    pix = torch.tensor([[2.0, 2.0], [18.5, 2.0], [2.0, 18.5], [12.0, 5.5], [23.25, 16.75], [0.75, 16.75]])
    z = torch.tensor([0.2, -0.1, 0.4, 0.3, 0.5, 0.1])
    w = torch.tensor([1.2, 2.0, 1.5, 1.1, 1.8, 2.5])
    pos = clip_from_pixels(pix, H, W, z_ndc=z, w=w)[None].to(device)
    tri = torch.tensor([[0, 1, 2], [3, 4, 5]], dtype=torch.int32, device=device)
    return pos, tri, (H, W)


@pytest.mark.parametrize("device", DEVICES)
class TestGradients:
    def test_warp_vs_torch_twin(self, device):
        for seed in (0, 7):
            pos, tri, _ = random_scene(seed=seed)
            pos, tri = pos.to(device), tri.to(device)
            g = torch.Generator().manual_seed(seed + 100)
            cot = torch.randn(2, 24, 32, 4, generator=g).to(device)
            cot[..., 3] = 0
            grads = []
            rasts = []
            for backend in ("warp", "torch"):
                p = pos.clone().requires_grad_(True)
                r = rasterize(p, tri, (24, 32), backend=backend)
                rasts.append(r.detach())
                grads.append((p, r))
            band = boundary_band(ids(rasts[0]), ids(rasts[1])) & (ids(rasts[0]) != ids(rasts[1]))
            cot = cot * (~band)[..., None]  # identical pixels on both paths
            out = []
            for p, r in grads:
                (gp,) = torch.autograd.grad((r * cot).sum(), p)
                out.append(gp)
            assert out[1].abs().max() > 1.0
            torch.testing.assert_close(out[0], out[1], atol=2e-4 * float(out[1].abs().max()), rtol=1e-3)

    def test_finite_differences_through_interpolate(self, device):
        pos, tri, res = _fd_scene(device)
        g = torch.Generator().manual_seed(0)
        attr = torch.rand(6, 3, generator=g).to(device)
        weight = torch.rand(1, res[0], res[1], 3, generator=g).to(device)

        def loss(p):
            rast = rasterize(p, tri, res)
            return (interpolate(attr, rast, tri) * weight).sum() + (rast[..., 2] * weight[..., 0]).sum()

        p = pos.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(loss(p), p)
        ids0 = rasterize(pos, tri, res)[..., 3]
        h = 2e-3
        for v in (0, 2, 4):
            for c in range(4):
                dp = torch.zeros_like(pos)
                dp[0, v, c] = h
                assert torch.equal(rasterize(pos + dp, tri, res)[..., 3], ids0)  # coverage unchanged
                assert torch.equal(rasterize(pos - dp, tri, res)[..., 3], ids0)
                fd = (loss(pos + dp) - loss(pos - dp)) / (2 * h)
                assert float(grad[0, v, c]) == pytest.approx(float(fd), rel=2e-2, abs=2e-2)

    def test_gradcheck_float64_torch_twin(self, device):
        pos, tri, res = _fd_scene(device)
        pos = pos.double().requires_grad_(True)
        small = (10, 12)  # the same NDC scene at a lower resolution keeps gradcheck quick
        r = rasterize(pos, tri, small, backend="torch")
        assert int((r[..., 3] > 0).sum()) > 20
        assert torch.autograd.gradcheck(
            lambda p: rasterize(p, tri, small, backend="torch")[..., :3], (pos,), eps=1e-6, atol=1e-5
        )

    def test_no_grad_to_topology(self, device):
        pos, tri, res = _fd_scene(device)
        p = pos.clone().requires_grad_(True)
        r = rasterize(p, tri, res)
        (g,) = torch.autograd.grad(r[..., 3].sum(), p, allow_unused=True)
        assert g is None or torch.all(g == 0)


# ----------------------------------------------------------------------------------------- errors
class TestValidation:
    def setup_method(self):
        self.pos = torch.rand(1, 4, 4) + 0.5
        self.tri = torch.tensor([[0, 1, 2]], dtype=torch.int32)

    def test_pos_shape(self):
        with pytest.raises(ValueError, match=r"rasterize\(\): pos_clip must have shape \[B, V, 4\].*pos_clip\[None\]"):
            rasterize(self.pos[0], self.tri, (4, 4))
        with pytest.raises(ValueError, match=r"pos_clip must have shape \[B, V, 4\], got torch.float32 \(1, 4, 3\)"):
            rasterize(self.pos[..., :3], self.tri, (4, 4))

    def test_pos_dtype(self):
        with pytest.raises(TypeError, match="pos_clip must be a float32 or float64 tensor.*float16"):
            rasterize(self.pos.half(), self.tri, (4, 4))
        with pytest.raises(TypeError, match="pos_clip must be a float32 or float64.*int64"):
            rasterize(self.pos.long(), self.tri, (4, 4))
        with pytest.raises(TypeError, match="pos_clip must be a torch.Tensor"):
            rasterize(self.pos.numpy(), self.tri, (4, 4))

    def test_tri_dtype_shape(self):
        with pytest.raises(ValueError, match=r"tri must be an int32 tensor of shape \[F, 3\], got torch.int64.*tri.int\(\)"):
            rasterize(self.pos, self.tri.long(), (4, 4))
        with pytest.raises(ValueError, match=r"tri must be an int32 tensor of shape \[F, 3\], got torch.int32 \(1, 4\)"):
            rasterize(self.pos, torch.zeros((1, 4), dtype=torch.int32), (4, 4))

    def test_tri_range(self):
        with pytest.raises(ValueError, match=r"tri indices must be in \[0, 3\] \(V = 4\), got values in \[0, 4\]"):
            rasterize(self.pos, torch.tensor([[0, 1, 4]], dtype=torch.int32), (4, 4))
        with pytest.raises(ValueError, match=r"got values in \[-1, 2\]"):
            rasterize(self.pos, torch.tensor([[0, -1, 2]], dtype=torch.int32), (4, 4))
        with pytest.raises(ValueError, match=r"V = 0"):
            rasterize(torch.zeros(1, 0, 4), self.tri, (4, 4))

    def test_tri_range_cache_sees_inplace_edit(self):
        tri = self.tri.clone()
        rasterize(self.pos, tri, (4, 4))
        tri[0, 0] = 9
        with pytest.raises(ValueError, match="tri indices"):
            rasterize(self.pos, tri, (4, 4))

    @pytest.mark.parametrize("res", [(0, 4), (4,), (4, 4, 4), "4x4", (4.0, 4), (True, 4), (-2, 4), None])
    def test_resolution(self, res):
        with pytest.raises(ValueError, match=r"rasterize\(\): resolution must be a pair of positive ints"):
            rasterize(self.pos, self.tri, res)

    @pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
    @pytest.mark.parametrize("backend", ["warp", "torch"])
    def test_non_finite(self, bad, backend):
        pos = self.pos.clone()
        pos[0, 3, 1] = bad
        with pytest.raises(ValueError, match="pos_clip has non-finite values"):
            rasterize(pos, self.tri, (4, 4), backend=backend)

    def test_device_mismatch(self):
        with pytest.raises(ValueError, match="tri is on meta but the other inputs are on cpu"):
            rasterize(self.pos, self.tri.to("meta"), (4, 4))
        with pytest.raises(ValueError, match="pos_clip must be on a cpu or cuda device, got meta"):
            rasterize(self.pos.to("meta"), self.tri, (4, 4))

    def test_backend(self):
        with pytest.raises(ValueError, match=r"backend must be one of \('warp', 'torch'\), got 'cuda'"):
            rasterize(self.pos, self.tri, (4, 4), backend="cuda")
