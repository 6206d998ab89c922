"""How well a fit recovers the truth, on benchmark subjects rendered from known parameters.

Everything is compared **in each photo's camera frame** (the crop only changes the intrinsics, so
the fitted camera and the benchmark camera are the same physical camera): ``X_cam = w2c · X``.

* ``mpjpe_mm``: mean joint error after aligning the pelvis (body: the mean of the two hip joints) /
  the wrist point (hand): the usual root-aligned MPJPE, millimetres;
* ``pa_mpjpe_mm``: after a similarity Procrustes alignment (rotation, translation, scale);
* ``orient_deg``: angle between the fitted and the true root orientation (camera frame);
* ``transl_mm``: distance between the fitted and the true root joint (camera frame), and
  ``depth_rel``: its relative error along the optical axis;
* ``iou_fit``: silhouette IoU of the fitted model against the true mask, in the crop;
  ``iou_truth_params``: the same for the model at the true parameters (the naked template cannot
  cover clothing or hair: the ceiling of a template fit); ``iou_mask``: the preprocessing's mask
  against the true mask.

Joints: body, the 14 rig joints shoulders, elbows, wrists, hips, knees, ankles (the heads of
``upperarm01``, ``lowerarm01``, ``wrist``, ``upperleg01``, ``lowerleg01``, ``foot``), ``neck01`` and
``head``; hand, the 21 MediaPipe hand points of :func:`havefun.data.photos.keypoints.keypoint_map`.
"""

from __future__ import annotations

import numpy as np
import torch

from havefun.body import load_model
from havefun.data import load_subject
from havefun.data.benchmark.poses import _rotvec_to_matrix
from havefun.data.photos.keypoints import keypoint_map
from havefun.data.photos.preprocess import _crop
from havefun.render import Cameras, rasterize

__all__ = ["BODY_EVAL_JOINTS", "fit_errors", "procrustes"]

BODY_EVAL_JOINTS = tuple(
    f"{b}.{s}" for b in ("upperarm01", "lowerarm01", "wrist", "upperleg01", "lowerleg01", "foot") for s in ("L", "R")
) + ("neck01", "head")


def procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a [N, 3]`` aligned onto ``b [N, 3]`` by the best similarity transform (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    A, B = a - ma, b - mb
    U, S, Vt = np.linalg.svd(B.T @ A / len(a))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = np.trace(np.diag(S) @ D) / max((A**2).sum() / len(a), 1e-12)
    return s * A @ R.T + mb


def _points(model, kind, pose, shape, expr):
    with torch.no_grad():
        out = model(torch.as_tensor(pose)[None].float(), shape=torch.as_tensor(shape)[None].float(),
                    expression=torch.as_tensor(expr)[None].float() if model.num_expr else None)
    if kind == "body":
        idx = [model.joint_names.index(n) for n in BODY_EVAL_JOINTS]
        pts = out.joints[0, idx]
        root = pts[[6, 7]].mean(0)  # the hips
    else:
        km = keypoint_map(model, "mediapipe-hand-21")
        pts = km(out.vertices, out.joints)[0]
        root = pts[0]
    return out, pts.double().numpy(), root.double().numpy()


def _to_cam(w2c, x):
    w2c = np.asarray(w2c, np.float64)
    return x @ w2c[:3, :3].T + w2c[:3, 3]


def _rot(v):
    return _rotvec_to_matrix(np.asarray(v, np.float64))


def _silhouette(model, verts, K, w2c, size):
    cams = Cameras(K=torch.as_tensor(K).float(), w2c=torch.as_tensor(w2c).float(), width=size, height=size, near=0.01, far=100.0)
    clip = cams.project(verts).contiguous()
    rast = rasterize(clip, model.faces.to(torch.int32).contiguous(), (size, size))
    return (rast[0, ..., 3] > 0).numpy()


def _iou(a, b):
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else float("nan")


def fit_errors(fitted_dir, truth_dir) -> dict:
    """Per-photo and mean errors of a fitted subject against the benchmark subject it was made from.

    The fitted frames name their source photo in ``extra.photo`` (``"0003.png"`` = the benchmark's
    ``train/0003``) and their crop in ``extra.crop``.
    """
    import cv2

    fit = load_subject(fitted_dir)
    tru = load_subject(truth_dir, splits=("train",))
    kind = fit.meta.kind
    model = load_model(kind)
    true_shape = np.asarray(tru.meta.extra["truth"]["shape"], np.float32)
    rows = []
    for f in fit.train:
        idx = int(str(f.extra["photo"]).split(".")[0])
        t = tru.train[idx]
        truth = t.extra["truth"]
        expr_t = np.asarray(truth["expression"], np.float32) if kind == "body" else np.zeros(0, np.float32)
        out_f, pf, rf = _points(model, kind, f.pose, fit.meta.shape, f.expression)
        out_t, pt, rt = _points(model, kind, np.asarray(truth["pose"], np.float32), true_shape, expr_t)
        cf, ct = _to_cam(f.w2c, pf), _to_cam(t.w2c, pt)
        rfc, rtc = _to_cam(f.w2c, rf[None])[0], _to_cam(t.w2c, rt[None])[0]
        mpjpe = float(np.linalg.norm((cf - rfc) - (ct - rtc), axis=1).mean() * 1000)
        pa = float(np.linalg.norm(procrustes(cf, ct) - ct, axis=1).mean() * 1000)
        Rf = np.asarray(f.w2c, np.float64)[:3, :3] @ _rot(f.pose[0])
        Rt = np.asarray(t.w2c, np.float64)[:3, :3] @ _rot(truth["pose"][0])
        ang = float(np.degrees(np.arccos(np.clip((np.trace(Rf @ Rt.T) - 1) / 2, -1, 1))))
        size = int(f.width)
        x0, y0, side = f.extra["crop"]
        tmask = _crop(t.mask[..., 0], int(x0), int(y0), int(side), size, 0.0, cv2.INTER_AREA, cv2.INTER_LINEAR) > 0.5
        sil_f = _silhouette(model, out_f.vertices[0], f.K, f.w2c, size)
        sil_t = _silhouette(model, out_t.vertices[0], f.K, t.w2c, size)
        rows.append({
            "photo": f.extra["photo"], "mpjpe_mm": mpjpe, "pa_mpjpe_mm": pa, "orient_deg": ang,
            "transl_mm": float(np.linalg.norm(rfc - rtc) * 1000), "depth_rel": float(abs(rfc[2] - rtc[2]) / rtc[2]),
            "iou_fit": _iou(sil_f, tmask), "iou_truth_params": _iou(sil_t, tmask), "iou_mask": _iou(f.mask[..., 0] > 0.5, tmask),
            "keypoint_error_px": f.extra.get("fit", {}).get("keypoint_error_px"),
        })
    keys = [k for k in rows[0] if k not in ("photo",)]
    mean = {k: float(np.nanmean([r[k] for r in rows if r[k] is not None])) for k in keys}
    shape_err = float(np.abs(np.asarray(fit.meta.shape) - true_shape).mean())
    return {"kind": kind, "photos": rows, "mean": mean, "shape_l1": shape_err, "n": len(rows)}
