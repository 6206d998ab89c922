"""The Zero123 backend: a tiny randomly initialised model in the diffusers layout, saved and loaded back."""

import shutil

import pytest
import torch

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

from havefun.guidance import GuidanceConfig, make_prior, relative_view  # noqa: E402
from havefun.guidance.zero123 import Zero123Prior, build_random_zero123, check_zero123_layout, save_zero123_layout  # noqa: E402

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("zero123_tiny") / "ckpt"
    save_zero123_layout(path, build_random_zero123("tiny", seed=0))
    return path


@pytest.fixture(scope="module")
def tiny_prior(tiny_ckpt):
    return Zero123Prior.from_pretrained(tiny_ckpt)


def _views(N):
    return relative_view([90.0] * N, [0.0, 180.0, 45.0][:N], [3.2] * N, [80.0, 100.0, 90.0][:N], [30.0, 0.0, -45.0][:N], [3.3, 3.2, 3.0][:N])


def test_layout_round_trip_and_resolution(tiny_ckpt, tiny_prior):
    files = check_zero123_layout(tiny_ckpt)
    assert files["unet"].name.startswith("diffusion_pytorch_model") and files["feature_extractor"] is not None
    assert tiny_prior.resolution == 32 and tiny_prior.latent_size == 16
    assert tiny_prior.num_train_timesteps == 1000
    assert tiny_prior.cc_projection.in_features == 24 and tiny_prior.cc_projection.out_features == 24
    assert all(not p.requires_grad for p in tiny_prior.parameters())
    # a prior built through the config factory is the same model
    other = make_prior(GuidanceConfig(backend="zero123", checkpoint=str(tiny_ckpt)))
    sd_a, sd_b = tiny_prior.unet.state_dict(), other.unet.state_dict()
    assert all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)


def test_reference_encoding_is_unscaled_posterior_mode(tiny_prior):
    ref = torch.rand(2, 32, 32, 3)
    cond = tiny_prior.encode_reference(ref)
    assert cond.clip_embed.shape == (2, 1, 20) and cond.ref_latent.shape == (2, 4, 16, 16)
    with torch.no_grad():
        mode = tiny_prior.vae.encode(ref.permute(0, 3, 1, 2) * 2 - 1).latent_dist.mode()
    torch.testing.assert_close(cond.ref_latent, mode)  # no scaling factor on the concat input
    sub = cond[[1]]
    torch.testing.assert_close(sub.ref_latent, cond.ref_latent[1:])


@pytest.mark.parametrize("device", DEVICES)
def test_sds_end_to_end_one_batched_call(tiny_prior, device):
    prior = tiny_prior.to(device)
    N = 3
    ref = torch.rand(N, 48, 48, 3, device=device)  # resized to 32 inside
    cond = prior.encode_reference(ref)
    calls = []

    def hook(module, args, kwargs):
        calls.append((args[0].detach().clone(), kwargs["encoder_hidden_states"].detach().clone()))

    h = prior.unet.register_forward_pre_hook(hook, with_kwargs=True)
    try:
        render = torch.rand(N, 32, 32, 3, device=device, requires_grad=True)
        out = prior.sds(render, cond, _views(N).to(device), guidance_scale=3.0, generator=torch.Generator(device).manual_seed(0))
        out["loss"].backward()
    finally:
        h.remove()
    assert len(calls) == 1  # all references in ONE UNet call
    x_in, ctx = calls[0]
    assert x_in.shape == (2 * N, 8, 16, 16) and ctx.shape == (2 * N, 1, 24)
    assert torch.count_nonzero(x_in[:N, 4:]) == 0 and torch.count_nonzero(ctx[:N]) == 0  # unconditional rows
    torch.testing.assert_close(x_in[N:, 4:].float(), cond.ref_latent, atol=1e-3, rtol=1e-3)
    torch.testing.assert_close(x_in[:N, :4], x_in[N:, :4])
    assert render.grad is not None and torch.isfinite(render.grad).all() and render.grad.abs().sum() > 0
    assert torch.isfinite(out["loss"]) and out["t"].shape == (N,)
    if device == "cpu":  # deterministic given the generator
        again = prior.sds(render, cond, _views(N), guidance_scale=3.0, generator=torch.Generator().manual_seed(0))
        assert again["loss"].item() == out["loss"].item()
        torch.testing.assert_close(again["t"], out["t"])
    prior.to("cpu")


def test_sds_gradient_chain_through_vae(tiny_prior):
    """The render receives exactly d(latent)/d(render)^T · g/N (the reparameterisation through the VAE)."""
    N = 2
    cond = tiny_prior.encode_reference(torch.rand(N, 32, 32, 3))
    render = torch.rand(N, 32, 32, 3, requires_grad=True)
    prior = tiny_prior
    prior.latent_sample = False
    try:
        out = prior.sds(render, cond, _views(N), generator=torch.Generator().manual_seed(1))
        (g_render,) = torch.autograd.grad(out["loss"], render)
        z = prior.encode_images(render)
        (expected,) = torch.autograd.grad(z, render, grad_outputs=out["grad"] / N)
    finally:
        prior.latent_sample = True
    torch.testing.assert_close(g_render, expected, rtol=1e-4, atol=1e-7)


def test_sds_input_errors(tiny_prior):
    cond = tiny_prior.encode_reference(torch.rand(2, 32, 32, 3))
    with pytest.raises(ValueError, match="square"):
        tiny_prior.sds(torch.rand(2, 32, 40, 3), cond, _views(2))
    with pytest.raises(ValueError, match="cond holds 2 references but render_rgb has 3"):
        tiny_prior.sds(torch.rand(3, 32, 32, 3), cond, _views(3))
    with pytest.raises(ValueError, match="delta_view must be"):
        tiny_prior.sds(torch.rand(2, 32, 32, 3), cond, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="ref_rgb must be"):
        tiny_prior.encode_reference(torch.rand(2, 3, 32, 32))


def test_missing_parts_are_named(tiny_ckpt, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Zero123Prior.from_pretrained(tmp_path / "nowhere")
    for sub, pattern in (("unet", "subfolder 'unet/'"), ("cc_projection", "subfolder 'cc_projection/'")):
        broken = tmp_path / f"no_{sub}"
        shutil.copytree(tiny_ckpt, broken)
        shutil.rmtree(broken / sub)
        with pytest.raises(FileNotFoundError, match=pattern):
            Zero123Prior.from_pretrained(broken)
    broken = tmp_path / "no_vae_weights"
    shutil.copytree(tiny_ckpt, broken)
    for f in (broken / "vae").glob("diffusion_pytorch_model*"):
        f.unlink()
    with pytest.raises(FileNotFoundError, match="weights in 'vae/'"):
        Zero123Prior.from_pretrained(broken)
    broken = tmp_path / "no_sched"
    shutil.copytree(tiny_ckpt, broken)
    (broken / "scheduler" / "scheduler_config.json").unlink()
    with pytest.raises(FileNotFoundError, match="scheduler/scheduler_config.json"):
        Zero123Prior.from_pretrained(broken)
    # the feature extractor is optional (CLIP's constants are used)
    optional = tmp_path / "no_fe"
    shutil.copytree(tiny_ckpt, optional)
    shutil.rmtree(optional / "feature_extractor")
    assert check_zero123_layout(optional)["feature_extractor"] is None
