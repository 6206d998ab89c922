"""End to end with the SMPL-X and MANO backends (synthetic model files in the real formats,
``synthetic_model_dir`` in tests/conftest.py): benchmark generation with simulated fitting error,
reconstruction (test preset), evaluation, animation + export, and the errors a user meets."""

import json
import shutil

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from havefun.body import load_model
from havefun.config import register_configs
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
from havefun.reconstruct import ReconstructionError, reconstruct

CONFIGS = str((__import__("pathlib").Path(__file__).parents[1] / "configs").resolve())
register_configs()


def _bench(kind, noise):
    return BenchmarkConfig(kind=kind, resolution=48, supersample=1, n_train=2, n_eval=2, texture_resolution=64, noise=NoiseConfig(level=noise))


@pytest.fixture(scope="module")
def subjects(synthetic_model_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("licensed")
    body = load_model("body", backend="smplx", model_dir=synthetic_model_dir)
    hand = load_model("hand", backend="mano", model_dir=synthetic_model_dir)
    return {"body": generate_subject(body, "body", 41, root / "smplx_body", _bench("body", 1.0)),
            "hand": generate_subject(hand, "hand", 42, root / "mano_hand", _bench("hand", 0.0)), "root": root}


def _cfg(subject, out, kind, *overrides):
    with initialize_config_dir(version_base="1.3", config_dir=CONFIGS):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subject}", f"out_dir={out}", f"subject={kind}", "preset=test",
                                                "data.shots=2", "progress=false", "optim.iterations=3", *overrides])
    return OmegaConf.to_object(cfg)


def test_benchmark_subjects_carry_the_backend_and_fitting_error(subjects, synthetic_model_dir):
    from havefun.data import load_subject

    b = load_subject(subjects["body"], splits=("train", "eval"))
    assert b.meta.model == "smplx-neutral" and b.meta.source == "fs-smplx-body" and b.meta.num_joints == 55
    assert b.meta.joint_names[20] == "left_wrist" and b.meta.num_shape == 10 and b.meta.num_expr == 10
    truth = json.loads((subjects["body"] / "subject.json").read_text())["extra"]["truth"]["shape"]
    assert np.abs(np.asarray(truth)).max() <= 2.5 + 1e-6 and np.abs(np.asarray(truth)).max() > 0.2  # betas ~ N(0, 1), clipped
    batch = b.batch("train", n=2)
    model = load_model("body", backend="smplx", model_dir=synthetic_model_dir)
    canon = model.canonical_pose()
    torch.testing.assert_close(b.batch("eval")["pose"][0], canon)  # evaluation in the canonical A-pose
    frames = json.loads((subjects["body"] / "train" / "0000" / "frame.json").read_text())
    noisy, exact = batch["pose"][0], torch.tensor(frames["extra"]["truth"]["pose"])
    err = (noisy - exact).norm(dim=-1)
    assert 0.001 < float(err.median()) < 0.1  # the simulated fitting error (pose_sigma_deg = 1°)
    h = load_subject(subjects["hand"], splits=("train",))
    assert h.meta.model == "mano-right" and h.meta.source == "fs-mano-hand" and h.meta.num_joints == 16 and h.meta.num_expr == 0
    assert float(h.batch("train")["mask"].mean()) > 0.02  # the hand is in view


def test_reconstruct_evaluate_animate_export(subjects, synthetic_model_dir, tmp_path):
    from havefun.animate import AnimateConfig, animate
    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate
    from havefun.export import read_glb

    model_dir = tmp_path / "models"
    shutil.copytree(synthetic_model_dir, model_dir)
    runs = {}
    for kind, opt in (("body", "body_model=smplx"), ("hand", "hand_model=mano")):
        runs[kind] = reconstruct(_cfg(subjects[kind], tmp_path / kind, kind, opt, f"model_dir={model_dir}"))
        meta = json.loads((runs[kind] / "meta.json").read_text())
        assert meta["model"] == ("smplx-neutral" if kind == "body" else "mano-right") and meta["mesh"]["verts"] > 0
    header = (runs["body"] / "losses.csv").read_text().splitlines()[0]
    assert "crop_rgb" in header  # head and hand crops found through the reference bone names
    m = evaluate(EvaluateConfig(run_dir=str(runs["hand"])))
    assert m["n_views"] == 2 and 5.0 < m["psnr"]["mean"] < 100.0

    s = animate(AnimateConfig(run_dir=str(runs["body"]), motions=["walk", "talk"], resolution=32, frame_step=8, turntable=False,
                              texture_resolution=64, out_dir=str(tmp_path / "anim"), export=True))
    assert s["mesh"]["joints"] == 55 and s["export"]["clips"] == ["walk", "talk"]
    doc, _ = read_glb(tmp_path / "anim" / "avatar.glb")
    names = [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]]
    assert names[:3] == ["pelvis", "left_hip", "right_hip"] and len(names) == 55
    shoulder = doc["nodes"][doc["skins"][0]["joints"][16]]
    assert shoulder["name"] == "left_shoulder" and "rotation" in shoulder  # the bind pose is the canonical A-pose

    # the model file moved: a clear error, and model_dir= finds it again
    moved = tmp_path / "moved"
    model_dir.rename(moved)
    with pytest.raises(ValueError, match=r"the avatar was made with the smplx body model at .*SMPLX_NEUTRAL.npz.*pass model_dir="):
        animate(AnimateConfig(run_dir=str(runs["body"]), motions=["walk"], resolution=32, frame_step=8, turntable=False, export=False,
                              out_dir=str(tmp_path / "anim2")))
    s = animate(AnimateConfig(run_dir=str(runs["body"]), motions=["wave"], resolution=32, frame_step=8, turntable=False, export=False,
                              out_dir=str(tmp_path / "anim2"), model_dir=str(moved)))
    assert s["motions"][0]["name"] == "wave"


def test_mismatched_model_and_config_errors(subjects, synthetic_model_dir, tmp_path):
    with pytest.raises(ReconstructionError, match=r"its parameters are for the 'smplx-neutral' model, the config loads 'anny-body'.*pass body_model=smplx"):
        reconstruct(_cfg(subjects["body"], tmp_path / "a", "body"))
    with pytest.raises(ReconstructionError, match=r"it has 10 shape parameters, the model 12.*match model_options"):
        reconstruct(_cfg(subjects["body"], tmp_path / "b", "body", "body_model=smplx", f"model_dir={synthetic_model_dir}",
                         "model_options.num_betas=12"))
    (tmp_path / "no_models").mkdir()  # (out_dir may not lie inside the input model_dir)
    with pytest.raises(ReconstructionError, match=r"cannot load the hand model: no MANO model file found; tried"):
        reconstruct(_cfg(subjects["hand"], tmp_path / "c", "hand", "hand_model=mano", f"model_dir={tmp_path / 'no_models'}"))
    with pytest.raises(ValueError, match=r"body_model must be one of \['anny', 'smplx'\], got 'mano'"):
        reconstruct(_cfg(subjects["body"], tmp_path / "d", "body", "body_model=mano"))
    with pytest.raises(ValueError, match=r"model_options.gender must be one of"):
        reconstruct(_cfg(subjects["body"], tmp_path / "e", "body", "body_model=smplx", "model_options.gender=robot"))
