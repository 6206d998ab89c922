"""Shape refinement on the photos' masks (havefun.shape_refine): recovery of a known shape error,
the identity at zero steps, argument errors, and the reconstruction loop with it (meta, resume)."""

import json

import pytest
import torch

from havefun.body import load_model
from havefun.render import render_mesh
from havefun.render.camera import orbit_cameras
from havefun.shape_refine import refine_shape

pytest.importorskip("anny")


def _views(model, shape, n=4, res=64):
    pose = torch.zeros(n, model.num_joints, 3)
    with torch.no_grad():
        c = model(pose[:1], shape=shape[None]).vertices[0].mean(0)
    transl = (-c).expand(n, 3).contiguous()
    cams = orbit_cameras(n, 0.6, polar_deg=70.0, start_azimuth_deg=20.0, fov_y_deg=30.0, width=res, height=res)
    with torch.no_grad():
        v = model(pose, shape=shape[None].expand(n, -1), transl=transl).vertices
        mask = render_mesh(v, model.faces.int(), cams).mask
    return {"pose": pose, "transl": transl, "expression": torch.zeros(n, 0), "cameras": cams, "mask": mask}


def test_recovers_a_known_shape_error_from_masks():
    """A shape 0.15 off in two parameters, refined on four true silhouettes: the posed surface's
    error to the truth and the mask term both fall by more than half."""
    model = load_model("hand")
    true = model.shape_default.clone()
    tgt = _views(model, true)
    est = true.clone()
    est[4] += 0.15  # height
    est[3] -= 0.15  # weight
    new, info = refine_shape(model, est, tgt, steps=80, lr=0.01)

    def err(s):
        with torch.no_grad():
            a = model(tgt["pose"][:1], shape=s[None], transl=tgt["transl"][:1]).vertices
            b = model(tgt["pose"][:1], shape=true[None], transl=tgt["transl"][:1]).vertices
        return float((a - b).norm(dim=-1).mean())

    assert err(new) < 0.5 * err(est), (err(est), err(new))
    assert info["mask_after"] < 0.5 * info["mask_before"]
    assert info["steps"] == 80 and len(info["change"]) == model.num_shape and info["change_rms"] > 0
    lo, hi = model.shape_range
    assert float(new.min()) >= lo and float(new.max()) <= hi


def test_zero_steps_is_the_estimate_and_bad_arguments_raise():
    model = load_model("hand")
    s = model.shape_default.clone()
    tgt = _views(model, s, n=1, res=16)
    new, info = refine_shape(model, s, tgt, steps=0, lr=0.01)
    assert torch.equal(new, s) and info == {}
    with pytest.raises(ValueError, match="steps must be >= 0 and lr > 0"):
        refine_shape(model, s, tgt, steps=-1, lr=0.01)
    with pytest.raises(ValueError, match="steps must be >= 0 and lr > 0"):
        refine_shape(model, s, tgt, steps=2, lr=0.0)


def test_reconstruction_with_shape_refinement(tmp_path):
    from reconstruct_helpers import reconstruct_config as _cfg
    from havefun.config import validate_reconstruct
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
    from havefun.reconstruct import reconstruct

    cfg = BenchmarkConfig(kind="hand", resolution=48, supersample=1, n_train=2, n_eval=2, texture_resolution=64, noise=NoiseConfig(level=1.0))
    subj = generate_subject(load_model("hand"), "hand", 31, tmp_path / "hand", cfg)
    est = json.loads((subj / "subject.json").read_text())["shape"]
    over = ("optim.shape_steps=5", "optim.lr_shape=0.02", "optim.iterations=4", "optim.checkpoint_every=2")
    a = reconstruct(_cfg(subj, tmp_path / "a", *over))
    meta = json.loads((a / "meta.json").read_text())
    sr = meta["shape_refinement"]
    assert sr["steps"] == 5 and sr["change_rms"] > 0
    shape_a = torch.load(a / "avatar.pt", weights_only=False)["shape"].reshape(-1)
    torch.testing.assert_close(shape_a, torch.tensor(est) + torch.tensor(sr["change"]), atol=1e-5, rtol=0)
    # killed after 2 steps and resumed: the run goes on with the shape it was built with
    reconstruct(_cfg(subj, tmp_path / "b", *over, "stop_after=2"))
    b = reconstruct(_cfg(subj, tmp_path / "b", *over))
    torch.testing.assert_close(torch.load(b / "avatar.pt", weights_only=False)["shape"].reshape(-1), shape_a)
    srb = json.loads((b / "meta.json").read_text())["shape_refinement"]
    assert srb["change"] == pytest.approx(sr["change"]) and srb["mask_after"] == pytest.approx(sr["mask_after"])
    # off by default: the estimate as given
    c = reconstruct(_cfg(subj, tmp_path / "c", "optim.iterations=2"))
    assert json.loads((c / "meta.json").read_text())["shape_refinement"] is None
    torch.testing.assert_close(torch.load(c / "avatar.pt", weights_only=False)["shape"].reshape(-1), torch.tensor(est))
    with pytest.raises(Exception, match="optim.shape_steps must be >= 0"):
        validate_reconstruct(_cfg(subj, tmp_path / "d", "optim.shape_steps=-1"))
