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


# ------------------------------------------------------------------------------------------ Zero123's framing and units
def _box_image(H=64, box=(8, 30, 12, 22), colour=(1.0, 0.0, 0.0)):
    """A white image with a coloured box (rows y0:y1, cols x0:x1) and its mask."""
    y0, y1, x0, x1 = box
    rgb = torch.ones(1, H, H, 3)
    mask = torch.zeros(1, H, H, 1)
    rgb[0, y0:y1, x0:x1] = torch.tensor(colour)
    mask[0, y0:y1, x0:x1] = 1.0
    return rgb, mask


def _fg_box(img, thr=0.5):
    fg = (img[0] < thr).any(-1)  # not white
    ys, xs = torch.nonzero(fg, as_tuple=True)
    return ys.min().item(), ys.max().item() + 1, xs.min().item(), xs.max().item() + 1


def test_recenter_reference_frames_like_zero123():
    """The foreground's box is centred, its longer side 200/256 of the frame, on white (Zero123's
    load_and_preprocess); frame_scale is the magnification relative to the frame."""
    from havefun.guidance.zero123 import ZERO123_FOREGROUND, recenter_reference

    rgb, mask = _box_image(64, box=(8, 30, 12, 22))  # 22 tall, 10 wide, off centre
    out, scale = recenter_reference(rgb, mask, size=128)
    assert out.shape == (1, 128, 128, 3)
    y0, y1, x0, x1 = _fg_box(out)
    assert abs((y1 - y0) - ZERO123_FOREGROUND * 128) <= 2 and abs((x1 - x0) - 10 / 22 * ZERO123_FOREGROUND * 128) <= 2
    assert abs((y0 + y1) / 2 - 64) <= 1 and abs((x0 + x1) / 2 - 64) <= 1
    assert torch.allclose(out[0, :4], torch.ones(4, 128, 3))  # white background
    assert out[0, 64, 64].tolist() == pytest.approx([1.0, 0.0, 0.0], abs=1e-3)
    assert scale.tolist() == pytest.approx([ZERO123_FOREGROUND * 64 / 22])
    # an empty mask leaves the image as it is
    out2, scale2 = recenter_reference(rgb, torch.zeros_like(mask), size=64)
    assert scale2.tolist() == [1.0]
    with pytest.raises(ValueError, match="mask must be"):
        recenter_reference(rgb, mask[:, :32])


def test_reference_encoding_with_masks_is_recentred(tiny_prior):
    from havefun.guidance.zero123 import recenter_reference

    rgb, mask = _box_image(64)
    rgb2, mask2 = _box_image(64, box=(20, 40, 20, 50), colour=(0.0, 0.3, 1.0))
    rgb, mask = torch.cat([rgb, rgb2]), torch.cat([mask, mask2])
    cond = tiny_prior.encode_reference(rgb, mask=mask)
    framed, scale = recenter_reference(rgb, mask, tiny_prior.resolution)
    ref = tiny_prior.encode_reference(framed)
    torch.testing.assert_close(cond.ref_latent, ref.ref_latent)
    torch.testing.assert_close(cond.clip_embed, ref.clip_embed)
    torch.testing.assert_close(cond.frame_scale, scale)
    assert ref.frame_scale.tolist() == [1.0, 1.0]  # not re-centred: no magnification
    torch.testing.assert_close(cond[[1]].frame_scale, scale[1:])


def test_delta_radius_is_in_zero123_units(tiny_prior):
    """ΔR = (Δpolar, sin Δaz, cos Δaz, Δradius) with Δradius = 1.40 (r_novel / r_ref - 1): the
    re-centred reference sits at 1.40 Zero123 units (a unit object filling 200/256 of a 49.1° view)."""
    import math

    from havefun.guidance.zero123 import ZERO123_FOV_DEG, ZERO123_REF_RADIUS

    assert ZERO123_FOV_DEG == pytest.approx(49.13, abs=0.01)
    assert ZERO123_REF_RADIUS == pytest.approx(1.400, abs=1e-3)
    assert tiny_prior.radius_mode == "relative" and tiny_prior.radius_unit == ZERO123_REF_RADIUS
    dv = relative_view(90.0, 30.0, 3.0, 80.0, 75.0, 3.3, radius_mode=tiny_prior.radius_mode, radius_scale=tiny_prior.radius_unit)
    assert dv[0].tolist() == pytest.approx([math.radians(-10.0), math.sin(math.radians(45.0)), math.cos(math.radians(45.0)),
                                            ZERO123_REF_RADIUS * 0.1], abs=1e-6)


def test_zero123_in_the_reconstruction_loop(tiny_ckpt, tmp_path, monkeypatch):
    """guidance=zero123 with a checkpoint folder: the references are re-framed, each novel view is
    rendered with its reference's framing (focal × frame_scale) and SDS enters the loss."""
    import csv
    import math

    from hydra import compose, initialize_config_dir

    from havefun.avatar import Avatar
    from havefun.body import load_model
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
    from havefun.guidance import driver as D
    from havefun.reconstruct import reconstruct

    subj = generate_subject(load_model("hand"), "hand", 21, tmp_path / "hand",
                            BenchmarkConfig(kind="hand", resolution=48, supersample=1, n_train=2, n_eval=1,
                                            texture_resolution=64, noise=NoiseConfig(level=0.0)))
    from omegaconf import OmegaConf

    from tests.conftest import ROOT

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subj}", f"out_dir={tmp_path / 'run'}", "subject=hand", "preset=test",
                                                "data.shots=2", "progress=false", "optim.iterations=4", "guidance=zero123",
                                                f"guidance.checkpoint={tiny_ckpt}", "guidance.resolution=32"])
    seen = {}
    real_step = D.SDSDriver.step
    real_render = Avatar.render

    def spy_step(self, avatar, mesh, tgt, step, total, gen):
        seen["scale"] = self.frame_scale.clone()
        seen["fov_ref"] = self._fov

        def spy_render(cams, *a, **k):
            if cams.width == 32:
                seen["K"] = cams.K.detach().cpu().clone()
            return real_render(avatar, cams, *a, **k)

        monkeypatch.setattr(avatar, "render", spy_render)
        try:
            return real_step(self, avatar, mesh, tgt, step, total, gen)
        finally:
            monkeypatch.delattr(avatar, "render")

    monkeypatch.setattr(D.SDSDriver, "step", spy_step)
    run = reconstruct(OmegaConf.to_object(cfg))
    rows = list(csv.DictReader(open(run / "losses.csv")))
    assert rows and all(float(r["sds"]) != 0.0 and math.isfinite(float(r["sds"])) for r in rows)
    scale = seen["scale"]
    assert scale.shape == (2,) and bool((scale > 1.0).all())  # the subject is magnified to 200/256 of the frame
    fy_ref = 0.5 * 32 / math.tan(math.radians(seen["fov_ref"]) / 2)
    torch.testing.assert_close(seen["K"][:, 1, 1], fy_ref * scale, rtol=1e-4, atol=1e-3)


def test_workflow_selects_zero123(snakemake_tiny, tiny_ckpt, tmp_path):
    """guidance: {backend: zero123, checkpoint: FOLDER}: the guided runs load that folder (an input of
    the job), and no own prior is trained."""
    cfg = tmp_path / "zero123.yaml"
    cfg.write_text(f"guidance:\n  backend: zero123\n  checkpoint: {tiny_ckpt}\ntables:\n  comparison: false\n  ablation_hand: true\n"
                   "  ablation_normal_depth: false\nanimate_shots: []\n")
    r = snakemake_tiny.run(tmp_path / "wd", "-n", "-p", "--configfile", str(cfg), timeout=300)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    assert "'guidance=zero123'" in out and f"'guidance.checkpoint={tiny_ckpt}'" in out
    assert "train_prior" not in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("guidance:\n  backend: zero123\ntables:\n  ablation_hand: true\n")
    r = snakemake_tiny.run(tmp_path / "wd", "-n", "--configfile", str(bad), timeout=300)
    assert r.returncode != 0 and "needs checkpoint" in (r.stdout + r.stderr)
