"""Tests of ``havefun.render.antialias`` and the edge topology: Warp vs torch twin (forward and
gradients), silhouette gradients against finite differences, interior vs silhouette edges,
validation."""

from __future__ import annotations

import math

import pytest
import torch

from havefun.render.rasterize import antialias, edge_partners, edge_topology, interpolate, rasterize

from .scenes import clip_from_pixels, random_scene

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def octahedron_scene(B=2, seed=0):
    """A closed mesh (silhouettes from the topology), randomly rotated, seen in perspective."""
    g = torch.Generator().manual_seed(seed)
    v = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    tri = torch.tensor([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
                       dtype=torch.int32)
    out = []
    for _ in range(B):
        q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g))
        p = v @ q.T * 0.8 + torch.tensor([0.0, 0.0, 3.0])
        out.append(torch.stack([p[:, 0] * 2.2, p[:, 1] * 2.2, (p[:, 2] - 2.0) * 1.5, p[:, 2]], -1))
    return torch.stack(out), tri


def mask_of(rast):
    return (rast[..., 3:4] > 0).float()


def sphere_scene(subdivisions, B=1):
    """An icosphere of radius ~16 px in a 32 x 32 view (slightly off centre), ``(pos, tri, centre_ndc)``:
    at 2+ subdivisions its triangles at the outline are smaller than a pixel (a marching-tets mesh's
    case), at 5 a few tenths of a pixel."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    f = 1.0 / math.tan(math.radians(10.0))
    centre = torch.tensor([0.07, -0.03, 3.0])
    v = torch.tensor(m.vertices, dtype=torch.float32) * 0.3 + centre
    pos = torch.stack([v[:, 0] * f, v[:, 1] * f, v[:, 2] * 0.5 - 1.0, v[:, 2]], -1)[None].expand(B, -1, -1).contiguous()
    return pos, torch.tensor(m.faces, dtype=torch.int32), centre[:2] * f


# ------------------------------------------------------------------------------------- topology
class TestTopology:
    def test_quad(self):
        tri = torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32)
        opp = edge_topology(tri)
        assert opp.dtype == torch.int32
        assert opp.tolist() == [[-1, 3, -1], [-1, -1, 1]]

    def test_closed_mesh_has_no_boundary(self):
        _, tri = octahedron_scene(1)
        opp = edge_topology(tri)
        assert torch.all(opp >= 0)
        # each opposite vertex is not on the edge and belongs to a triangle sharing the edge
        for t in range(8):
            for k in range(3):
                a, b = int(tri[t, (k + 1) % 3]), int(tri[t, (k + 2) % 3])
                o = int(opp[t, k])
                assert o not in (a, b)
                assert any({a, b, o} == set(map(int, tri[s])) for s in range(8) if s != t)

    def test_degenerate_and_non_manifold(self):
        tri = torch.tensor([[0, 1, 2], [1, 0, 3], [0, 1, 4], [0, 0, 1], [5, 5, 5]], dtype=torch.int32)
        opp = edge_topology(tri)
        assert opp[3].tolist() == [-1, -1, -1] and opp[4].tolist() == [-1, -1, -1]
        assert int(opp[0, 2]) in (3, 4) and int(opp[1, 2]) in (2, 4) and int(opp[2, 2]) in (2, 3)
        assert edge_topology(torch.zeros((0, 3), dtype=torch.int32)).shape == (0, 3)

    def test_cpu_kernels_equal_the_sort_twin(self):
        """The CPU path (a counting sort and a sequential pairing in Warp kernels) gives exactly the
        torch twin's pairing: random small meshes full of non-manifold edges, degenerate triangles
        and boundaries, and a large closed one."""
        from havefun.render._raster_ref import edge_partners as ref_partners
        from havefun.render._raster_ref import edge_topology as ref
        from havefun.render._raster_wp import edge_partners_cpu

        g = torch.Generator().manual_seed(0)
        for _ in range(200):
            V = int(torch.randint(3, 12, (1,), generator=g))
            tri = torch.randint(0, V, (int(torch.randint(1, 30, (1,), generator=g)), 3), generator=g, dtype=torch.int32)
            assert torch.equal(edge_partners_cpu(tri, V), ref_partners(tri))
            assert torch.equal(edge_topology(tri.clone()), ref(tri))
        _, tri = octahedron_scene(1)
        assert torch.equal(edge_partners_cpu(tri.contiguous(), int(tri.max()) + 1), ref_partners(tri))
        assert torch.equal(edge_topology(tri.clone()), ref(tri))

    def test_partners_name_the_shared_edge(self):
        """partner[t, k] = 3 t' + k': triangle t' has the same (undirected) edge facing its vertex k',
        and the partner of the partner is the half-edge itself on a manifold mesh."""
        _, tri = octahedron_scene(1)
        for backend_tri in (tri, tri.long().to(torch.int32).clone()):
            part = edge_partners(backend_tri)
            assert part.dtype == torch.int32 and bool((part >= 0).all())
            flat = part.view(-1).long()
            assert torch.equal(flat[flat], torch.arange(24))  # an involution on a closed manifold
            for t in range(8):
                for k in range(3):
                    p = int(part[t, k])
                    t2, k2 = divmod(p, 3)
                    assert t2 != t
                    e1 = {int(tri[t, (k + 1) % 3]), int(tri[t, (k + 2) % 3])}
                    e2 = {int(tri[t2, (k2 + 1) % 3]), int(tri[t2, (k2 + 2) % 3])}
                    assert e1 == e2
        assert edge_partners(torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32)).tolist() == [[-1, 5, -1], [-1, -1, 1]]

    def test_cached_per_tensor_and_version(self):
        tri = torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32)
        a = edge_partners(tri)
        assert edge_partners(tri) is a
        tri[1] = torch.tensor([2, 1, 3], dtype=torch.int32)  # in-place edit: recomputed
        b = edge_topology(tri)
        assert edge_partners(tri) is not a and b.tolist() == [[3, -1, -1], [-1, -1, 0]]
        assert edge_topology(tri.clone()).tolist() == b.tolist()


# ---------------------------------------------------------------------------- warp vs reference
@pytest.mark.parametrize("device", DEVICES)
class TestAgainstReference:
    @pytest.mark.parametrize("scene", ["random", "octahedron", "fine_sphere"])
    def test_forward_and_gradients(self, device, scene):
        if scene == "random":
            pos, tri, g = random_scene(seed=1)
        elif scene == "octahedron":
            (pos, tri), g = octahedron_scene(seed=2), torch.Generator().manual_seed(3)
        else:  # walks across several triangles to the outline
            pos, tri, _ = sphere_scene(4, B=2)
            pos = pos + torch.tensor([[0.0], [0.05]])[..., None] * torch.tensor([1.0, 0.6, 0.0, 0.0])
            g = torch.Generator().manual_seed(6)
        pos, tri = pos.to(device), tri.to(device)
        H, W = 24, 32
        rast = rasterize(pos, tri, (H, W))
        colors = torch.rand(pos.shape[1], 3, generator=g).to(device)
        cot = torch.randn(pos.shape[0], H, W, 3, generator=g).to(device)
        outs, grads = [], []
        for backend in ("warp", "torch"):
            p = pos.clone().requires_grad_(True)
            c = interpolate(colors, rast, tri).requires_grad_(True)
            out = antialias(c, rast, p, tri, backend=backend)
            gc, gp = torch.autograd.grad((out * cot).sum(), (c, p))
            outs.append(out.detach())
            grads.append((gc, gp))
        changed = (outs[0] != interpolate(colors, rast, tri)).any(-1)
        assert int(changed.sum()) > 10  # edges were antialiased
        torch.testing.assert_close(outs[0], outs[1], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-5, rtol=1e-5)
        gp_ref = grads[1][1]
        assert gp_ref.abs().max() > 0.1
        torch.testing.assert_close(grads[0][1], gp_ref, atol=1e-4 * float(gp_ref.abs().max()), rtol=1e-4)

    def test_deterministic_forward(self, device):
        pos, tri, g = random_scene(seed=4, F=30)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        color = torch.rand(2, 24, 32, 3, generator=g).to(device)
        assert torch.equal(antialias(color, rast, pos, tri), antialias(color, rast, pos, tri))

    def test_float64_is_cast(self, device):
        pos, tri, g = random_scene(seed=5)
        pos, tri = pos.to(device), tri.to(device)
        rast = rasterize(pos, tri, (24, 32))
        color = torch.rand(2, 24, 32, 2, generator=g).to(device)
        out = antialias(color.double(), rast, pos.double(), tri)
        assert out.dtype == torch.float32
        assert torch.equal(out, antialias(color, rast, pos, tri))


# --------------------------------------------------------------------- finely tessellated meshes
@pytest.mark.parametrize("backend", ["warp", "torch"])
@pytest.mark.parametrize("device", DEVICES)
class TestFineMeshes:
    """Triangles smaller than a pixel at the outline: the silhouette edge crossing between two pixel
    centres is then seldom an edge of the centre's own triangle. The search walks across the
    triangles between (up to AA_WALK), so coverage and silhouette gradient stay those of the shape,
    whatever the tessellation (a front-triangle-only search, as nvdiffrast's, gave a sphere of 1,280
    triangles 1 % of its true silhouette gradient, and one of 5,120 none)."""

    @pytest.mark.parametrize("subdivisions", [1, 3, 5])
    def test_coverage_and_area_gradient(self, device, backend, subdivisions):
        pos, tri, c = sphere_scene(subdivisions)
        pos, tri = pos.to(device), tri.to(device)
        H = W = 32
        rast = rasterize(pos, tri, (H, W))
        S = 16
        fine = rasterize(pos, tri, (H * S, W * S))
        truth = torch.nn.functional.avg_pool2d(mask_of(fine)[..., 0][:, None], S)[:, 0]  # coverage, 16x16 samples
        p = pos.clone().requires_grad_(True)
        out = antialias(mask_of(rast), rast, p, tri, backend=backend)
        (g,) = torch.autograd.grad(out.sum(), p)
        # coverage: the binary mask misses ~12 px of the 261; the blended one within 2.5
        assert float((out.detach()[..., 0] - truth).abs().sum()) < 2.5
        assert float((mask_of(rast)[..., 0] - truth).abs().sum()) > 8.0
        # d(mask sum)/d(scale) about the centre = 2 x the projected area (in pixels)
        dirn = torch.zeros_like(pos)
        dirn[0, :, :2] = pos[0, :, :2] - c.to(device) * pos[0, :, 3:4]
        assert float((g * dirn).sum()) == pytest.approx(2.0 * float(truth.sum()), rel=0.04)

    def test_finite_differences_of_the_scale(self, device, backend):
        pos, tri, c = sphere_scene(3)
        pos, tri = pos.to(device), tri.to(device)
        dirn = torch.zeros_like(pos)
        dirn[0, :, :2] = pos[0, :, :2] - c.to(device) * pos[0, :, 3:4]

        def loss(p):
            rast = rasterize(p.detach(), tri, (32, 32))
            return antialias(mask_of(rast), rast, p, tri, backend=backend).sum()

        p = pos.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(loss(p), p)
        h = 0.004  # 0.4 % of the size: ~0.06 px at the outline
        fd = (float(loss(pos + h * dirn)) - float(loss(pos - h * dirn))) / (2 * h)
        assert float((g * dirn).sum()) == pytest.approx(fd, rel=0.05)


# ------------------------------------------------------------------------------ silhouettes
def _edge_triangle(device, w=(1.0, 1.6, 1.3)):
    """One triangle, 32x32, whose right edge (vertices 0, 1) is nearly vertical."""
    H = W = 32
    pix = [[20.3, 2.2], [22.7, 29.6], [5.5, 16.1]]
    pos = clip_from_pixels(pix, H, W, z_ndc=0.2, w=torch.tensor(w))[None].to(device)
    return pos, torch.tensor([[0, 1, 2]], dtype=torch.int32, device=device), (H, W)


@pytest.mark.parametrize("device", DEVICES)
class TestSilhouetteGradients:
    def _loss(self, pos, tri, res):
        rast = rasterize(pos.detach(), tri, res)
        return antialias(mask_of(rast), rast, pos, tri).sum()

    def test_finite_differences(self, device):
        pos, tri, res = _edge_triangle(device)
        p = pos.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(self._loss(p, tri, res), p)
        W = res[1]
        for v in range(3):
            for c in (0, 1, 3):  # x, y, w (z does not move the silhouette)
                h = 0.04 * 2.0 / W * float(pos[0, v, 3])  # 0.04 px
                dp = torch.zeros_like(pos)
                dp[0, v, c] = h
                fd = (self._loss(pos + dp, tri, res) - self._loss(pos - dp, tri, res)) / (2 * h)
                scale = max(abs(float(fd)), 0.05 * float(grad.abs().max()))
                assert abs(float(grad[0, v, c]) - float(fd)) <= 0.05 * scale, (v, c, float(grad[0, v, c]), float(fd))
        assert float(grad[0, :, 2].abs().max()) == 0.0

    def test_sign_and_magnitude(self, device):
        pos, tri, res = _edge_triangle(device, w=(1.0, 1.0, 1.0))
        p = pos.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(self._loss(p, tri, res), p)
        # moving the right edge outwards (+x) grows the mask
        assert float(grad[0, 0, 0]) > 0 and float(grad[0, 1, 0]) > 0
        assert float(grad[0, 2, 0]) < 0  # moving the left vertex right shrinks it
        # the antialiased mask sum tracks the triangle area: d(area)/d(pixel x) of each vertex
        W = res[1]
        to_pix = W / 2.0
        pix = torch.tensor([[20.3, 2.2], [22.7, 29.6], [5.5, 16.1]], dtype=torch.float64)
        d_area = [0.5 * float(pix[(k + 1) % 3, 1] - pix[(k + 2) % 3, 1]) for k in range(3)]
        sgn = math.copysign(1.0, float((pix[1, 0] - pix[0, 0]) * (pix[2, 1] - pix[0, 1])
                                       - (pix[1, 1] - pix[0, 1]) * (pix[2, 0] - pix[0, 0])))
        # (approximately: the coverage model of the edge blend loses a little near the corners)
        for k in range(3):
            assert float(grad[0, k, 0]) / to_pix == pytest.approx(sgn * d_area[k], rel=0.15)
        assert abs(float(grad[0, :, 0].sum())) < 0.05 * float(grad[0, :, 0].abs().sum())  # translation

    def test_no_gradient_through_rast(self, device):
        pos, tri, res = _edge_triangle(device)
        p = pos.clone().requires_grad_(True)
        rast = rasterize(p, tri, res)
        out = antialias(mask_of(rast), rast, pos, tri)  # pos_clip itself is not differentiable here
        (g,) = torch.autograd.grad(out.sum(), p, allow_unused=True)
        assert g is None or torch.all(g == 0)


@pytest.mark.parametrize("backend", ["warp", "torch"])
@pytest.mark.parametrize("device", DEVICES)
class TestEdges:
    def test_interior_edge_untouched(self, device, backend):
        # a quad of two triangles: the shared diagonal is not a silhouette
        H, W = 16, 16
        pos = clip_from_pixels([[2.3, 2.1], [13.6, 2.4], [13.2, 13.7], [2.6, 13.3]], H, W)[None].to(device)
        tri = torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (H, W))
        color = mask_of(rast)
        out = antialias(color, rast, pos, tri, backend=backend)
        changed = (out != color)[0, ..., 0]
        inner = torch.zeros(H, W, dtype=torch.bool)
        inner[4:12, 4:12] = True  # away from the outline, across the diagonal
        assert int(changed.sum()) > 10
        assert not bool((changed.cpu() & inner).any())
        # the same two triangles without shared vertices: the diagonal becomes a silhouette,
        # but both sides have the same colour, so the image is unchanged there as well
        pos2 = torch.cat([pos[:, [0, 1, 2]], pos[:, [0, 2, 3]]], 1)
        tri2 = torch.arange(6, dtype=torch.int32, device=device).view(2, 3)
        out2 = antialias(color, rast, pos2, tri2, backend=backend)
        assert torch.equal(out2[0, 4:12, 4:12], color[0, 4:12, 4:12])
        # with different colours per triangle it blends along the diagonal
        tri_color = (rast[..., 3:4] == 1).float()
        out3 = antialias(tri_color, rast, pos2, tri2, backend=backend)
        assert bool((out3 != tri_color)[0, 4:12, 4:12].any())
        out4 = antialias(tri_color, rast, pos, tri, backend=backend)
        assert torch.equal(out4[0, 4:12, 4:12], tri_color[0, 4:12, 4:12])

    def test_folded_edge_is_silhouette(self, device, backend):
        H, W = 16, 16
        # second triangle folded back over the first one (its far vertex on the same side), nearer
        pos = torch.cat([
            clip_from_pixels([[2.3, 2.1], [13.6, 2.4], [13.2, 13.7]], H, W, z_ndc=0.5),
            clip_from_pixels([[9.1, 5.3]], H, W, z_ndc=0.1),
        ])[None].to(device)
        tri = torch.tensor([[0, 1, 2], [0, 2, 3]], dtype=torch.int32, device=device)
        rast = rasterize(pos, tri, (H, W))
        color = (rast[..., 3:4] == 2).float()  # show the folded triangle only
        assert int(color.sum()) > 5
        out = antialias(color, rast, pos, tri, backend=backend)
        # its edge along the shared diagonal is a silhouette now: pixels next to it get blended
        on_diag = torch.zeros(H, W, dtype=torch.bool)
        for i in range(H):
            for j in range(W):
                if abs((j + 0.5) - (i + 0.5) * (13.2 - 2.3) / (13.7 - 2.1) - 2.3 + 2.1 * (13.2 - 2.3) / (13.7 - 2.1)) < 1.0:
                    on_diag[i, j] = True
        changed = (out != color)[0, ..., 0].cpu()
        assert bool((changed & on_diag).any())

    def test_no_triangles(self, device, backend):
        color = torch.rand(1, 4, 5, 3, device=device)
        rast = torch.zeros(1, 4, 5, 4, device=device)
        out = antialias(color, rast, torch.ones(1, 3, 4, device=device), torch.zeros((0, 3), dtype=torch.int32, device=device),
                        backend=backend)
        assert torch.equal(out, color)


class TestValidation:
    def setup_method(self):
        self.pos = torch.rand(1, 4, 4) + 0.5
        self.tri = torch.tensor([[0, 1, 2]], dtype=torch.int32)
        self.rast = torch.zeros(1, 6, 7, 4)
        self.color = torch.rand(1, 6, 7, 3)

    def test_color(self):
        with pytest.raises(ValueError, match=r"antialias\(\): color must have shape \[B, H, W, C\], got torch.float32 \(6, 7, 3\)"):
            antialias(self.color[0], self.rast, self.pos, self.tri)
        with pytest.raises(TypeError, match="color must be a float32 or float64"):
            antialias(self.color.half(), self.rast, self.pos, self.tri)

    def test_shapes_agree(self):
        with pytest.raises(ValueError, match=r"rast has resolution \(6, 8\) but color has \(6, 7\)"):
            antialias(self.color, torch.zeros(1, 6, 8, 4), self.pos, self.tri)
        with pytest.raises(ValueError, match="pos_clip has batch size 2, color has 1"):
            antialias(self.color, self.rast, self.pos.expand(2, -1, -1), self.tri)
        with pytest.raises(ValueError, match="rast has batch size 2, expected 1"):
            antialias(self.color, torch.zeros(2, 6, 7, 4), self.pos, self.tri)
        with pytest.raises(ValueError, match=r"antialias\(\): pos_clip must have shape \[B, V, 4\]"):
            antialias(self.color, self.rast, self.pos[0], self.tri)

    def test_tri_and_values(self):
        with pytest.raises(ValueError, match=r"antialias\(\): tri indices must be in \[0, 3\]"):
            antialias(self.color, self.rast, self.pos, torch.tensor([[0, 1, 7]], dtype=torch.int32))
        pos = self.pos.clone()
        pos[0, 0, 0] = float("nan")
        with pytest.raises(ValueError, match="non-finite"):
            antialias(self.color, self.rast, pos, self.tri)
        with pytest.raises(ValueError, match="color is on meta but pos_clip is on cpu"):
            antialias(self.color.to("meta"), self.rast, self.pos, self.tri)


def test_walk_bound_is_the_same_in_both_twins():
    from havefun.render import _raster_ref, _raster_wp

    assert _raster_ref._AA_WALK == _raster_wp.AA_WALK >= 16
