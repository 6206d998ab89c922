"""The reconstruction app: outputs, baselines, resume equivalence, guards, config errors; evaluation."""

import json

import pytest
import torch

from havefun.body import load_model
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
from havefun.reconstruct import ReconstructionError, reconstruct
from reconstruct_helpers import reconstruct_config as _cfg


@pytest.fixture(scope="module")
def body_subject(tmp_path_factory):
    cfg = BenchmarkConfig(kind="body", resolution=48, supersample=1, n_train=2, n_eval=2, texture_resolution=64, noise=NoiseConfig(level=1.0))
    return generate_subject(load_model("body"), "body", 22, tmp_path_factory.mktemp("subj") / "body", cfg)


def test_run_outputs_and_evaluation(hand_subject, tmp_path):
    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate

    run = reconstruct(_cfg(hand_subject, tmp_path / "run"))
    for name in ("avatar.pt", "checkpoint.pt", "config.yaml", "losses.csv", "meta.json", "renders/train_views.png"):
        assert (run / name).is_file(), name
    meta = json.loads((run / "meta.json").read_text())
    assert meta["kind"] == "hand" and meta["shots"] == 2 and meta["perceptual"]["name"] == "ssim"  # the test preset's
    mesh = meta["mesh"]  # topology of the extracted avatar (havefun.geometry.meshstats)
    for key in ("verts", "faces", "components", "largest_component_face_share", "boundary_edges", "nonmanifold_edges", "watertight", "genus", "unseen_share"):
        assert key in mesh, key
    assert mesh["components"] >= 1 and mesh["faces"] > 0 and 0.0 <= mesh["unseen_share"] <= 1.0
    assert mesh["boundary_edges"] == 0 and mesh["watertight"]  # marching tets gives closed surfaces
    rows = (run / "losses.csv").read_text().splitlines()
    assert rows[0].startswith("step,total") and len(rows) == 1 + 6  # log_every 1
    assert "lap" in rows[0]  # the hand's Laplacian normal loss is on
    m = evaluate(EvaluateConfig(run_dir=str(run)))
    assert m["n_views"] == 3 and 5.0 < m["psnr"]["mean"] < 100.0 and 0 < m["ssim"]["mean"] <= 1
    assert (run / "eval" / "metrics.json").is_file() and (run / "eval" / "eval_grid.png").is_file()
    saved = json.loads((run / "eval" / "metrics.json").read_text())
    assert saved["metrics"]["lpips"]["mean"] is None or saved["metrics"]["lpips"]["mean"] >= 0
    # geometry against the subject's true surface (gt/mesh.npz), at the top level where the tables read it
    geo = saved["metrics"]
    assert 0 <= geo["chamfer_to_gt_cm"] < 10 and 0 <= geo["chamfer_from_gt_cm"] < 10
    assert geo["chamfer_cm"] == pytest.approx((geo["chamfer_to_gt_cm"] + geo["chamfer_from_gt_cm"]) / 2)
    assert 0 <= geo["fscore_1cm"] <= geo["fscore_2cm"] <= 1 and 0 < geo["normal_consistency"] <= 1
    assert geo["geometry"]["n_points"] == 30000 and geo["geometry"]["gt_mesh"]["faces"] > 0
    assert saved["meta"]["mesh"] == mesh  # evaluate carries the reconstruction's mesh statistics


def test_lpips_perceptual_kind_recorded(hand_subject, tmp_path):
    """The default preset's perceptual term (LPIPS-VGG16, fewer and smaller images) runs in the app and
    is recorded in meta.json; without the weights it is the recorded 1 - SSIM fallback."""
    from havefun import lpips
    from havefun.config import validate_reconstruct

    ok, why = lpips.lpips_status("vgg")
    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=2", "loss.perceptual_kind=lpips_vgg",
                           "loss.perceptual_resolution=32", "loss.perceptual_images=1"))
    p = json.loads((run / "meta.json").read_text())["perceptual"]
    assert p["kind_requested"] == "lpips_vgg"
    if ok:
        assert p["name"] == "lpips-vgg" and p["fallback"] is False
        assert p["lpips"]["net"] == "vgg" and p["lpips"]["resolution"] == 32 and p["lpips"]["images_per_call"] == 1
    else:
        assert p["name"] == "ssim" and p["fallback"] is True and why in p["reason"]
    with pytest.raises(ValueError, match=r"loss.perceptual_kind must be lpips_vgg, lpips_alex or ssim, got 'vgg19'"):
        validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", "loss.perceptual_kind=vgg19"))
    with pytest.raises(ValueError, match=r"loss.perceptual_images must be >= 0 \(0 = off\), got -1"):
        validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", "loss.perceptual_images=-1"))


def test_sdf_residual_band_and_unseen_prior(hand_subject, tmp_path):
    """The SDF stays within the band of the template's, the residual prior is logged, and the
    unseen-vertex weights are 1 where a training view sees the nearest template triangle."""
    from havefun.avatar import Avatar
    from havefun.geometry.sdf import mesh_sdf

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=6", "optim.log_every=1", "model.sdf_band_cells=0.5",
                           "loss.sdf_residual=1.0", "loss.sdf_unseen_weight=10", "optim.lr_sdf=0.5",
                           "model.init_fit_steps=0"))  # the prior is then the template's signed distance itself
    avatar = Avatar.load(run / "avatar.pt")  # a loaded avatar has no sdf_init (Avatar.from_state skips it): recompute it
    surface = avatar.surface  # the template, its wrist capped (model.cap)
    assert surface.num_faces > avatar.template.num_faces
    avatar.dmtet.sdf_init.copy_(mesh_sdf(avatar.dmtet.grid_verts, surface.verts(), surface.faces()))
    r = avatar.dmtet.sdf_residual_cells().detach()
    assert float(r.abs().max()) <= 0.5 + 1e-4 and float(r.abs().max()) > 0
    assert "sdf_residual" in (run / "losses.csv").read_text().splitlines()[0]


def test_sdf_residual_shot_factors(hand_subject, tmp_path):
    """loss.sdf_residual_shot_factors: the prior's weight times the factor at the run's number of views (at 2, 4
    and 8 exactly, log-log between, the ends' beyond), recorded in meta.json and used by the objective; a bad
    list is a config error naming the key."""
    import csv
    import math

    from havefun.config import LossConfig, loss_for_views, sdf_residual_for_shots, validate_reconstruct

    loss = LossConfig(sdf_residual=10.0, sdf_residual_shot_factors=[5.0, 0.3, 0.3])
    assert sdf_residual_for_shots(LossConfig(sdf_residual=10.0), 2) == 10.0  # no factors: sdf_residual at every count
    assert [sdf_residual_for_shots(loss, n) for n in (1, 2, 4, 6, 8)] == pytest.approx([50.0, 50.0, 3.0, 3.0, 3.0])
    w3 = sdf_residual_for_shots(loss, 3)  # log-log between (2, 50) and (4, 3)
    assert w3 == pytest.approx(10 * math.exp(math.log(5) + (math.log(0.3) - math.log(5)) * math.log(1.5) / math.log(2)))
    assert sdf_residual_for_shots(LossConfig(sdf_residual=0.0, sdf_residual_shot_factors=[5.0, 0.3, 0.3]), 2) == 0.0
    resolved = loss_for_views(loss, 3)
    assert resolved.sdf_residual == w3 and resolved.sdf_residual_shot_factors == [] and loss.sdf_residual == 10.0

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=2", "optim.log_every=1",
                           "loss.sdf_residual=2", "loss.sdf_residual_shot_factors=[3.5,1,0.5]"))
    meta = json.loads((run / "meta.json").read_text())
    assert meta["sdf_residual"] == 7.0 and meta["crop_weight"] is None  # the subject's 2 views: 2 × 3.5; a hand: no crops
    plain = reconstruct(_cfg(hand_subject, tmp_path / "plain", "optim.iterations=2", "optim.log_every=1", "loss.sdf_residual=2"))
    # step 1: the SDF after one step is the same in both (the residual and its gradient are 0 at step 0)
    second = [float(list(csv.DictReader((r / "losses.csv").open()))[1]["sdf_residual"]) for r in (run, plain)]
    assert second[1] > 0 and second[0] == pytest.approx(3.5 * second[1], rel=1e-4)
    for bad in ("[2,1]", "[1,0,1]"):
        with pytest.raises(ValueError, match=r"loss.sdf_residual_shot_factors must be empty or three factors > 0 \(at 2, 4, 8 views"):
            validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", f"loss.sdf_residual_shot_factors={bad}"))


def test_grid_shots(hand_subject, tmp_path):
    """model.grid_shots: the grid at 2, 4 and 8 views (the nearest in log(views) between, the ends' beyond), built,
    saved with the avatar and recorded in meta.json; a bad list is a config error naming the key."""
    from havefun.avatar import Avatar
    from havefun.config import ModelConfig, grid_for_views, model_for_views, validate_reconstruct

    m = ModelConfig(grid="48", grid_shots=["64", "48", "32"])
    assert [grid_for_views(m, n) for n in range(1, 11)] == ["64", "64", "48", "48", "48", "32", "32", "32", "32", "32"]
    assert grid_for_views(ModelConfig(grid="48"), 2) == "48"  # no list: model.grid at every count
    resolved = model_for_views(m, 2)
    assert resolved.grid == "64" and resolved.grid_shots == [] and m.grid == "48"

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=2", "model.grid_shots=[24,16,16]"))
    meta = json.loads((run / "meta.json").read_text())
    assert meta["grid"] == "24"  # the subject's 2 views
    av = Avatar.load(run / "avatar.pt")
    assert av.cfg.grid == "24" and max(av.dmtet.res) == 24
    plain = json.loads((reconstruct(_cfg(hand_subject, tmp_path / "plain", "optim.iterations=2")) / "meta.json").read_text())
    assert plain["grid"] == "16"  # the test preset's model.grid
    for bad in ("[24,16]", "[24,16,huge]", "[24,16,0]"):
        with pytest.raises(ValueError, match=r"model.grid_shots must be empty or three grids"):
            validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", f"model.grid_shots={bad}"))


def test_lr_deform_zero_keeps_the_displacement_at_zero(hand_subject, tmp_path):
    """optim.lr_deform=0 (the CPU default's hand): the grid displacement is not trained and stays zero,
    while the SDF moves; a negative rate is a config error naming the key."""
    from havefun.avatar import Avatar
    from havefun.config import validate_reconstruct

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=4", "optim.lr_deform=0", "model.init_fit_steps=0"))
    avatar = Avatar.load(run / "avatar.pt")
    assert float(avatar.dmtet.deform.detach().abs().max()) == 0.0
    fresh = Avatar(avatar.model, avatar.shape, type(avatar.cfg)(**{**avatar.cfg.__dict__}))
    assert float((avatar.dmtet.sdf - fresh.dmtet.sdf).detach().abs().max()) > 0
    run2 = reconstruct(_cfg(hand_subject, tmp_path / "run2", "optim.iterations=4", "model.init_fit_steps=0"))
    assert float(Avatar.load(run2 / "avatar.pt").dmtet.deform.detach().abs().max()) > 0
    with pytest.raises(ValueError, match=r"optim.lr_deform must be >= 0 \(0 = no displacement\), got -0.1"):
        validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", "optim.lr_deform=-0.1"))


def test_losses_decrease(hand_subject, tmp_path):
    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=25", "optim.log_every=1"))
    import csv

    rows = list(csv.DictReader(open(run / "losses.csv")))
    first = sum(float(r["rgb"]) for r in rows[:3]) / 3
    last = sum(float(r["rgb"]) for r in rows[-3:]) / 3
    assert last < 0.8 * first


@pytest.mark.parametrize("method", ["template", "static"])
def test_baselines_run(method, hand_subject, tmp_path):
    run = reconstruct(_cfg(hand_subject, tmp_path / method, f"method={method}"))
    meta = json.loads((run / "meta.json").read_text())
    assert meta["method"] == method
    if method == "template":
        assert meta["mesh"]["verts"] == load_model("hand").num_verts
    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate

    m = evaluate(EvaluateConfig(run_dir=str(run), geometry_points=5000))
    assert m["geometry"]["n_points"] == 5000
    if method == "template":
        # the noise-free hand subject has no off-template geometry: the template in the true shape is
        # its true surface, so the geometry metrics must find (almost) no error
        assert m["chamfer_cm"] < 0.05 and m["fscore_1cm"] == 1.0 and m["normal_consistency"] > 0.99
    else:
        # a subject without a true surface (real photos, or generated before gt/mesh.npz): None and why
        import shutil

        nogt = tmp_path / "nogt"
        shutil.copytree(hand_subject, nogt, ignore=shutil.ignore_patterns("gt"))
        m = evaluate(EvaluateConfig(run_dir=str(run), subject_dir=str(nogt), out_dir=str(tmp_path / "ev2")))
        assert m["chamfer_cm"] is None and m["fscore_2cm"] is None and "no true surface" in m["geometry"]["reason"]


def test_body_with_crops(body_subject, tmp_path):
    """The body's head and hand crops; loss.crop_weight_shot_factors: the crops' weight times the factor at the run's
    number of views (the same interpolation as the SDF prior's), recorded in meta.json and used by the objective."""
    import csv
    import math

    from havefun.config import LossConfig, crop_weight_for_shots, loss_for_views, validate_reconstruct

    run = reconstruct(_cfg(body_subject, tmp_path / "b", "optim.iterations=2", kind="body"))
    header = (run / "losses.csv").read_text().splitlines()[0]
    assert "crop_rgb" in header and "normal" in header and "depth" in header
    assert json.loads((run / "meta.json").read_text())["crop_weight"] == 1.0  # the test preset's, no factors

    loss = LossConfig(crop_weight=0.3, crop_weight_shot_factors=[1 / 3, 1.0, 1.0])
    assert [crop_weight_for_shots(loss, n) for n in (1, 2, 4, 8)] == pytest.approx([0.1, 0.1, 0.3, 0.3])
    assert crop_weight_for_shots(loss, 3) == pytest.approx(0.3 * (1 / 3) ** (1 - math.log2(1.5)))
    resolved = loss_for_views(loss, 2)
    assert resolved.crop_weight == pytest.approx(0.1) and resolved.crop_weight_shot_factors == [] and loss.crop_weight == 0.3

    # the subject's 2 views: 0.5 × 0.4 = the plain run's 0.2, so the logged crop terms agree (the other terms too)
    f = reconstruct(_cfg(body_subject, tmp_path / "f", "optim.iterations=1", "optim.log_every=1", "loss.crop_weight=0.5",
                         "loss.crop_weight_shot_factors=[0.4,1,1]", kind="body"))
    p = reconstruct(_cfg(body_subject, tmp_path / "p", "optim.iterations=1", "optim.log_every=1", "loss.crop_weight=0.2", kind="body"))
    assert json.loads((f / "meta.json").read_text())["crop_weight"] == pytest.approx(0.2)
    rows = [list(csv.DictReader((r / "losses.csv").open()))[0] for r in (f, p)]
    assert float(rows[1]["crop_rgb"]) > 0 and float(rows[0]["crop_rgb"]) == pytest.approx(float(rows[1]["crop_rgb"]), rel=1e-5)
    with pytest.raises(ValueError, match=r"loss.crop_weight_shot_factors must be empty or three factors > 0 \(at 2, 4, 8 views"):
        validate_reconstruct(_cfg(body_subject, tmp_path / "bad", "loss.crop_weight_shot_factors=[1,-1,1]", kind="body"))


def test_resume_matches_unbroken_run(hand_subject, tmp_path):
    a = reconstruct(_cfg(hand_subject, tmp_path / "a"))
    b_dir = tmp_path / "b"
    reconstruct(_cfg(hand_subject, b_dir, "stop_after=3"))  # "killed" after 3 steps: only the checkpoint
    assert (b_dir / "checkpoint.pt").is_file() and not (b_dir / "avatar.pt").exists()
    b = reconstruct(_cfg(hand_subject, b_dir))  # resumes at step 3
    sa = torch.load(a / "avatar.pt", weights_only=False)["state_dict"]
    sb = torch.load(b / "avatar.pt", weights_only=False)["state_dict"]
    assert sa.keys() == sb.keys()
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6, msg=k)


def test_nan_guard_keeps_checkpoint(hand_subject, tmp_path, monkeypatch):
    import havefun.losses as L

    real = L.mask_loss
    calls = {"n": 0}

    def flaky(pred, gt, *rest):
        calls["n"] += 1
        out = real(pred, gt, *rest)
        return out * float("nan") if calls["n"] > 4 else out

    monkeypatch.setattr(L, "mask_loss", flaky)
    with pytest.raises(ReconstructionError, match="non-finite loss at iteration 4"):
        reconstruct(_cfg(hand_subject, tmp_path / "nan"))
    assert (tmp_path / "nan" / "checkpoint.pt").is_file()  # step-3 checkpoint survives


def test_empty_surface_guard(hand_subject, tmp_path, monkeypatch):
    from havefun.geometry import DMTet

    real = DMTet.forward
    calls = {"n": 0}

    def vanish(self, fill_voids=False, drop_islands=False):
        calls["n"] += 1
        if calls["n"] > 4:
            with torch.no_grad():
                self.sdf.fill_(1.0)  # everything outside: nothing to extract
        return real(self, fill_voids, drop_islands)

    monkeypatch.setattr(DMTet, "forward", vanish)
    with pytest.raises(ReconstructionError, match="surface vanished at iteration 4"):
        reconstruct(_cfg(hand_subject, tmp_path / "empty"))
    assert (tmp_path / "empty" / "checkpoint.pt").is_file()


def test_outputs_extract_the_final_surface_once(hand_subject, tmp_path, monkeypatch):
    """Training extracts without the void fill; the final artifacts (renders, meta.json) share one filled extraction."""
    from havefun.geometry import DMTet

    real = DMTet.forward
    fills = []

    def counting(self, fill_voids=False, drop_islands=False):
        fills.append(fill_voids)
        return real(self, fill_voids, drop_islands)

    monkeypatch.setattr(DMTet, "forward", counting)
    reconstruct(_cfg(hand_subject, tmp_path / "run"))
    assert fills.count(True) == 1 and fills.count(False) >= 6  # one a step (the test preset's 6), one for the outputs


def test_config_errors(hand_subject, tmp_path):
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        _cfg(hand_subject, tmp_path, "loss.lamda_sds=0.1")  # typo
    with pytest.raises(ConfigCompositionException):
        _cfg(hand_subject, tmp_path, "optim.iterations=many")
    with pytest.raises(ValueError, match="data.shots"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", "data.shots=9"))
    with pytest.raises(ValueError, match="method"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", "method=nerf"))
    with pytest.raises(ReconstructionError, match="pass subject=hand"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", kind="body"))
    with pytest.raises(ReconstructionError, match="cannot read the subject"):
        reconstruct(_cfg(tmp_path / "missing", tmp_path / "x"))
    with pytest.raises(ReconstructionError, match="cannot read the subject"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", "data.shots=3"))  # only 2 training images
    with pytest.raises(ValueError, match="loss.rgb_region must be 'image' or 'subject'"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", "loss.rgb_region=everywhere"))


@pytest.mark.parametrize("region", ["image", "subject"])
def test_rgb_region_decides_where_colours_are_compared(region, hand_subject, tmp_path):
    """With rgb_region=subject, render pixels outside the true mask get no texture-loss gradient
    (the surface overshooting the silhouette is not painted background-white); inside they do."""
    from types import SimpleNamespace

    from havefun.objective import view_losses

    cfg = _cfg(hand_subject, tmp_path, f"loss.rgb_region={region}", "loss.normal=0", "loss.depth=0", "loss.rgb_band=0")
    torch.manual_seed(0)
    mask = torch.zeros(1, 16, 16, 1)
    mask[:, 4:12, 4:12] = 1.0
    tgt = {"rgb": torch.rand(1, 16, 16, 3), "mask": mask}
    rgb = torch.rand(1, 16, 16, 3, requires_grad=True)
    out = SimpleNamespace(rgb=rgb, mask=torch.ones(1, 16, 16, 1))
    terms = view_losses(out, tgt, cfg.loss, lambda a, b: ((a - b) ** 2).mean())
    (terms["rgb"] + terms["perceptual"]).backward()
    g = rgb.grad.abs().sum(-1)[0]
    assert g[4:12, 4:12].min() > 0  # inside the subject: compared in both modes
    outside = g.clone()
    outside[4:12, 4:12] = 0
    assert (outside.max() == 0) == (region == "subject")
    # loss.rgb_band: no colour gradient within that many pixels of the mask's outline either
    cfg = _cfg(hand_subject, tmp_path, f"loss.rgb_region={region}", "loss.normal=0", "loss.depth=0", "loss.rgb_band=1")
    rgb.grad = None
    terms = view_losses(out, tgt, cfg.loss, lambda a, b: ((a - b) ** 2).mean())
    (terms["rgb"] + terms["perceptual"]).backward()
    g = rgb.grad.abs().sum(-1)[0]
    assert g[3:13, 3:13][[0, -1, 1, -2]].max() == 0 and g[3:13, 3:5].max() == 0  # the ring 3..4 and 11..12 around the edge
    assert g[5:11, 5:11].min() > 0  # the core: compared
    if region == "image":
        assert g[0, 0] > 0  # far outside the subject: still compared with rgb_region=image


@pytest.fixture(scope="module")
def tiny_prior(tmp_path_factory):
    from havefun.guidance.own_prior import OwnPriorConfig, OwnPriorUNet, save_checkpoint

    torch.manual_seed(0)
    net = OwnPriorUNet(OwnPriorConfig(resolution=16, base_channels=8, channel_mults=(1, 2), attn_resolutions=(), emb_dim=16, heads=1))
    return save_checkpoint(tmp_path_factory.mktemp("prior") / "prior.pt", net)


def test_sds_guidance_in_the_loop_and_resume(hand_subject, tiny_prior, tmp_path):
    """guidance=own adds λ_sds·SDS (the paper's 0.05 at 2 shots unless set); runs with SDS resume exactly."""
    import csv

    ov = ["guidance=own", f"guidance.checkpoint={tiny_prior}", "guidance.resolution=16"]
    a = reconstruct(_cfg(hand_subject, tmp_path / "a", *ov))
    rows = list(csv.DictReader(open(a / "losses.csv")))
    assert all(float(r["sds"]) != 0.0 for r in rows)
    meta = json.loads((a / "meta.json").read_text())
    assert meta["guidance"] == "own" and meta["lambda_sds"] == pytest.approx(0.05)
    b_dir = tmp_path / "b"
    reconstruct(_cfg(hand_subject, b_dir, *ov, "stop_after=3"))
    b = reconstruct(_cfg(hand_subject, b_dir, *ov))
    sa = torch.load(a / "avatar.pt", weights_only=False)["state_dict"]
    sb = torch.load(b / "avatar.pt", weights_only=False)["state_dict"]
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6, msg=k)
    # λ_sds = 0 turns the term off; a missing checkpoint is a clear error
    z = reconstruct(_cfg(hand_subject, tmp_path / "z", *ov, "loss.lambda_sds=0"))
    assert all(float(r["sds"]) == 0.0 for r in csv.DictReader(open(z / "losses.csv")))
    with pytest.raises((ValueError, FileNotFoundError)):
        reconstruct(_cfg(hand_subject, tmp_path / "m", "guidance=own", f"guidance.checkpoint={tmp_path / 'nope.pt'}"))


def test_canonical_offset_is_learned_saved_and_applied(hand_subject, tmp_path):
    """model.offset (off by default since the benchmark is root-aligned): a learned translation of the whole
    canonical surface, saved with the avatar and applied by extract() after the skinning transfer (the
    template's weights, not shifted ones); without it the avatar has none (avatars saved before it load as such)."""
    import torch

    from havefun.avatar import Avatar

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "model.offset=true"))
    avatar = Avatar.load(run / "avatar.pt")
    assert avatar.offset is not None and float(avatar.offset.detach().abs().max()) > 0
    with torch.no_grad():
        moved = avatar.extract()
        off = avatar.offset.detach().clone()
        avatar.offset.zero_()
        still = avatar.extract()
    torch.testing.assert_close(moved.verts, still.verts + off)
    torch.testing.assert_close(moved.W, still.W)
    assert Avatar.load(reconstruct(_cfg(hand_subject, tmp_path / "plain")) / "avatar.pt").offset is None


def test_geometry_from_holds_the_fitted_surface_then_lets_it_move(hand_subject, tmp_path):
    """``optim.geometry_from``: the SDF and displacement keep their initial values (the template's
    SDF after the initial fit) for that share of the iterations, then the optimiser moves them;
    ``model.init_fit_steps=0`` starts from the template's signed distance as is."""
    from havefun.avatar import Avatar

    def sdf(run):
        st = torch.load(run / "avatar.pt", map_location="cpu", weights_only=False)["state_dict"]
        return st["dmtet.sdf"], st["dmtet.deform"]

    held = reconstruct(_cfg(hand_subject, tmp_path / "held", "optim.iterations=4", "optim.geometry_from=0.99"))
    moved = reconstruct(_cfg(hand_subject, tmp_path / "moved", "optim.iterations=4"))
    raw = reconstruct(_cfg(hand_subject, tmp_path / "raw", "optim.iterations=4", "optim.geometry_from=0.99", "model.init_fit_steps=0"))
    s_held, d_held = sdf(held)
    s_raw, _ = sdf(raw)
    assert float(d_held.abs().max()) == 0.0
    assert not torch.equal(s_held, s_raw)  # the fit moved the SDF off the template's signed distance
    s_moved, d_moved = sdf(moved)
    assert not torch.equal(s_moved, s_held) and float(d_moved.abs().max()) > 0
    # the held SDF is exactly the fitted initialisation
    av = Avatar.load(held / "avatar.pt", device="cpu")
    meta = json.loads((held / "meta.json").read_text())
    assert meta["mesh"]["components"] >= 1 and av.dmtet is not None
    with pytest.raises(ValueError, match="geometry_from"):
        reconstruct(_cfg(hand_subject, tmp_path / "bad", "optim.geometry_from=1.0"))


def test_geometry_until_holds_the_surface_for_the_last_steps(hand_subject, tmp_path):
    """``optim.geometry_until``: from that share of the iterations on, the SDF and displacement stay as
    they were (the texture goes on training on the final surface)."""
    over = ("optim.iterations=4", "optim.geometry_until=0.5", "optim.checkpoint_every=2")
    done = reconstruct(_cfg(hand_subject, tmp_path / "a", *over))
    reconstruct(_cfg(hand_subject, tmp_path / "b", *over, "stop_after=2"))
    at2 = torch.load(tmp_path / "b" / "checkpoint.pt", map_location="cpu", weights_only=False)["avatar"]["state_dict"]
    end = torch.load(done / "avatar.pt", map_location="cpu", weights_only=False)["state_dict"]
    assert torch.equal(end["dmtet.sdf"], at2["dmtet.sdf"]) and torch.equal(end["dmtet.deform"], at2["dmtet.deform"])
    free = torch.load(reconstruct(_cfg(hand_subject, tmp_path / "c", "optim.iterations=4")) / "avatar.pt", map_location="cpu",
                      weights_only=False)["state_dict"]
    assert not torch.equal(free["dmtet.sdf"], end["dmtet.sdf"])  # without the hold the last steps move it
    tex = [k for k in end if k.startswith("texture.")]
    assert tex and any(not torch.equal(end[k], at2[k]) for k in tex)  # the texture trained on
    with pytest.raises(ValueError, match="geometry_until"):
        reconstruct(_cfg(hand_subject, tmp_path / "bad", "optim.geometry_until=0"))
