"""Body / hand fitting: the keypoint map, the joint limits, convergence on the project's renders
(pose and camera recovered against the truth), the subject it writes (read by the reconstruction
unchanged), and its input errors."""

import json
import shutil

import numpy as np
import PIL.Image
import pytest
import torch

from havefun.body import load_model
from havefun.data import load_subject
from havefun.data.photos import HAND_LANDMARKS, POSE_LANDMARKS, PreprocessConfig, preprocess_album
from havefun.fitting import FitConfig, FitError, body_limits, fit_album, hand_limits, keypoint_map, limit_penalty
from havefun.data.photos.keypoints import MIRROR_POSE
from havefun.fitting.metrics import fit_errors

QUICK = dict(iters_3d=40, iters_kp=60, iters_sil=60)


@pytest.fixture(scope="module")
def body():
    return load_model("body")


@pytest.fixture(scope="module")
def hand():
    return load_model("hand")


def test_keypoint_maps(body, hand):
    kb = keypoint_map(body, "mediapipe-pose-33")
    assert kb.names == POSE_LANDMARKS and kb.weight.shape == (33,) and (kb.weight > 0).all()
    with torch.no_grad():
        out = body(body.canonical_pose()[None])
        p = kb(out.vertices, out.joints)[0]
    for i, n in enumerate(POSE_LANDMARKS):  # the person's left is +X (docs/conventions.md)
        if n.startswith("left"):
            assert p[i, 0] > 0.01 and p[MIRROR_POSE[i], 0] < -0.01, n
            assert torch.allclose(p[i, 1:], p[MIRROR_POSE[i], 1:], atol=0.02), n  # the rig is symmetric
    y = {n: float(p[i, 1]) for i, n in enumerate(POSE_LANDMARKS)}
    assert y["nose"] > y["left_shoulder"] > y["left_hip"] > y["left_knee"] > y["left_ankle"] > y["left_heel"] - 0.1
    assert p[POSE_LANDMARKS.index("nose"), 2] > p[POSE_LANDMARKS.index("left_ear"), 2]  # the nose is in front
    kh = keypoint_map(hand, "mediapipe-hand-21")
    with torch.no_grad():
        out = hand(hand.canonical_pose()[None])
        q = kh(out.vertices, out.joints)[0]
    for f in ("index", "middle", "ring", "pinky"):  # fingers along +Y: mcp < pip < dip < tip
        ys = [float(q[HAND_LANDMARKS.index(f"{f}_{k}"), 1]) for k in ("mcp", "pip", "dip", "tip")]
        assert ys == sorted(ys), f
    assert float(q[0, 1]) < float(q[HAND_LANDMARKS.index("middle_mcp"), 1])
    with pytest.raises(ValueError, match="needs the body model, got the hand model"):
        keypoint_map(hand, "mediapipe-pose-33")
    with pytest.raises(ValueError, match="layout must be one of"):
        keypoint_map(body, "coco-17")


def test_joint_limits(body, hand):
    lb = body_limits(body)
    zero = torch.zeros(1, len(lb.bones), 3)
    assert float(limit_penalty(zero, lb)) == 0.0  # the rest pose is within every range
    names = [body.joint_names[b] for b in lb.bones.tolist()]
    k = names.index("lowerleg01.L")
    good, bad = zero.clone(), zero.clone()
    good[0, k] = lb.frame[k, 0] * 1.2  # knee flexed 1.2 rad the right way
    bad[0, k] = -lb.frame[k, 0] * 1.2  # hyperextended
    assert float(limit_penalty(good, lb)) == 0.0 and float(limit_penalty(bad, lb)) > 1.0
    twist = zero.clone()
    twist[0, k] = lb.frame[k, 1] * 1.0  # a knee twisting by 1 rad
    assert float(limit_penalty(twist, lb)) > 0.3
    lh = hand_limits(hand)
    hn = [hand.joint_names[b] for b in lh.bones.tolist()]
    j = hn.index("finger2-2.R")
    curl, back = torch.zeros(1, len(lh.bones), 3), torch.zeros(1, len(lh.bones), 3)
    curl[0, j] = lh.frame[j, 0] * 1.5
    back[0, j] = -lh.frame[j, 0] * 1.0
    assert float(limit_penalty(curl, lh)) == 0.0 and float(limit_penalty(back, lh)) > 0.5
    assert "root" not in hn and "wrist.R" not in hn  # the global rotation is free


def _preprocess(subject, bcfg, kind, tmp_path, n=3):
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(n):
        shutil.copy(subject / "train" / f"{i:04d}" / "rgb.png", photos / f"{i:04d}.png")
    pre = tmp_path / "pre"
    res = preprocess_album(photos, pre, PreprocessConfig(kind=kind, resolution=256, fov_deg=bcfg.fov_y_deg), progress=False)
    assert all(r.ok for r in res), [r.error for r in res]
    return pre


def test_body_fit_recovers_pose_and_camera(mediapipe_python, rendered_body, body, tmp_path):
    subject, bcfg = rendered_body
    pre = _preprocess(subject, bcfg, "body", tmp_path)
    shape_t = torch.tensor(load_subject(subject, splits=("train",), load_images=False).meta.extra["truth"]["shape"])[None]
    v = body.rest_vertices(shape_t)[0, :, 1]
    height = float(v.max() - v.min())
    out = fit_album(pre, tmp_path / "fitted", FitConfig(kind="body", height_m=height, **QUICK), eval_from=subject, progress=False)
    fitted = load_subject(out, splits=("train", "eval"))
    assert fitted.meta.source == "photos" and len(fitted.train) == 3 and len(fitted.eval) == 1
    for f in fitted.train:
        assert f.keypoint_layout == "mediapipe-pose-33" and f.keypoints.shape == (33, 3)
        assert np.allclose(f.transl, 0) and f.extra["fit"]["keypoint_error_px"] < 6.0  # of 256 px
    err = fit_errors(out, subject)
    m = err["mean"]
    assert m["pa_mpjpe_mm"] < 110 and m["mpjpe_mm"] < 150, m
    assert m["orient_deg"] < 30 and m["depth_rel"] < 0.1, m
    assert m["iou_fit"] > 0.7 and m["iou_fit"] > m["iou_truth_params"] - 0.15, m
    meta = json.loads((out / "subject.json").read_text())
    assert len(meta["extra"]["fit"]["silhouette_iou"]) == 3


def test_hand_fit_and_reconstruction_reads_it(mediapipe_python, rendered_hand, tmp_path):
    subject, bcfg = rendered_hand
    pre = _preprocess(subject, bcfg, "hand", tmp_path)
    out = fit_album(pre, tmp_path / "fitted", FitConfig(kind="hand", **QUICK), eval_from=subject, progress=False)
    m = fit_errors(out, subject)["mean"]
    assert m["mpjpe_mm"] < 25 and m["pa_mpjpe_mm"] < 12 and m["iou_fit"] > 0.75, m
    # the reconstruction and the evaluation run on the fitted subject unchanged
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from havefun.config import register_configs
    from havefun.evaluate import evaluate
    from havefun.config import EvaluateConfig
    from havefun.reconstruct import reconstruct

    register_configs()
    configs = str((__import__("pathlib").Path(__file__).parents[2] / "configs").resolve())
    with initialize_config_dir(version_base="1.3", config_dir=configs):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={out}", f"out_dir={tmp_path / 'run'}", "subject=hand",
                                                "preset=test", "data.shots=2", "progress=false", "loss.normal=0", "loss.depth=0"])
    run = reconstruct(OmegaConf.to_object(cfg))
    assert (run / "avatar.pt").is_file()
    metrics = evaluate(EvaluateConfig(run_dir=str(run), subject_dir=str(out), out_dir=str(tmp_path / "ev"), device="cpu"))
    assert np.isfinite(metrics["psnr"]["mean"]) and (tmp_path / "ev" / "metrics.json").is_file()
    views = [f.view for f in load_subject(out, splits=("train",), load_images=False).train]
    assert abs(views[0].azimuth) < 30 and abs(abs(views[1].azimuth) - 180) < 30  # front, back (the benchmark order)


def test_fit_input_errors(tmp_path):
    with pytest.raises(FitError, match="kind must be 'body' or 'hand'"):
        FitConfig(kind="dog")
    with pytest.raises(FitError, match="w_sil must be >= 0"):
        FitConfig(w_sil=-1.0)
    with pytest.raises(FitError, match="height_m must be a body height in metres"):
        FitConfig(height_m=175.0)
    assert FitConfig(kind="body").w_sil == 1.0 and FitConfig(kind="hand").w_sil == 4.0
    # a hand album given to the body fit: named, before any work
    pre = tmp_path / "pre"
    (pre / "images" / "a").mkdir(parents=True)
    PIL.Image.fromarray(np.full((32, 32, 3), 255, np.uint8)).save(pre / "images" / "a" / "rgb.png")
    PIL.Image.fromarray(np.full((32, 32), 255, np.uint8)).save(pre / "images" / "a" / "mask.png")
    (pre / "preprocess.json").write_text(json.dumps({"kind": "hand", "folder": "x", "images": [
        {"name": "a", "file": "a.jpg", "error": None, "K": np.eye(3).tolist(), "keypoints": [[0, 0, 1]] * 21,
         "keypoint_layout": "mediapipe-hand-21", "world_landmarks": [], "crop": [0, 0, 32], "focal_source": "", "mirrored": False}]}))
    with pytest.raises(FitError, match="preprocessed as kind='hand' but the fit has kind='body'"):
        fit_album(pre, tmp_path / "out", FitConfig(kind="body"))
    with pytest.raises(FitError, match=r"a.jpg: fewer than 4 keypoints with confidence"):
        meta = json.loads((pre / "preprocess.json").read_text())
        meta["images"][0]["keypoints"] = [[0, 0, 0.1]] * 21
        (pre / "preprocess.json").write_text(json.dumps(meta))
        fit_album(pre, tmp_path / "out", FitConfig(kind="hand"))
