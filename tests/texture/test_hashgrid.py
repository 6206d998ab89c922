"""Multi-resolution hash encoding: Warp kernels vs the plain-torch twin, gradients, edge cases, errors."""

import pytest
import torch

from havefun.texture import PRIMES, dense_levels, hash_encode, hash_encode_ref, level_resolutions

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

# a small configuration with both dense and hashed levels and a table size that is not a power of 2
SMALL_T = 1000
SMALL_RES = [3, 5, 9, 17, 33]  # (R+1)^3 = 64, 216, 1000 -> dense; 5832, 39304 -> hashed
SMALL_F = 2


def _table(n_levels, size, n_feat, device, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n_levels, size, n_feat, generator=g, dtype=torch.float64) * 2 - 1).to(device, dtype)


def _points(n, device, dtype=torch.float32, seed=1, lo=-0.1, hi=1.1):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=g, dtype=torch.float64) * (hi - lo) + lo).to(device, dtype)


def test_small_config_mixes_dense_and_hashed_levels():
    assert dense_levels(SMALL_RES, SMALL_T) == [True, True, True, False, False]


def test_level_resolutions_default():
    res = level_resolutions()
    assert res == [16, 22, 31, 42, 58, 81, 111, 154, 213, 294, 406, 562, 776, 1072, 1482, 2048]
    assert dense_levels(res, 2**19) == [True] * 5 + [False] * 11
    assert level_resolutions(1, 8, 8) == [8]
    assert level_resolutions(3, 4, 16) == [4, 8, 16]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_levels=0), "n_levels must be a positive int"),
        (dict(base_res=2.5), "base_res must be a positive int"),
        (dict(base_res=64, max_res=32), "max_res must be >= base_res"),
    ],
)
def test_level_resolutions_bad_args(kwargs, match):
    with pytest.raises(ValueError, match=match):
        level_resolutions(**kwargs)


@pytest.mark.parametrize("device", DEVICES)
class TestForward:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    @pytest.mark.parametrize("n_feat", [1, 2, 4])
    def test_matches_reference(self, device, dtype, n_feat):
        table = _table(len(SMALL_RES), SMALL_T, n_feat, device, dtype)
        x = _points(3000, device, dtype)
        out = hash_encode(x, table, SMALL_RES)
        ref = hash_encode_ref(x, table, SMALL_RES)
        assert out.shape == (3000, len(SMALL_RES) * n_feat) and out.dtype == dtype
        assert out.device.type == device
        torch.testing.assert_close(out, ref)

    def test_matches_reference_default_config(self, device):
        # the real configuration: 16 levels to 2048, T = 2^19 (the uint32 hash overflows here)
        res = level_resolutions()
        table = _table(16, 2**19, 2, device)
        x = _points(512, device, lo=0.0, hi=1.0)
        torch.testing.assert_close(hash_encode(x, table, res), hash_encode_ref(x, table, res))

    def test_hash_index_literal(self, device):
        # a point exactly on grid vertex (i, j, k) of a hashed level reads exactly that vertex's row
        size, res = 2**19, 2048
        i, j, k = 1234, 2047, 999
        row = (i * PRIMES[0] ^ ((j * PRIMES[1]) & 0xFFFFFFFF) ^ ((k * PRIMES[2]) & 0xFFFFFFFF)) % size
        assert row == 380142  # the hash by hand, uint32 arithmetic
        table = torch.zeros(1, size, 1, dtype=torch.float64, device=device)
        table[0, row, 0] = 1.0
        x = torch.tensor([[i / res, j / res, k / res]], dtype=torch.float64, device=device)
        out = hash_encode(x, table, [res])
        torch.testing.assert_close(out, torch.ones(1, 1, dtype=torch.float64, device=device))

    def test_dense_index_literal(self, device):
        res, size = 4, 125  # (4+1)^3 = 125 <= T: dense, row = i + 5 * (j + 5 * k)
        table = torch.arange(size, dtype=torch.float64, device=device).reshape(1, size, 1)
        x = torch.tensor([[1 / 4, 3 / 4, 2 / 4], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]], dtype=torch.float64, device=device)
        out = hash_encode(x, table, [res])[:, 0]
        expected = torch.tensor([1 + 5 * (3 + 5 * 2), 124, 0], dtype=torch.float64, device=device)
        torch.testing.assert_close(out, expected)

    def test_interpolation_is_trilinear(self, device):
        # a dense table holding a linear function of the vertex coordinates is reproduced exactly
        res = 8
        ijk = torch.stack(torch.meshgrid(*[torch.arange(res + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
        # dense row order: i + (R+1) * (j + (R+1) * k) -> build the table in that order
        rows = ijk[:, 0] + (res + 1) * (ijk[:, 1] + (res + 1) * ijk[:, 2])
        coeff = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
        table = torch.zeros(1, (res + 1) ** 3, 1, dtype=torch.float64)
        table[0, rows, 0] = (ijk.double() / res) @ coeff
        table = table.to(device)
        x = _points(200, device, torch.float64, lo=0.0, hi=1.0)
        torch.testing.assert_close(hash_encode(x, table, [res])[:, 0], x @ coeff.to(device))

    def test_outside_points_are_clamped(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        x = _points(500, device, lo=-2.0, hi=3.0)
        x[0] = torch.tensor([float("inf"), -float("inf"), 0.5])
        torch.testing.assert_close(hash_encode(x, table, SMALL_RES), hash_encode(x.clamp(0, 1), table, SMALL_RES))

    def test_continuous_across_cell_boundaries(self, device):
        # move one coordinate across a cell boundary of every level: the jump must be O(step)
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device, torch.float64)
        base = _points(64, device, torch.float64, lo=0.0, hi=1.0)
        step = 1e-9
        for res in SMALL_RES:
            for axis in range(3):
                k = torch.randint(1, res, (64,), generator=torch.Generator().manual_seed(res + axis))
                edge = k.to(device, torch.float64) / res
                lo, hi = base.clone(), base.clone()
                lo[:, axis], hi[:, axis] = edge - step, edge + step
                jump = (hash_encode(hi, table, SMALL_RES) - hash_encode(lo, table, SMALL_RES)).abs().max()
                # |d out / dx| <= 2 * R_max * max|table|: at most ~ 2 * 33 * 1 * 2 step
                assert jump < 200 * step, (res, axis, float(jump))

    def test_deterministic(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        x = _points(2000, device)
        assert torch.equal(hash_encode(x, table, SMALL_RES), hash_encode(x, table, SMALL_RES))

    def test_empty_and_noncontiguous(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        out = hash_encode(torch.zeros(0, 3, device=device), table, SMALL_RES)
        assert out.shape == (0, len(SMALL_RES) * SMALL_F)
        x_3xn = _points(300, device).t().contiguous()
        x_view = x_3xn.t()  # non-contiguous [N, 3]
        assert not x_view.is_contiguous()
        torch.testing.assert_close(hash_encode(x_view, table, SMALL_RES), hash_encode_ref(x_view, table, SMALL_RES))

    def test_resolutions_as_tensor(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        x = _points(100, device)
        ref = hash_encode(x, table, SMALL_RES)
        torch.testing.assert_close(hash_encode(x, table, torch.tensor(SMALL_RES, device=device)), ref)
        torch.testing.assert_close(hash_encode(x, table, torch.tensor(SMALL_RES, dtype=torch.float32)), ref)

    def test_torch_backend(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        x = _points(100, device)
        torch.testing.assert_close(
            hash_encode(x, table, SMALL_RES, backend="torch"), hash_encode(x, table, SMALL_RES)
        )


def _grads(fn, x, table, cot):
    x = x.clone().requires_grad_(True)
    table = table.clone().requires_grad_(True)
    out = fn(x, table, SMALL_RES)
    return torch.autograd.grad((out * cot).sum(), (x, table))


@pytest.mark.parametrize("device", DEVICES)
class TestBackward:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_matches_reference(self, device, dtype):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device, dtype)
        x = _points(2000, device, dtype)
        cot = torch.randn(2000, len(SMALL_RES) * SMALL_F, generator=torch.Generator().manual_seed(3)).to(device, dtype)
        gx, gt = _grads(hash_encode, x, table, cot)
        rx, rt = _grads(hash_encode_ref, x, table, cot)
        tol = dict(rtol=1e-4, atol=1e-4) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(gt, rt, **tol)
        # x grads are O(R * |table|): compare relative to their scale
        torch.testing.assert_close(gx, rx, **tol)
        inside = ((x >= 0) & (x <= 1))
        assert torch.all(gx[~inside] == 0) and gx[inside].abs().max() > 1.0

    def test_on_faces_and_vertices_of_the_grid(self, device):
        # x = 0 and x = 1 exactly (the last cell, t = 1) and points on grid vertices of every level
        g = torch.Generator().manual_seed(4)
        faces = torch.randint(0, 2, (200, 3), generator=g).double()
        mixed = torch.where(torch.rand(200, 3, generator=g) < 0.5, faces, torch.rand(200, 3, generator=g))
        on_vertex = torch.randint(0, 4, (100, 3), generator=g).double() / 3  # vertices of the R=3, 9 levels
        x = torch.cat([faces, mixed, on_vertex]).to(device)
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device, torch.float64)
        cot = torch.randn(x.shape[0], len(SMALL_RES) * SMALL_F, generator=g, dtype=torch.float64).to(device)
        torch.testing.assert_close(hash_encode(x, table, SMALL_RES), hash_encode_ref(x, table, SMALL_RES))
        gx, gt = _grads(hash_encode, x, table, cot)
        rx, rt = _grads(hash_encode_ref, x, table, cot)
        torch.testing.assert_close(gt, rt)
        torch.testing.assert_close(gx, rx)

    @pytest.mark.parametrize("levels_per_thread", [1, 2, None])
    def test_level_chunking(self, device, levels_per_thread, monkeypatch):
        # the launch splits the levels into chunks per thread (device-dependent): any split is the same op
        import havefun.texture.hashgrid as hg

        monkeypatch.setitem(hg._LEVELS_PER_THREAD, torch.device(device).type, levels_per_thread)
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device, torch.float64)
        x = _points(500, device, torch.float64)
        g = torch.Generator().manual_seed(6)
        cot = torch.randn(500, len(SMALL_RES) * SMALL_F, generator=g, dtype=torch.float64).to(device)
        torch.testing.assert_close(hash_encode(x, table, SMALL_RES), hash_encode_ref(x, table, SMALL_RES))
        for a, b in zip(_grads(hash_encode, x, table, cot), _grads(hash_encode_ref, x, table, cot)):
            torch.testing.assert_close(a, b)

    def test_needs_input_grad(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device).requires_grad_(True)
        x = _points(100, device)
        hash_encode(x, table, SMALL_RES).sum().backward()
        assert x.grad is None and table.grad is not None and table.grad.abs().sum() > 0
        table_only = table.grad.clone()
        # x only
        table2 = table.detach()
        x2 = x.clone().requires_grad_(True)
        (gx,) = torch.autograd.grad(hash_encode(x2, table2, SMALL_RES).sum(), (x2,))
        assert gx.shape == (100, 3) and gx.abs().sum() > 0
        # both: same table grad as without the x grad
        table.grad = None
        hash_encode(x2, table, SMALL_RES).sum().backward()
        torch.testing.assert_close(table.grad, table_only)
        torch.testing.assert_close(x2.grad, gx)

    def test_gradcheck_float64(self, device):
        res = [2, 3, 7]  # T = 64: (2+1)^3 = 27 and (3+1)^3 = 64 dense, (7+1)^3 = 512 hashed
        table = _table(3, 64, 2, device, torch.float64).requires_grad_(True)
        x = _points(6, device, torch.float64, lo=-0.2, hi=1.2).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda a, b: hash_encode(a, b, res), (x, table), eps=1e-6, atol=1e-5)

    def test_backward_deterministic(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device)
        x = _points(2000, device)
        cot = torch.randn(2000, len(SMALL_RES) * SMALL_F, generator=torch.Generator().manual_seed(3)).to(device)
        a = _grads(hash_encode, x, table, cot)
        b = _grads(hash_encode, x, table, cot)
        for u, v in zip(a, b):
            if device == "cpu":
                assert torch.equal(u, v)
            else:  # float atomics: the order of additions may vary
                torch.testing.assert_close(u, v, rtol=1e-5, atol=1e-5)

    def test_empty_backward(self, device):
        table = _table(len(SMALL_RES), SMALL_T, SMALL_F, device).requires_grad_(True)
        x = torch.zeros(0, 3, device=device, requires_grad=True)
        hash_encode(x, table, SMALL_RES).sum().backward()
        assert torch.equal(table.grad, torch.zeros_like(table)) and x.grad.shape == (0, 3)


class TestBadInputs:
    table = _table(len(SMALL_RES), SMALL_T, SMALL_F, "cpu")

    @pytest.mark.parametrize(
        "x, match",
        [
            (
                torch.zeros(10, 2),
                r"x must be a float32 or float64 tensor of shape \[N, 3\], got torch.float32 \(10, 2\)",
            ),
            (torch.zeros(10, 3, dtype=torch.int64), r"x must be .* got torch.int64 \(10, 3\)"),
            (torch.zeros(3), r"x must be .* shape \[N, 3\], got torch.float32 \(3,\)"),
            (torch.zeros(4, 3, dtype=torch.float64), "x and table must have the same dtype"),
            (torch.zeros(4, 3, device="meta"), "x and table must be on the same device"),
        ],
    )
    def test_bad_x(self, x, match):
        with pytest.raises(ValueError, match=r"hash_encode\(\): " + match):
            hash_encode(x, self.table, SMALL_RES)

    def test_nan(self):
        x = torch.rand(10, 3)
        x[3, 1] = float("nan")
        with pytest.raises(ValueError, match=r"hash_encode\(\): x contains NaN \(1 of 10 points\)"):
            hash_encode(x, self.table, SMALL_RES)
        # unchecked NaN never reads out of bounds: it is treated as 0
        out = hash_encode(x, self.table, SMALL_RES, check_nan=False)
        x0 = x.clone()
        x0[3, 1] = 0.0
        torch.testing.assert_close(out, hash_encode(x0, self.table, SMALL_RES))

    def test_not_tensors(self):
        with pytest.raises(TypeError, match="x must be a torch.Tensor, got list"):
            hash_encode([[0.0, 0.0, 0.0]], self.table, SMALL_RES)
        with pytest.raises(TypeError, match="table must be a torch.Tensor, got ndarray"):
            hash_encode(torch.zeros(1, 3), self.table.numpy(), SMALL_RES)

    @pytest.mark.parametrize(
        "table, match",
        [
            (torch.zeros(5, 10), r"table must be a float32 or float64 tensor of shape \[L, T, F\].* \(5, 10\)"),
            (torch.zeros(5, 0, 2), r"got torch.float32 \(5, 0, 2\)"),
            (torch.zeros(5, 10, 2, dtype=torch.float16), r"got torch.float16"),
        ],
    )
    def test_bad_table(self, table, match):
        with pytest.raises(ValueError, match=match):
            hash_encode(torch.zeros(4, 3), table, SMALL_RES)

    @pytest.mark.parametrize(
        "res, match",
        [
            ([3, 5, 9], r"one entry per table level \(L=5\), got 3"),
            ([3, 5, 9, 17, 0], "resolutions must be positive integers"),
            ([3, 5, 9, 17, 2.5], "resolutions must be positive integers"),
            (torch.ones(5, 2, dtype=torch.int32), r"resolutions must be a 1-D int or float tensor of length L=5"),
            (7, "resolutions must be a sequence or 1-D tensor"),
        ],
    )
    def test_bad_resolutions(self, res, match):
        with pytest.raises((ValueError, TypeError), match=match):
            hash_encode(torch.zeros(4, 3), self.table, res)

    def test_bad_backend(self):
        with pytest.raises(ValueError, match="backend must be 'warp' or 'torch', got 'cuda'"):
            hash_encode(torch.zeros(4, 3), self.table, SMALL_RES, backend="cuda")
