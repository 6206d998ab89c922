"""TextureField: shapes, normalisation, checkpoint round trip, backends, and fitting a colour function."""

import io
import math

import pytest
import torch

from havefun.texture import TextureField, hash_encode, level_resolutions

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

BBOX = ([-1.0, -1.0, -0.5], [1.0, 1.5, 0.5])
SMALL = dict(n_levels=6, base_res=4, max_res=64, log2_hashmap_size=12, n_features=2, hidden=32)


def _field(device="cpu", seed=0, **kw):
    torch.manual_seed(seed)
    return TextureField(*BBOX, **{**SMALL, **kw}).to(device)


def _world_points(n, device, seed=1, margin=0.0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(BBOX[0]), torch.tensor(BBOX[1])
    u = torch.rand(n, 3, generator=g) * (1 + 2 * margin) - margin
    return (lo + u * (hi - lo)).to(device)


def test_default_architecture():
    f = TextureField([-1, -1, -1], [1, 1, 1])
    assert f.table.shape == (16, 2**19, 2) and f.table.dtype == torch.float32
    amax = float(f.table.detach().abs().max())
    assert 0.9e-4 < amax <= 1e-4
    linears = [m for m in f.mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(32, 64), (64, 64), (64, 3)]
    assert sum(isinstance(m, torch.nn.ReLU) for m in f.mlp) == 2
    assert f.resolutions == level_resolutions(16, 16, 2048) and f.resolutions[-1] == 2048
    assert f.config == dict(
        bbox_min=[-1.0, -1.0, -1.0], bbox_max=[1.0, 1.0, 1.0], n_levels=16, base_res=16, max_res=2048,
        log2_hashmap_size=19, n_features=2, hidden=64, n_hidden_layers=2, backend="warp",
    )


@pytest.mark.parametrize("device", DEVICES)
class TestField:
    @pytest.mark.parametrize("lead", [(), (5,), (2, 7)])
    def test_shapes_and_range(self, device, lead):
        f = _field(device)
        p = _world_points(math.prod(lead), device).reshape(*lead, 3)
        rgb = f(p)
        assert rgb.shape == (*lead, 3) and rgb.dtype == torch.float32 and rgb.device.type == device
        assert bool(((rgb > 0) & (rgb < 1)).all())

    def test_matches_manual_composition(self, device):
        f = _field(device)
        with torch.no_grad():
            f.table.uniform_(-1, 1)  # make the encoding matter
        p = _world_points(200, device, margin=0.2)  # some points outside the box: clamped
        lo, hi = torch.tensor(BBOX[0], device=device), torch.tensor(BBOX[1], device=device)
        u = (p - lo) / (hi - lo)
        expected = torch.sigmoid(f.mlp(hash_encode(u, f.table, f.resolutions)))
        torch.testing.assert_close(f(p), expected)
        # outside points take the colour of the nearest box point
        torch.testing.assert_close(f(p), f(torch.minimum(torch.maximum(p, lo), hi)))

    def test_warp_and_torch_backends_agree(self, device):
        fw = _field(device)
        with torch.no_grad():
            fw.table.uniform_(-1, 1)
        ft = TextureField(**{**fw.config, "backend": "torch"}).to(device)
        ft.load_state_dict(fw.state_dict())
        p = _world_points(300, device)
        pw, pt = p.clone().requires_grad_(True), p.clone().requires_grad_(True)
        cot = torch.rand(300, 3, generator=torch.Generator().manual_seed(5)).to(device)
        (fw(pw) * cot).sum().backward()
        (ft(pt) * cot).sum().backward()
        torch.testing.assert_close(fw.table.grad, ft.table.grad, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(fw.mlp[0].weight.grad, ft.mlp[0].weight.grad, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(pw.grad, pt.grad, rtol=1e-4, atol=1e-5)
        assert pw.grad.abs().sum() > 0

    def test_checkpoint_round_trip(self, device):
        f = _field(device)
        with torch.no_grad():
            f.table.uniform_(-1, 1)
        buf = io.BytesIO()
        torch.save({"config": f.config, "state": f.state_dict()}, buf)
        buf.seek(0)
        ckpt = torch.load(buf, map_location=device)
        g = TextureField(**ckpt["config"]).to(device)
        assert set(g.state_dict()) == {"bbox_min", "bbox_max", "table", *(f"mlp.{k}" for k in f.mlp.state_dict())}
        g.load_state_dict(ckpt["state"])
        p = _world_points(100, device)
        assert torch.equal(f(p), g(p))
        h = _field(device, seed=1)  # a different init gives different colours
        with torch.no_grad():
            h.table.uniform_(-1, 1)
        assert not torch.allclose(f(p), h(p))


def _target_rgb(p_nx3):
    # a smooth colour function of position (a few oscillations over the box)
    x, y, z = p_nx3.unbind(-1)
    return torch.stack(
        [
            0.5 + 0.4 * torch.sin(3.0 * x + 1.0 * y),
            0.5 + 0.4 * torch.cos(2.0 * y - 2.0 * z),
            0.5 + 0.4 * torch.sin(2.5 * z + x * y),
        ],
        dim=-1,
    )


def test_fits_a_smooth_colour_function():
    f = _field("cpu", n_levels=8, base_res=4, max_res=64, log2_hashmap_size=14, hidden=64)
    p = _world_points(4096, "cpu", seed=2)
    target = _target_rgb(p)
    p_test = _world_points(1024, "cpu", seed=3)
    target_test = _target_rgb(p_test)
    with torch.no_grad():
        mse0 = float(((f(p_test) - target_test) ** 2).mean())
    opt = torch.optim.Adam(f.parameters(), lr=1e-2, betas=(0.9, 0.99), eps=1e-15)
    n_threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: one thread is fastest, and robust on a busy 2-core machine
    try:
        for _ in range(300):
            opt.zero_grad(set_to_none=True)
            loss = ((f(p) - target) ** 2).mean()
            loss.backward()
            opt.step()
    finally:
        torch.set_num_threads(n_threads)
    with torch.no_grad():
        mse_train = float(((f(p) - target) ** 2).mean())
        mse_test = float(((f(p_test) - target_test) ** 2).mean())
    assert mse_train < mse0 / 10, (mse0, mse_train)
    assert mse_test < mse0 / 10, (mse0, mse_test)  # it generalises between samples, too


class TestBadInputs:
    f = TextureField(*BBOX, **SMALL)

    @pytest.mark.parametrize(
        "points, match",
        [
            (torch.zeros(4, 2), r"points must be a float tensor of shape \[..., 3\], got torch.float32 \(4, 2\)"),
            (torch.zeros(4, 3, dtype=torch.int32), r"points must be .* got torch.int32 \(4, 3\)"),
        ],
    )
    def test_bad_points(self, points, match):
        with pytest.raises(ValueError, match=r"TextureField.forward\(\): " + match):
            self.f(points)

    def test_nan_points(self):
        with pytest.raises(ValueError, match="x contains NaN"):
            self.f(torch.full((2, 3), float("nan")))

    @pytest.mark.parametrize(
        "args, kwargs, match",
        [
            (([0, 0, 0], [1, 1]), {}, "bbox_max must be 3 finite numbers"),
            (([0, 0, 0], [1, 0, 1]), {}, "bbox_max must exceed bbox_min on every axis"),
            (BBOX, dict(n_levels=0), "n_levels must be an int >= 1"),
            (BBOX, dict(hidden=3.5), "hidden must be an int >= 1"),
            (BBOX, dict(base_res=64, max_res=32), "max_res must be >= base_res"),
            (BBOX, dict(log2_hashmap_size=31), "log2_hashmap_size must be <= 30"),
            (BBOX, dict(backend="cuda"), "backend must be 'warp' or 'torch'"),
        ],
    )
    def test_bad_constructor(self, args, kwargs, match):
        with pytest.raises(ValueError, match=r"TextureField\(\): " + match):
            TextureField(*args, **kwargs)
