"""The project's own prior: network shapes, SDS, checkpoints, training, evaluation metrics."""

import os

import numpy as np
import pytest
import torch

from havefun.guidance import GuidanceConfig, make_prior, relative_view
from havefun.guidance.own_prior import (
    OwnPrior,
    OwnPriorConfig,
    OwnPriorUNet,
    cosine_alphas_cumprod,
    ddim_timesteps,
    load_checkpoint,
    save_checkpoint,
)
from havefun.guidance.train_prior import PriorDataConfig, TrainPriorConfig, diffusion_loss, preset, psnr, ssim

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _tiny(res=16, patch=1, **kw):
    return OwnPriorConfig(resolution=res, base_channels=8, channel_mults=(1, 2), attn_resolutions=(8,), emb_dim=16,
                          heads=2, patch=patch, **kw)


def _randomise(net: torch.nn.Module, seed=0):
    """Re-initialise the zero-initialised output layers so every parameter influences the output."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            if torch.count_nonzero(p) == 0:
                p.copy_(0.05 * torch.randn(p.shape, generator=g))
    return net


def test_cosine_schedule_and_ddim_timesteps():
    a = cosine_alphas_cumprod(1000)
    assert a.shape == (1000,) and bool((a[1:] < a[:-1]).all())
    assert 0.999 < a[0].item() < 1.0 and a[-1].item() < 1e-4
    ts = ddim_timesteps(1000, 20)
    assert ts[0].item() == 999 and ts[-1].item() == 0 and len(ts) == 20
    with pytest.raises(ValueError, match="steps"):
        ddim_timesteps(1000, 0)


class _Oracle(torch.nn.Module):
    """Outputs the exact ε or v of one known clean image ``x0`` (the ideal denoiser)."""

    def __init__(self, x0, alphas_cumprod, prediction):
        super().__init__()
        self.x0, self.a, self.prediction = x0, alphas_cumprod, prediction

    def forward(self, x_t, t, ref, dv, has_ref):
        a = self.a[t].view(-1, 1, 1, 1)
        x0 = self.x0.repeat(x_t.shape[0] // self.x0.shape[0], 1, 1, 1)
        eps = (x_t - a.sqrt() * x0) / (1 - a).sqrt()
        return eps if self.prediction == "eps" else a.sqrt() * eps - (1 - a).sqrt() * x0


@pytest.mark.parametrize("prediction", ["eps", "v"])
def test_ddim_sampler_and_eps_conversion_with_an_oracle(prediction):
    prior = OwnPrior(OwnPriorUNet(_tiny(res=16, prediction=prediction)))
    x0 = torch.rand(2, 3, 16, 16, generator=torch.Generator().manual_seed(0)) * 2 - 1
    prior.net = _Oracle(x0, prior.alphas_cumprod, prediction)
    cond = prior.encode_reference(torch.rand(2, 16, 16, 3))
    for gs in (1.0, 3.0):
        out = prior.sample(cond, torch.zeros(2, 4), steps=10, guidance_scale=gs, generator=torch.Generator().manual_seed(1))
        torch.testing.assert_close(out.permute(0, 3, 1, 2) * 2 - 1, x0, atol=1e-4, rtol=0)
    # predict_eps returns the true noise for either parameterisation
    t = torch.tensor([5, 800])
    noise = torch.randn(2, 3, 16, 16)
    a = prior.alphas_cumprod[t].view(-1, 1, 1, 1)
    x_t = a.sqrt() * x0 + (1 - a).sqrt() * noise
    torch.testing.assert_close(prior.predict_eps(x_t, t, cond, torch.zeros(2, 4), False), noise, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("patch", [1, 2, 4])
def test_unet_forward_backward_shapes(device, patch):
    cfg = _tiny(res=16, patch=patch)
    net = _randomise(OwnPriorUNet(cfg)).to(device)
    B = 3
    x = torch.randn(B, 3, 16, 16, device=device, requires_grad=True)
    ref = torch.randn(B, 3, 16, 16, device=device)
    out = net(x, torch.tensor([0, 500, 999], device=device), ref, torch.randn(B, 4, device=device), torch.ones(B, device=device))
    assert out.shape == (B, 3, 16, 16) and torch.isfinite(out).all()
    out.square().mean().backward()
    assert x.grad.shape == x.shape and torch.isfinite(x.grad).all()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    # a changed reference changes the conditional prediction but not the unconditional one
    ref2 = torch.randn_like(ref)
    with torch.no_grad():
        t = torch.full((B,), 300, device=device)
        c1 = net(x, t, ref, torch.zeros(B, 4, device=device), torch.ones(B, device=device))
        c2 = net(x, t, ref2, torch.zeros(B, 4, device=device), torch.ones(B, device=device))
        assert (c1 - c2).abs().max() > 1e-4


def test_config_validation():
    with pytest.raises(ValueError, match="multiple of"):
        OwnPriorConfig(resolution=30, channel_mults=(1, 2, 2))
    with pytest.raises(ValueError, match="patch"):
        OwnPriorConfig(resolution=64, patch=3)
    with pytest.raises(ValueError, match="prediction"):
        OwnPriorConfig(prediction="x0")
    with pytest.raises(ValueError, match="data.resolution"):
        TrainPriorConfig(data=PriorDataConfig(resolution=32), model=OwnPriorConfig(resolution=64))
    with pytest.raises(ValueError, match="unknown overrides"):
        preset("test", bogus=1)
    with pytest.raises(ValueError, match="kind"):
        PriorDataConfig(kind="face")


def test_training_steps_reduce_the_loss():
    torch.manual_seed(0)
    cfg = _tiny(res=16, patch=2)
    net = OwnPriorUNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    ac = cosine_alphas_cumprod(1000).float()
    g0 = torch.Generator().manual_seed(0)
    ref, tgt = torch.rand(8, 3, 16, 16, generator=g0) * 2 - 1, torch.rand(8, 3, 16, 16, generator=g0) * 2 - 1
    dv = torch.randn(8, 4, generator=g0)
    losses = []
    for step in range(30):
        loss = diffusion_loss(net, ref, tgt, dv, ac, torch.Generator().manual_seed(123), p_uncond=0.1)  # the same batch each step
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


@pytest.fixture()
def tiny_checkpoint(tmp_path):
    net = _randomise(OwnPriorUNet(_tiny(res=16, patch=2)))
    path = save_checkpoint(tmp_path / "prior.pt", net, ema=None, metadata={"note": "test"})
    return path, net


def test_checkpoint_round_trip_and_errors(tiny_checkpoint, tmp_path):
    path, net = tiny_checkpoint
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]  # atomic: no temporary left behind
    net2, meta = load_checkpoint(path)
    assert meta == {"note": "test"}
    args = (torch.randn(2, 3, 16, 16), torch.tensor([3, 700]), torch.randn(2, 3, 16, 16), torch.randn(2, 4), torch.ones(2))
    with torch.no_grad():
        torch.testing.assert_close(net.eval()(*args), net2(*args))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        OwnPrior.from_checkpoint(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a havefun-own-prior checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    prior = make_prior(GuidanceConfig(backend="own", checkpoint=str(path)))
    assert isinstance(prior, OwnPrior) and prior.resolution == 16 and prior.radius_mode == "relative"


@pytest.mark.parametrize("device", DEVICES)
def test_own_sds_gradient_exact_and_batched(tiny_checkpoint, device):
    path, _ = tiny_checkpoint
    prior = OwnPrior.from_checkpoint(path, device=device)
    N = 3
    cond = prior.encode_reference(torch.rand(N, 32, 32, 3, device=device))
    assert cond.ref.shape == (N, 3, 16, 16)
    calls = []
    h = prior.net.register_forward_pre_hook(lambda m, a: calls.append([x.detach().clone() for x in a]))
    render = torch.rand(N, 16, 16, 3, device=device, requires_grad=True)
    dv = relative_view([90.0] * N, 0.0, 3.2, [60.0, 90.0, 120.0], [45.0, 180.0, -90.0], 3.2, radius_mode="relative")
    t = torch.tensor([50, 400, 900])
    noise = torch.randn(N, 3, 16, 16)
    try:
        out = prior.sds(render, cond, dv, guidance_scale=2.5, t=t, noise=noise)
        out["loss"].backward()
    finally:
        h.remove()
    assert len(calls) == 1 and calls[0][0].shape[0] == 2 * N
    x_t, t_in, ref_in, dv_in, has_ref = calls[0]
    assert torch.count_nonzero(ref_in[:N]) == 0 and torch.count_nonzero(dv_in[:N]) == 0
    torch.testing.assert_close(has_ref, torch.tensor([0.0] * N + [1.0] * N, device=device))
    # z = 2 x - 1 at the native resolution, so ∂loss/∂x = 2 g / N
    torch.testing.assert_close(render.grad.permute(0, 3, 1, 2), 2 * out["grad"] / N, rtol=1e-5, atol=1e-6)
    a = prior.alphas_cumprod[t.to(device)]
    torch.testing.assert_close(out["w"], 1 - a)


def test_own_sample_shapes_and_determinism(tiny_checkpoint):
    prior = OwnPrior.from_checkpoint(tiny_checkpoint[0])
    cond = prior.encode_reference(torch.rand(2, 16, 16, 3))
    dv = torch.zeros(2, 4)
    dv[:, 2] = 1
    a = prior.sample(cond, dv, steps=4, guidance_scale=2.0, generator=torch.Generator().manual_seed(0))
    b = prior.sample(cond, dv, steps=4, guidance_scale=2.0, generator=torch.Generator().manual_seed(0))
    assert a.shape == (2, 16, 16, 3) and float(a.min()) >= 0 and float(a.max()) <= 1
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="delta_view"):
        prior.sample(cond, torch.zeros(3, 4))


def test_eval_metrics_are_the_project_metrics():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(2, 24, 24, 3, generator=g)
    b = (a + 0.1 * torch.randn(2, 24, 24, 3, generator=g)).clamp(0, 1)
    mse = (a - b).pow(2).flatten(1).mean(1)
    torch.testing.assert_close(psnr(a, b), -10 * torch.log10(mse))
    assert ssim(a, a).min().item() == pytest.approx(1.0, abs=1e-5) and ssim(a, b).max().item() < 0.99


def test_train_prior_end_to_end_and_resume(tmp_path, monkeypatch):
    """The ``test`` preset: render 2 prior identities (32²), train 4 steps, resume to 6, evaluate."""
    from havefun.guidance.train_prior import evaluate_prior, train_prior

    monkeypatch.setenv("ANNY_CACHE_DIR", os.environ.get("ANNY_CACHE_DIR", "/tmp/anny_cache"))
    cfg = preset("test", kind="hand", out=str(tmp_path / "hand.pt"))
    path = train_prior(cfg)
    net, meta = load_checkpoint(path)
    assert meta["step"] == 4 and meta["data"]["identities"] == [0, 2] and meta["data"]["split"] == "prior"
    assert meta["data"]["groups"] == 4 and len(meta["history"]) == 4 and np.isfinite(meta["final_loss"])
    assert list((tmp_path / "prior_cache").glob("prior_hand_32px_*.npz"))  # the render cache
    path = train_prior(preset("test", kind="hand", out=str(tmp_path / "hand.pt"), steps=6))
    _, meta2 = load_checkpoint(path)
    assert meta2["step"] == 6 and meta2["history"][:4] == meta["history"]  # resumed, not restarted
    res = evaluate_prior(path, n_identities=1, pairs_per_group=2, steps=2, samples=2, out_png=tmp_path / "grid.png",
                         cache_dir=str(tmp_path / "prior_cache"))
    assert res["identities"] == [2, 3] and res["n_pairs"] == 4
    for k in ("psnr_prior", "ssim_prior", "psnr_copy", "ssim_copy", "psnr_prior_mean"):
        assert np.isfinite(res[k])
    import imageio.v2 as imageio

    grid = imageio.imread(tmp_path / "grid.png")
    assert grid.shape == (4 * 32, 4 * 32, 3)
    with pytest.raises(ValueError, match="overlap the training"):
        evaluate_prior(path, n_identities=1, start_index=1)


def test_train_prior_hydra_app_validates_and_runs(tmp_path):
    """The trainer is a Hydra app: a typo or a bad value fails before any work; the test preset trains,
    writes the checkpoint and, with eval=true, the evaluation JSON and grid."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from hydra.errors import ConfigCompositionException
    from omegaconf import OmegaConf

    from havefun.guidance.train_prior import TrainPriorAppConfig, run_app

    ConfigStore.instance().store(name="train_prior_schema", node=TrainPriorAppConfig)
    configs = str(Path(__file__).resolve().parents[2] / "configs")
    out = tmp_path / "hand.pt"
    with initialize_config_dir(version_base="1.3", config_dir=configs):
        with pytest.raises(ConfigCompositionException):
            compose("train_prior", overrides=["kind=hand", f"out={out}", "stepz=3"])  # typo
        with pytest.raises(ConfigCompositionException):
            compose("train_prior", overrides=["kind=hand", f"out={out}", "steps=many"])
        bad = OmegaConf.to_object(compose("train_prior", overrides=["kind=foot", f"out={out}"]))
        cfg = OmegaConf.to_object(compose("train_prior", overrides=[
            "kind=hand", f"out={out}", "prior_preset=test", "eval=true", "eval_identities=1", "eval_steps=2",
            "eval_samples=1", "progress=false", f"cache_dir={tmp_path / 'cache'}"]))
    with pytest.raises(ValueError, match="kind must be 'body' or 'hand'"):
        run_app(bad)
    assert run_app(cfg) == out and out.is_file()
    assert out.with_suffix(".eval.json").is_file() and out.with_suffix(".eval.png").is_file()
