"""Fit the Anny body or hand to an album of preprocessed photos (docs/PHOTOS.md).

Shared across the album: the shape (Anny's 6 phenotypes, kept in (0, 1) by a sigmoid). Per photo:
the root rotation, the camera translation, the pose of the fitted bones (:mod:`havefun.fitting.limits`)
and, for the body, a few expression units (``FitConfig.expression_units``; the 33 pose keypoints
only see the mouth corners, so they stay weak). The camera of photo ``i`` is the crop's ``K`` (from
the preprocessing: EXIF focal or the default field of view) and ``w2c = [R0 | t_i]`` with the fixed
``R0 = diag(1, −1, −1)``: the camera looks along world −Z with image up = world +Y, so the body stands
at the world origin (``transl = 0``) facing the camera at zero root rotation, and the root rotation
holds the body's orientation relative to the camera (as in the benchmarks, +Y is up).

Energy (per photo, summed over the album)::

    E = w_kp · Σ_k c_k w_k ρ(|π(K, w2c, X_k(θ, β)) − u_k| / s)       keypoints (ρ: Geman–McClure, s: crop size)
      + w_sil · (1 − IoU(antialias(rasterize(mesh)), mask))           silhouette (the project's rasterizer)
      + w_3d · Σ_k |X_k − X_hips − (Y_k − Y_hips)|² (first stage)      MediaPipe's metric 3D landmarks
      + w_lim · Σ_bones |outside the joint limits|² + w_pose · |θ|² + w_shape · |β − 0.5|² + w_expr · |ψ|²
      + w_height · (height(β) − height_m)²     only when the body's height is given (``height_m``)

Stages (Adam): (0) 3D landmarks + keypoints, from a root rotation found by aligning the torso (Kabsch)
and a camera translation solved linearly; for the body both the given and the left/right-swapped
keypoint labels are tried and the better kept; (1) keypoints; (2) keypoints + silhouette.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from havefun.body import axis_angle_to_matrix, load_model
from havefun.data import Frame, SubjectMeta, View, load_subject, write_subject
from havefun.data.benchmark.poses import _matrix_to_rotvec, _rotvec_to_matrix
from havefun.data.photos import load_preprocessed
from havefun.data.photos.keypoints import MIRROR_POSE, keypoint_map
from havefun.fitting.limits import body_limits, hand_limits, limit_penalty
from havefun.render import Cameras, antialias, rasterize

__all__ = ["FitConfig", "FitResult", "FitError", "fit_album", "fit_frames", "R0", "silhouette", "project"]

R0 = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
"""Rotation part of every fitted camera's ``w2c``: looks along world −Z, image up = world +Y."""

MODEL_IDS = {"body": "anny-body", "hand": "anny-hand"}


class FitError(ValueError):
    """The fit cannot run on this input (the message says which file / key and why)."""


@dataclass
class FitConfig:
    """Options of :func:`fit_album` (the ``fit`` Hydra app's schema)."""

    kind: str = "body"
    iters_3d: int = 60  # stage 0 (per labelling tried)
    iters_kp: int = 120  # stage 1
    iters_sil: int = 120  # stage 2
    lr: float = 0.03
    silhouette_resolution: int = 96
    w_kp: float = 1.0
    w_sil: Optional[float] = None  # None: 1 for the body (clothing and hair are off the template), 4 for the hand
    w_3d: float = 2.0
    w_limits: float = 10.0
    w_pose: float = 0.01
    w_shape: float = 0.05
    w_expr: float = 0.05
    robust_sigma: float = 0.04  # Geman-McClure scale, a fraction of the crop size
    min_confidence: float = 0.3  # keypoints below this confidence are ignored
    height_m: Optional[float] = None  # body: the person's height if known (metres); the absolute scale is
    # otherwise unobservable from photos (a small near person looks like a tall far one) and comes from the shape prior
    w_height: float = 100.0
    try_swap: bool = True  # body: also try the left/right-swapped labelling of each photo
    expression_units: list = field(default_factory=lambda: ["mouthSmileLeft", "mouthSmileRight"])
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        problems = []
        if self.kind not in MODEL_IDS:
            problems.append(f"kind must be 'body' or 'hand', got {self.kind!r}")
        for n in ("iters_3d", "iters_kp", "iters_sil"):
            if getattr(self, n) < 0:
                problems.append(f"{n} must be >= 0, got {getattr(self, n)}")
        if self.lr <= 0 or self.silhouette_resolution < 16 or self.robust_sigma <= 0:
            problems.append("lr and robust_sigma must be positive and silhouette_resolution >= 16")
        if self.w_sil is None:
            self.w_sil = 1.0 if self.kind == "body" else 4.0
        for n in ("w_kp", "w_sil", "w_3d", "w_limits", "w_pose", "w_shape", "w_expr", "w_height"):
            if getattr(self, n) < 0:
                problems.append(f"{n} must be >= 0, got {getattr(self, n)}")
        if self.height_m is not None and not 0.3 < self.height_m < 2.6:
            problems.append(f"height_m must be a body height in metres (0.3..2.6) or null, got {self.height_m}")
        if problems:
            raise FitError("FitConfig: " + "; ".join(problems))


@dataclass
class FitResult:
    """The fitted parameters (numpy float32) and the fit's own diagnostics."""

    shape: np.ndarray  # [S]
    pose: np.ndarray  # [N, J, 3]
    expression: np.ndarray  # [N, K]
    w2c: np.ndarray  # [N, 4, 4]
    K: np.ndarray  # [N, 3, 3]
    keypoint_error_px: list  # per photo, mean over the used keypoints
    silhouette_iou: list  # per photo, rendered model vs the photo's mask
    swapped: list  # per photo: the left/right-swapped labelling was kept
    seconds: float
    losses: dict


# ------------------------------------------------------------------------------------------- math
def _rotmat(v: torch.Tensor) -> torch.Tensor:
    return axis_angle_to_matrix(v)


def _rotvec(R: np.ndarray) -> np.ndarray:
    return _matrix_to_rotvec(R)


def _kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ w |R a_i − b_i|² (points already centred)."""
    H = (a * w[:, None]).T @ b
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def project(points_bn3: torch.Tensor, K_b33: torch.Tensor, t_b3: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels ``[B, N, 2]`` and camera depth ``[B, N]`` of world points for ``w2c = [R0 | t]``."""
    cam = points_bn3 @ R0.to(points_bn3).T + t_b3[:, None]
    z = cam[..., 2].clamp_min(1e-3)
    uv = (cam @ K_b33.transpose(1, 2))[..., :2] / z[..., None]
    return uv, cam[..., 2]


def _cameras(K_b33: torch.Tensor, t_b3: torch.Tensor, size: int, res: int):
    B = K_b33.shape[0]
    w2c = torch.eye(4, device=K_b33.device).repeat(B, 1, 1)
    w2c[:, :3, :3] = R0.to(K_b33)
    w2c[:, :3, 3] = t_b3
    cams = Cameras(K=K_b33, w2c=w2c, width=size, height=size, near=0.01, far=100.0)
    return cams.resize(res, res) if res != size else cams


def silhouette(verts_bv3: torch.Tensor, faces_i32: torch.Tensor, K_b33: torch.Tensor, t_b3: torch.Tensor, size: int, res: int) -> torch.Tensor:
    """Antialiased silhouettes ``[B, res, res]`` of posed meshes (differentiable w.r.t. the vertices
    and the camera translation), through the project's rasterizer."""
    cams = _cameras(K_b33.detach(), t_b3.detach(), size, res)
    # clip coordinates built here so that they are differentiable w.r.t. the translation too
    cam = verts_bv3 @ R0.to(verts_bv3).T + t_b3[:, None]
    clip = (torch.cat([cam, torch.ones_like(cam[..., :1])], -1) @ cams.projection().transpose(1, 2)).contiguous()
    rast = rasterize(clip, faces_i32, (res, res))
    cover = (rast[..., 3:4] > 0).float()
    return antialias(cover, rast, clip, faces_i32)[..., 0]


def _area(img_bhw: torch.Tensor, res: int) -> torch.Tensor:
    import torch.nn.functional as F

    return F.interpolate(img_bhw[:, None], size=(res, res), mode="area")[:, 0]


# ------------------------------------------------------------------------------------------- the fit
def _robust(r2: torch.Tensor, sigma: float) -> torch.Tensor:
    s2 = sigma * sigma
    return r2 / (r2 + s2)


def fit_frames(model, images: list[dict], cfg: FitConfig, progress: bool = True) -> FitResult:
    """Fit ``model`` to preprocessed images (dicts of :func:`havefun.data.photos.load_preprocessed`:
    ``K``, ``keypoints``, ``keypoint_layout``, ``world_landmarks``, ``mask``).

    Raises:
        FitError: wrong keypoint layout for the model, no usable keypoints in an image.
    """
    t_start = time.time()
    dev = torch.device(cfg.device)
    torch.manual_seed(cfg.seed)
    layout = "mediapipe-pose-33" if model.kind == "body" else "mediapipe-hand-21"
    for im in images:
        if im.get("keypoint_layout") != layout:
            raise FitError(f"{im.get('file', '?')}: keypoint_layout is {im.get('keypoint_layout')!r}, the {model.kind} fit needs {layout!r}")
    km = keypoint_map(model, layout).to(dev)
    lim = (body_limits(model) if model.kind == "body" else hand_limits(model)).to(dev)
    model = model.to(dev)
    model.check_inputs = False
    N, J = len(images), model.num_joints
    size = int(images[0]["mask"].shape[0])
    for im in images:
        if im["mask"].shape[:2] != (size, size):
            raise FitError(f"{im.get('file', '?')}: mask is {im['mask'].shape[1]}x{im['mask'].shape[0]}, expected {size}x{size} like the first image")
    K = torch.tensor(np.array([im["K"] for im in images]), dtype=torch.float32, device=dev)
    kp = torch.tensor(np.array([im["keypoints"] for im in images]), dtype=torch.float32, device=dev)  # [N, P, 3]
    conf = kp[..., 2].clamp(0, 1) * (kp[..., 2] >= cfg.min_confidence)
    for i, im in enumerate(images):
        if int((conf[i] > 0).sum()) < 4:
            raise FitError(f"{im.get('file', '?')}: fewer than 4 keypoints with confidence >= {cfg.min_confidence}; cannot fit")
    world = [np.asarray(im.get("world_landmarks") or [], dtype=np.float64) for im in images]
    mask_t = torch.tensor(np.array([im["mask"] for im in images]), dtype=torch.float32, device=dev)
    mask_lo = _area(mask_t, cfg.silhouette_resolution)
    faces = model.faces.to(torch.int32).contiguous()
    fit_bones = lim.bones
    expr_idx = [model.expression_names.index(n) for n in cfg.expression_units if n in model.expression_names] if model.num_expr else []
    bad = [n for n in cfg.expression_units if model.num_expr and n not in model.expression_names]
    if bad:
        raise FitError(f"FitConfig.expression_units: unknown face units {bad}; see docs/BODY_MODELS.md for the 52 names")

    # parameters
    shape_logit = torch.zeros(model.num_shape, device=dev, requires_grad=True)
    theta = torch.zeros(N, len(fit_bones), 3, device=dev, requires_grad=True)
    root = torch.zeros(N, 3, device=dev, requires_grad=True)
    trans = torch.zeros(N, 3, device=dev, requires_grad=True)
    expr_logit = torch.full((N, len(expr_idx)), -4.0, device=dev, requires_grad=True)

    def full_pose(theta_, root_):
        pose = torch.zeros(theta_.shape[0], J, 3, device=dev)
        pose = pose.index_copy(1, fit_bones, theta_)
        pose = pose.index_copy(1, torch.zeros(1, dtype=torch.int64, device=dev), root_[:, None])
        return pose

    def expression(expr_logit_):
        if not model.num_expr:
            return None
        e = torch.zeros(expr_logit_.shape[0], model.num_expr, device=dev)
        if expr_idx:
            e = e.index_copy(1, torch.tensor(expr_idx, device=dev), torch.sigmoid(expr_logit_))
        return e

    def shape_of(logit):
        return torch.sigmoid(logit)[None] * 0.98 + 0.01

    def forward(theta_, root_, trans_, expr_logit_, shape_logit_, idx=None):
        out = model(full_pose(theta_, root_), shape=shape_of(shape_logit_), expression=expression(expr_logit_))
        k3 = km(out.vertices, out.joints)
        Ki = K if idx is None else K[idx]
        uv, z = project(k3, Ki, trans_)
        return out, k3, uv, z

    def kp_energy(uv, kp_, conf_):
        r2 = ((uv - kp_[..., :2]) ** 2).sum(-1) / float(size * size)
        return (conf_ * km.weight * _robust(r2, cfg.robust_sigma)).sum(-1) / (conf_ * km.weight).sum(-1).clamp_min(1e-6)

    # ---- initial root rotation (torso / palm Kabsch onto MediaPipe's metric landmarks) and translation
    with torch.no_grad():
        rest = model(full_pose(theta[:1] * 0, root[:1] * 0), shape=shape_of(shape_logit))
        k_rest = km(rest.vertices, rest.joints)[0].cpu().double().numpy()
    anchor = [11, 12, 23, 24] if model.kind == "body" else [0, 5, 9, 13, 17]
    centre_k = [23, 24] if model.kind == "body" else [0, 5, 9, 13, 17]

    def init_root(wl: np.ndarray, swap: bool) -> np.ndarray:
        if wl.shape != (len(km.names), 3):
            return np.zeros(3)  # no metric landmarks: start facing the camera
        w = wl[list(MIRROR_POSE)] if swap else wl
        a = k_rest[anchor] - k_rest[anchor].mean(0)
        b = w[anchor] - w[anchor].mean(0)  # MediaPipe world axes ~ the camera's (x right, y down, z forward)
        Rc = _kabsch(a, b, np.ones(len(anchor)))
        return _rotvec(R0.double().numpy().T @ Rc)

    def init_trans(root_v: torch.Tensor, kp_, conf_, idx) -> torch.Tensor:
        with torch.no_grad():
            out = model(full_pose(theta[idx] * 0, root_v), shape=shape_of(shape_logit))
            k3 = km(out.vertices, out.joints) @ R0.to(dev).T  # camera-rotated, no translation
            ts = []
            for b in range(k3.shape[0]):
                Kb = K[idx[b]]
                fx, fy, cx, cy = Kb[0, 0], Kb[1, 1], Kb[0, 2], Kb[1, 2]
                X, Yc, Zc = k3[b, :, 0], k3[b, :, 1], k3[b, :, 2]
                u, v = kp_[b, :, 0], kp_[b, :, 1]
                w = (conf_[b] * km.weight).sqrt()
                A = torch.stack([torch.stack([fx.expand_as(u), torch.zeros_like(u), -(u - cx)], -1),
                                 torch.stack([torch.zeros_like(v), fy.expand_as(v), -(v - cy)], -1)], 1).reshape(-1, 3)
                rhs = torch.stack([(u - cx) * Zc - fx * X, (v - cy) * Zc - fy * Yc], 1).reshape(-1)
                ww = w.repeat_interleave(2)
                sol = torch.linalg.lstsq((A * ww[:, None]).cpu().double(), (rhs * ww).cpu().double()[:, None]).solution[:, 0]
                t = sol.float().to(dev)
                if not torch.isfinite(t).all() or t[2] < 0.05:
                    t = torch.tensor([0.0, 0.0, 3.0 if model.kind == "body" else 0.5], device=dev)
                ts.append(t)
            return torch.stack(ts)

    losses = {"stage0": [], "stage1": [], "stage2": []}

    size_m = 1.0 if model.kind == "body" else 0.1  # translation steps scale with the subject

    def run_stage(params, n_iter, terms, idx=None, kp_=None, conf_=None, wl_=None, log=None):
        opt = torch.optim.Adam([{"params": [p], "lr": cfg.lr * (size_m if p is trans else 1.0)} for p in params])
        idx = list(range(N)) if idx is None else idx
        kp_ = kp[idx] if kp_ is None else kp_
        conf_ = conf[idx] if conf_ is None else conf_
        last = None
        for it in range(n_iter):
            opt.zero_grad(set_to_none=True)
            th, rt, tr, el = theta[idx], root[idx], trans[idx], expr_logit[idx]
            out, k3, uv, z = forward(th, rt, tr, el, shape_logit, idx=idx)
            per = cfg.w_kp * kp_energy(uv, kp_, conf_)
            if "3d" in terms and wl_ is not None:
                c3 = k3[:, centre_k].mean(1, keepdim=True)
                rel = (k3 - c3) @ R0.to(dev).T
                w3 = wl_[:, centre_k].mean(1, keepdim=True)
                d3 = ((rel - (wl_ - w3)) ** 2).sum(-1)
                per = per + cfg.w_3d * (conf_ * km.weight * d3).sum(-1) / (conf_ * km.weight).sum(-1).clamp_min(1e-6)
            if "sil" in terms:
                sil = silhouette(out.vertices, faces, K[idx], tr, size, cfg.silhouette_resolution)
                tgt = mask_lo[idx]
                inter = (sil * tgt).sum((1, 2))
                union = (sil + tgt - sil * tgt).sum((1, 2)).clamp_min(1e-6)
                per = per + cfg.w_sil * (1.0 - inter / union)
            per = per + cfg.w_limits * limit_penalty(th, lim) + cfg.w_pose * (th**2).sum((1, 2))
            if expr_idx:
                per = per + cfg.w_expr * (torch.sigmoid(el) ** 2).sum(-1)
            loss = per.sum() + cfg.w_shape * ((shape_of(shape_logit) - 0.5) ** 2).sum()
            if cfg.height_m is not None and model.kind == "body":
                rv = model.rest_vertices(shape_of(shape_logit))[0, :, 1]
                loss = loss + cfg.w_height * (rv.max() - rv.min() - cfg.height_m) ** 2
            loss.backward()
            opt.step()
            last = per.detach()
            if log is not None and (it % 20 == 0 or it == n_iter - 1):
                log.append(float(loss.detach()))
        return last

    labellings = [False, True] if (model.kind == "body" and cfg.try_swap) else [False]
    best = [None] * N
    swapped = [False] * N
    for swap in labellings:
        with torch.no_grad():
            for i in range(N):
                root.data[i] = torch.tensor(init_root(world[i], swap), dtype=torch.float32, device=dev)
            theta.data.zero_()
            kp_sw = kp[:, list(MIRROR_POSE)] if swap else kp
            conf_sw = conf[:, list(MIRROR_POSE)] if swap else conf
            trans.data[:] = init_trans(root.data, kp_sw, conf_sw, list(range(N)))
        wl = None
        if all(w.shape == (len(km.names), 3) for w in world):
            wl = torch.tensor(np.array([w[list(MIRROR_POSE)] if swap else w for w in world]), dtype=torch.float32, device=dev)
        run_stage([theta, root, trans], cfg.iters_3d, {"3d"}, kp_=kp_sw, conf_=conf_sw, wl_=wl, log=losses["stage0"])
        with torch.no_grad():  # compare the labellings by their keypoint energy and limit excursions
            out, k3, uv, z = forward(theta, root, trans, expr_logit, shape_logit)
            e = cfg.w_kp * kp_energy(uv, kp_sw, conf_sw) + cfg.w_limits * limit_penalty(theta, lim)
        for i in range(N):
            if best[i] is None or float(e[i]) < best[i][0]:
                best[i] = (float(e[i]), theta.data[i].clone(), root.data[i].clone(), trans.data[i].clone())
                swapped[i] = swap
    with torch.no_grad():
        for i in range(N):
            theta.data[i], root.data[i], trans.data[i] = best[i][1], best[i][2], best[i][3]
    perm = torch.tensor([list(MIRROR_POSE) if s else list(range(len(km.names))) for s in swapped], device=dev)
    kp_f = torch.gather(kp, 1, perm[..., None].expand(-1, -1, 3))
    conf_f = torch.gather(conf, 1, perm)
    run_stage([theta, root, trans, shape_logit, expr_logit], cfg.iters_kp, set(), kp_=kp_f, conf_=conf_f, log=losses["stage1"])
    if cfg.iters_sil:
        run_stage([theta, root, trans, shape_logit, expr_logit], cfg.iters_sil, {"sil"}, kp_=kp_f, conf_=conf_f, log=losses["stage2"])

    with torch.no_grad():
        out, k3, uv, z = forward(theta, root, trans, expr_logit, shape_logit)
        err = ((uv - kp_f[..., :2]) ** 2).sum(-1).sqrt()
        used = conf_f > 0
        kp_err = [(float(err[i][used[i]].mean()) if used[i].any() else float("nan")) for i in range(N)]
        sil = silhouette(out.vertices, faces, K, trans, size, size)
        tgt = mask_t > 0.5
        pm = sil > 0.5
        iou = [float((pm[i] & tgt[i]).sum() / (pm[i] | tgt[i]).sum().clamp_min(1)) for i in range(N)]
        pose = full_pose(theta, root).cpu().numpy()
        expr = expression(expr_logit)
        w2c = torch.eye(4).repeat(N, 1, 1)
        w2c[:, :3, :3] = R0
        w2c[:, :3, 3] = trans.cpu()
    res = FitResult(
        shape=shape_of(shape_logit)[0].detach().cpu().numpy().astype(np.float32),
        pose=pose.astype(np.float32),
        expression=(expr.cpu().numpy() if expr is not None else np.zeros((N, 0))).astype(np.float32),
        w2c=w2c.numpy().astype(np.float32), K=K.cpu().numpy().astype(np.float32),
        keypoint_error_px=kp_err, silhouette_iou=iou, swapped=swapped, seconds=time.time() - t_start, losses=losses,
    )
    if progress:
        for i, im in enumerate(images):
            print(f"[fit] {im.get('file', i)}: keypoint error {kp_err[i]:.1f} px, silhouette IoU {iou[i]:.3f}"
                  f"{' (left/right swapped)' if swapped[i] else ''}", file=sys.stderr)
        print(f"[fit] {N} photos in {res.seconds:.1f} s", file=sys.stderr)
    return res


def fit_album(preprocessed_dir, out_dir, cfg: Optional[FitConfig] = None, *, eval_from=None, name: Optional[str] = None,
              progress: bool = True, overwrite: bool = True) -> Path:
    """Fit a preprocessed album (:func:`havefun.data.photos.preprocess_album`) and write it as a subject
    of the dataset format (docs/DATA.md) to ``out_dir``, ready for ``havefun.reconstruct``.

    ``eval_from``: a subject folder whose ``eval`` split is copied in (benchmarks: evaluate a
    reconstruction from fitted parameters on the true evaluation views).

    Raises:
        AlbumError / FitError: nothing usable to fit, or a bad input (named).
    """
    cfg = cfg or FitConfig()
    pre = load_preprocessed(preprocessed_dir)
    if pre["kind"] != cfg.kind:
        raise FitError(f"{preprocessed_dir}: the album was preprocessed as kind={pre['kind']!r} but the fit has kind={cfg.kind!r}")
    model = load_model(cfg.kind, device=cfg.device)
    images = pre["images"]
    res = fit_frames(model, images, cfg, progress=progress)
    frames = []
    with torch.no_grad():
        root_head = model.rest_joints(torch.as_tensor(res.shape)[None].to(model.device))[0, 0].cpu().numpy()
    for i, im in enumerate(images):
        # the viewpoint in the body's own frame (the root rotation undone): polar from its up axis,
        # azimuth from its front, as the benchmarks' views are given
        Rr = _rotvec_to_matrix(res.pose[i, 0].astype(np.float64))
        centre = -R0.double().numpy().T @ res.w2c[i, :3, 3].astype(np.float64)
        d = Rr.T @ (centre - root_head)
        r = float(np.linalg.norm(d))
        view = View(polar=math.degrees(math.acos(max(-1.0, min(1.0, d[1] / r)))), azimuth=math.degrees(math.atan2(d[0], d[2])), radius=r)
        frames.append(Frame(
            K=res.K[i], w2c=res.w2c[i], pose=res.pose[i], transl=np.zeros(3, np.float32), expression=res.expression[i],
            rgb=im["rgb"], mask=im["mask"][..., None], keypoints=np.asarray(im["keypoints"], np.float32),
            keypoint_layout=im["keypoint_layout"], view=view,
            extra={"photo": im["file"], "crop": im["crop"], "focal_source": im["focal_source"], "mirrored": im["mirrored"],
                   "fit": {"keypoint_error_px": round(res.keypoint_error_px[i], 3), "silhouette_iou": round(res.silhouette_iou[i], 4),
                           "left_right_swapped": bool(res.swapped[i])}},
        ))
    eval_frames = []
    if eval_from is not None:
        eval_frames = load_subject(eval_from, splits=("train", "eval"), shots=1).eval
    failed = pre.get("failed", {})
    meta = SubjectMeta(
        kind=cfg.kind, model=MODEL_IDS[cfg.kind], num_joints=model.num_joints, num_shape=model.num_shape, num_expr=model.num_expr,
        shape=res.shape, name=name, source="photos",
        notes=f"fitted by havefun.fitting from {len(images)} photos of {pre['folder']}",
        shape_names=list(model.shape_names), expression_names=list(model.expression_names), joint_names=list(model.joint_names),
        extra={"fit": {"config": asdict(cfg), "seconds": round(res.seconds, 2),
                       "keypoint_error_px": [round(x, 3) for x in res.keypoint_error_px],
                       "silhouette_iou": [round(x, 4) for x in res.silhouette_iou]},
               "preprocess": {"folder": pre["folder"], "failed": failed, "mediapipe": pre.get("mediapipe")},
               **({"eval_from": str(eval_from)} if eval_from is not None else {})},
    )
    dst = Path(out_dir)
    write_subject(dst, meta, frames, eval_frames, overwrite=overwrite)
    return dst
