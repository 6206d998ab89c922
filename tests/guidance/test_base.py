"""SDS core, configuration, λ defaults, relative viewpoints and novel-view sampling (havefun.guidance.base)."""

import math

import numpy as np
import pytest
import torch

from havefun.guidance import (
    GraphedForward,
    GuidanceConfig,
    default_lambda_sds,
    make_prior,
    relative_view,
    sample_novel_views,
    sample_timesteps,
    score_distillation,
    sds_weight,
)
from havefun.guidance.base import to_bchw

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


# ------------------------------------------------------------------------------------------ λ and config
def test_default_lambda_sds_paper_values():
    assert default_lambda_sds(2) == 0.05
    assert default_lambda_sds(4) == 0.01
    assert default_lambda_sds(8) == 0.01
    assert default_lambda_sds(1) == 0.05 and default_lambda_sds(3) == 0.05 and default_lambda_sds(6) == 0.01
    for bad in (0, -1, 2.5, True, "2"):
        with pytest.raises(ValueError, match="default_lambda_sds"):
            default_lambda_sds(bad)


def test_guidance_config_lambda_and_validation():
    assert GuidanceConfig().lambda_for(2) == 0.0  # backend none
    own = GuidanceConfig(backend="own", checkpoint="x.pt")
    assert own.lambda_for(2) == 0.05 and own.lambda_for(4) == 0.01
    with pytest.raises(TypeError):  # one λ_sds: loss.lambda_sds (the driver's lambda_sds argument)
        GuidanceConfig(backend="own", checkpoint="x.pt", lambda_sds=1.0)
    with pytest.raises(ValueError, match="backend"):
        GuidanceConfig(backend="sd")
    with pytest.raises(ValueError, match="needs a checkpoint"):
        GuidanceConfig(backend="zero123")
    with pytest.raises(ValueError, match="t_min < t_max"):
        GuidanceConfig(t_min=0.5, t_max=0.4)
    with pytest.raises(ValueError, match="weighting"):
        GuidanceConfig(weighting="snr")
    with pytest.raises(ValueError, match="polar"):
        GuidanceConfig(polar_min_deg=100, polar_max_deg=90)
    with pytest.raises(ValueError, match="every_k"):
        GuidanceConfig(every_k=0)
    with pytest.raises(ValueError, match="reduction must be one of"):
        GuidanceConfig(reduction="max")
    assert GuidanceConfig().reduction == "mean"
    assert make_prior(GuidanceConfig()) is None


def test_t_range_annealing():
    cfg = GuidanceConfig(t_min=0.02, t_max=0.98, t_max_final=0.5, anneal_start=0.0, anneal_end=0.5)
    assert cfg.t_range_at(0, 100) == (0.02, 0.98)
    lo, hi = cfg.t_range_at(25, 100)
    assert lo == 0.02 and hi == pytest.approx(0.74)
    assert cfg.t_range_at(50, 100)[1] == pytest.approx(0.5)
    assert cfg.t_range_at(100, 100)[1] == pytest.approx(0.5)
    flat = GuidanceConfig(t_max_final=0.98)
    assert flat.t_range_at(70, 100) == (0.02, 0.98)
    assert [s for s in range(7) if GuidanceConfig(backend="own", checkpoint="x", every_k=3).active_at(s)] == [0, 3, 6]


# ------------------------------------------------------------------------------------------ views
def _objaverse_T(c_ref: np.ndarray, c_novel: np.ndarray) -> np.ndarray:
    """Zero123's get_T (ldm/data/simple.py) on camera centres in its Blender frame (Z up)."""
    def sph(xyz):
        xy = xyz[0] ** 2 + xyz[1] ** 2
        return np.arctan2(np.sqrt(xy), xyz[2]), np.arctan2(xyz[1], xyz[0]), np.linalg.norm(xyz)

    th_c, az_c, z_c = sph(c_ref)
    th_t, az_t, z_t = sph(c_novel)
    d_az = (az_t - az_c) % (2 * math.pi)
    return np.array([th_t - th_c, math.sin(d_az), math.cos(d_az), z_t - z_c])


def test_relative_view_matches_zero123_get_T_from_camera_centres():
    from havefun.render.camera import spherical_to_cartesian

    rng = np.random.default_rng(0)
    # our world (x, y, z) -> Zero123's Blender frame (x_b, y_b, z_b) = (z, x, y): a proper rotation
    # taking our up (+Y) to its up (+Z); both azimuths are right-handed turns about the up axis.
    to_blender = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    assert np.linalg.det(to_blender) == pytest.approx(1.0)
    for _ in range(20):
        rp, npol = rng.uniform(10, 170, 2)
        ra, na = rng.uniform(-180, 180, 2)
        rr, nr = rng.uniform(1.0, 4.0, 2)
        c_ref = to_blender @ spherical_to_cartesian(rp, ra, rr).double().numpy()
        c_new = to_blender @ spherical_to_cartesian(npol, na, nr).double().numpy()
        dv = relative_view(rp, ra, rr, npol, na, nr)
        np.testing.assert_allclose(dv[0].double().numpy(), _objaverse_T(c_ref, c_new), atol=1e-5)


def test_relative_view_values_and_modes():
    dv = relative_view([90, 90, 60], [0, 170, 0], [3.2, 3.2, 2.0], [90, 90, 90], [90, -170, 0], [3.2, 3.0, 3.0])
    assert dv.shape == (3, 4) and dv.dtype == torch.float32
    torch.testing.assert_close(dv[0], torch.tensor([0.0, 1.0, 0.0, 0.0]), atol=1e-6, rtol=0)
    # 170 -> -170 is a +20 degree turn
    torch.testing.assert_close(dv[1], torch.tensor([0.0, math.sin(math.radians(20)), math.cos(math.radians(20)), -0.2]), atol=1e-6, rtol=0)
    assert dv[2, 0].item() == pytest.approx(math.radians(30))
    rel = relative_view(90, 0, 2.0, 90, 0, 3.0, radius_mode="relative")
    assert rel[0, 3].item() == pytest.approx(0.5)
    assert relative_view(90, 0, 2.0, 90, 0, 3.0, radius_scale=0.5)[0, 3].item() == pytest.approx(0.5)
    with pytest.raises(ValueError, match="radius_mode"):
        relative_view(90, 0, 1, 90, 0, 1, radius_mode="log")
    with pytest.raises(ValueError, match="radii must be positive"):
        relative_view(90, 0, 0.0, 90, 0, 1)
    with pytest.raises(ValueError, match="scalars or \\[N\\]"):
        relative_view([90, 90], 0, 1, [90, 90, 90], 0, 1)


def test_sample_novel_views_ranges_and_pairing():
    from havefun.data.format import View

    cfg = GuidanceConfig(polar_min_deg=60, polar_max_deg=120, azimuth_min_deg=-30, azimuth_max_deg=30,
                         azimuth_relative=True, radius_jitter=0.1)
    refs = [View(90.0, 0.0, 3.2), View(90.0, 180.0, 3.0)]
    polar, az, r = sample_novel_views(refs, 200, np.random.default_rng(0), cfg)
    assert polar.shape == az.shape == r.shape == (200,)
    assert bool(((polar >= 60) & (polar <= 120)).all())
    d0 = az[0::2]
    d1 = torch.remainder(az[1::2], 360.0) - 180.0  # offsets from 180, wrapped
    assert bool((d0.abs() <= 30 + 1e-4).all()) and bool((d1.abs() <= 30 + 1e-4).all())
    assert bool((az > -180).all() and (az <= 180).all())
    assert bool(((r[0::2] >= 3.2 * 0.9 - 1e-5) & (r[0::2] <= 3.2 * 1.1 + 1e-5)).all())
    assert bool(((r[1::2] >= 3.0 * 0.9 - 1e-5) & (r[1::2] <= 3.0 * 1.1 + 1e-5)).all())
    # deterministic, numpy or torch generators, n=None gives one per reference
    a = sample_novel_views(torch.tensor([[90.0, 0.0, 3.2]]), 5, torch.Generator().manual_seed(3), cfg)
    b = sample_novel_views(torch.tensor([[90.0, 0.0, 3.2]]), 5, torch.Generator().manual_seed(3), cfg)
    torch.testing.assert_close(a, b)
    assert sample_novel_views(refs, None, np.random.default_rng(1), cfg)[0].shape == (2,)
    with pytest.raises(ValueError, match="ref_views"):
        sample_novel_views(torch.zeros(2, 2), 3, np.random.default_rng(0), cfg)
    with pytest.raises(TypeError, match="rng"):
        sample_novel_views(refs, 3, 0, cfg)


# ------------------------------------------------------------------------------------------ SDS core
class _FakePrior:
    """ε̂ = A(cond) · z_t + b(cond) (per row), counting calls and rows."""

    def __init__(self, N, C, seed=0):
        g = torch.Generator().manual_seed(seed)
        self.scale_c = torch.rand(N, generator=g) + 0.5
        self.bias_c = torch.randn(N, C, 1, 1, generator=g)
        self.calls = []

    def __call__(self, z_t_in, t_in, cfg):
        self.calls.append((z_t_in.shape[0], cfg))
        N = self.scale_c.shape[0]
        if cfg:
            uncond = 0.3 * z_t_in[:N]
            cond = self.scale_c.view(-1, 1, 1, 1) * z_t_in[N:] + self.bias_c
            return torch.cat([uncond, cond])
        return self.scale_c.view(-1, 1, 1, 1) * z_t_in + self.bias_c


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("weighting", ["sds", "fantasia", "uniform"])
def test_sds_gradient_is_weighted_noise_residual(device, weighting):
    N, C, h = 3, 4, 5
    ac = torch.linspace(0.999, 0.01, 1000)
    z = torch.randn(N, C, h, h, device=device, requires_grad=True)
    fake = _FakePrior(N, C)
    fake.scale_c, fake.bias_c = fake.scale_c.to(device), fake.bias_c.to(device)
    t = torch.tensor([10, 500, 990])
    noise = torch.randn(N, C, h, h)
    s = 3.0
    out = score_distillation(z, fake, ac, guidance_scale=s, weighting=weighting, t=t, noise=noise)
    out["loss"].backward()
    # expected, by hand
    a = ac[t].to(device).view(-1, 1, 1, 1)
    nz = noise.to(device)
    z_t = a.sqrt() * z.detach() + (1 - a).sqrt() * nz
    eps_u = 0.3 * z_t
    eps_c = fake.scale_c.view(-1, 1, 1, 1) * z_t + fake.bias_c
    eps_hat = eps_u + s * (eps_c - eps_u)
    w = {"sds": 1 - a, "fantasia": a.sqrt() * (1 - a), "uniform": torch.ones_like(a)}[weighting]
    g = w * (eps_hat - nz)
    torch.testing.assert_close(out["grad"], g, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(z.grad, g / N, rtol=1e-5, atol=1e-6)  # ∂loss/∂z = g / N
    torch.testing.assert_close(out["loss"], 0.5 * g.pow(2).sum() / N, rtol=1e-5, atol=1e-6)
    assert fake.calls == [(2 * N, True)]  # ONE batched call with 2N rows (uncond first)
    assert out["grad_norm"].item() == pytest.approx(g.norm().item(), rel=1e-5)
    # reduction="mean": the same residual, divided by every element (as a per-pixel-mean loss)
    z2 = z.detach().clone().requires_grad_(True)
    out2 = score_distillation(z2, fake, ac, guidance_scale=s, weighting=weighting, t=t, noise=noise, reduction="mean")
    out2["loss"].backward()
    torch.testing.assert_close(z2.grad, g / z.numel(), rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match="reduction must be one of"):
        score_distillation(z2, fake, ac, t=t, noise=noise, reduction="none")


def test_sds_no_cfg_clip_nan_and_determinism():
    N, C = 2, 3
    ac = torch.linspace(0.99, 0.05, 100)
    fake = _FakePrior(N, C)
    z = torch.randn(N, C, 4, 4, requires_grad=True)
    out = score_distillation(z, fake, ac, guidance_scale=1.0, generator=torch.Generator().manual_seed(0))
    assert fake.calls == [(N, False)]
    assert bool((out["t"] >= 2).all() and (out["t"] <= 98).all())  # int(100 * 0.02) .. int(100 * 0.98)
    again = score_distillation(z, _FakePrior(N, C), ac, guidance_scale=1.0, generator=torch.Generator().manual_seed(0))
    assert out["loss"].item() == again["loss"].item()
    torch.testing.assert_close(out["t"], again["t"])
    clipped = score_distillation(z, _FakePrior(N, C), ac, grad_clip=0.01, generator=torch.Generator().manual_seed(0))
    assert clipped["grad"].abs().max().item() <= 0.01 + 1e-7

    def nan_prior(x, t, cfg):
        return torch.full_like(x, float("nan"))

    bad = score_distillation(z, nan_prior, ac, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(bad["grad"]).all() and torch.isfinite(bad["loss"])


def test_sample_timesteps_and_weights():
    t = sample_timesteps(10000, (0.02, 0.98), 1000, torch.Generator().manual_seed(0))
    assert t.dtype == torch.int64 and t.min().item() == 20 and t.max().item() == 980
    with pytest.raises(ValueError, match="t_range"):
        sample_timesteps(3, (0.5, 0.2), 1000)
    a = torch.tensor([0.25, 0.81])
    torch.testing.assert_close(sds_weight(a, "sds"), 1 - a)
    torch.testing.assert_close(sds_weight(a, "fantasia"), a.sqrt() * (1 - a))
    with pytest.raises(ValueError, match="weighting"):
        sds_weight(a, "snr")


def test_to_bchw_validates_and_resizes():
    x = torch.rand(2, 64, 64, 3, requires_grad=True)
    y = to_bchw(x, 32, "f()")
    assert y.shape == (2, 3, 32, 32) and float(y.detach().min()) >= -1 - 1e-6 and float(y.detach().max()) <= 1 + 1e-6
    y.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    with pytest.raises(ValueError, match="square"):
        to_bchw(torch.rand(1, 32, 48, 3), 32, "f()")
    with pytest.raises(ValueError, match=r"\[N, H, W, 3\]"):
        to_bchw(torch.rand(1, 32, 32, 4), 32, "f()")
    with pytest.raises(ValueError, match="float"):
        to_bchw(torch.zeros(1, 32, 32, 3, dtype=torch.uint8), 32, "f()")


@pytest.mark.parametrize("device", DEVICES)
def test_graphed_forward_matches_eager(device):
    lin = torch.nn.Linear(8, 8).to(device)
    fwd = GraphedForward(lambda x: torch.tanh(lin(x)) * 2)
    for k in range(3):
        x = torch.randn(4, 8, device=device)
        with torch.no_grad():
            torch.testing.assert_close(fwd(x), torch.tanh(lin(x)) * 2)
