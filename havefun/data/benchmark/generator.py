"""FS-Anny-Body and FS-Anny-Hand: few-shot benchmarks built from the open Anny models.

The analogues of the paper's FS-XHumans and FS-DART (supplement, "Dataset Details"), with the same
protocol: per identity, 8 training images in varied poses and viewpoints (the first N form the
N-shot set) and 24 evaluation views of the canonical pose (A-pose body, flat hand) from
sphere-distributed viewpoints.

* **Identities** (:mod:`havefun.data.benchmark.appearance`): Anny phenotype shape, a procedural UV texture
  (skin, garments with patterns, hair, face details / moles, scars, nail polish, palm lines), and
  for bodies off-template geometry (loose clothing, skirts, hair volume).
* **Poses** (:mod:`havefun.data.benchmark.poses`): plausible, within joint limits, with facial expressions.
* **Views**: the authors' layout — polar 90° (the horizon), azimuths 0, 180, 45, −45, 90, −90,
  135, −135 in that order, so 2 shots = front + back (palm + back of the hand), 4 shots add the two
  front diagonals, 8 shots every 45°.
* **Truth** is rendered with the project's rasterizer at ``supersample``× the resolution and
  box-downsampled, on a plain white background, with Lambertian shading under fixed world lights
  (on by default: real photos mix albedo and illumination).
* **Simulated estimator inputs** (``noise_level`` scales every term; 0 gives exact truth):
  masks with smooth boundary errors of a few pixels, over-smoothed normal maps with a smooth error
  field (~20° mean angular error at level 1, as monocular estimators), scale-free depth (an unknown
  affine function of z plus smooth low-frequency error, ``depth_kind = "relative"``), and body-model
  parameters with fitting error (pose, translation per image; shape once per subject). The exact values are kept in
  each frame's ``extra["truth"]``.

Deterministic from the seed. Three disjoint splits of identities (docs/DATA.md): ``eval``
(``EVAL_SEED_BASE + i``) only for the reported tables, ``val`` (``VAL_SEED_BASE + i``) for every
choice of a default or a hyper-parameter, and ``prior`` (``PRIOR_SEED_BASE + i``) for training the
view-conditioned diffusion prior, never evaluated on.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from havefun.body import load_model
from havefun.data.benchmark import appearance
from havefun.data.benchmark.poses import _matrix_to_rotvec, _rotvec_to_matrix, sample_body_pose, sample_expression, sample_hand_pose
from havefun.data.format import Frame, SubjectMeta, View, write_subject
from havefun.geometry.drivable import pose_mesh
from havefun.render import cameras_from_spherical, fibonacci_sphere, render_mesh
from havefun.render.camera import spherical_to_cartesian
from havefun.render.mesh_renderer import vertex_normals

__all__ = [
    "NoiseConfig",
    "BenchmarkConfig",
    "TRAIN_AZIMUTHS",
    "EVAL_SEED_BASE",
    "VAL_SEED_BASE",
    "PRIOR_SEED_BASE",
    "SPLITS",
    "subject_seed",
    "subject_name",
    "generate_subject",
    "generate_split",
    "Identity",
    "make_identity",
    "render_truth",
    "posed_vertices",
    "fit_view_cameras",
]

TRAIN_AZIMUTHS = (0.0, 180.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0)
EVAL_POLAR_RANGE = (30.0, 150.0)  # the evaluation views' band of polar angles (havefun.render.sphere_cameras)
EVAL_SEED_BASE = 1000
VAL_SEED_BASE = 200_000
PRIOR_SEED_BASE = 500_000
#: split -> seed base; the ranges are disjoint for up to 199,000 identities per split
SPLITS = {"eval": EVAL_SEED_BASE, "val": VAL_SEED_BASE, "prior": PRIOR_SEED_BASE}
MODEL_IDS = {"body": "anny-body", "hand": "anny-hand"}
SOURCES = {"body": "fs-anny-body", "hand": "fs-anny-hand"}


@dataclass
class NoiseConfig:
    """Simulated estimator noise; every term is multiplied by ``level`` (0 = exact truth).

    Level 1 aims at what real estimators give (docs/DATA.md has the review and the measured
    errors): monocular normals off by ~20° on average (smooth, over-smoothed, wrong in the large
    rather than per pixel), depth known only up to an unknown scale and shift with a smooth error of
    a few cm, masks whose boundary is off by a few pixels, a fitted pose off by a few degrees per
    joint and shape and translation off by a few cm.
    """

    level: float = 1.0
    mask_boundary: float = 0.012  # blur scale of the boundary error, fraction of the image size (about 3 px of boundary error at 512², 0.8 px at 128²)
    normal_blur: float = 0.008  # blur sigma of the normal maps (estimators are over-smooth), fraction of the image size
    normal_field: float = 0.45  # amplitude of a smooth random vector field added to the unit normals (the bulk of the ~20° error)
    normal_sigma: float = 0.05  # per-pixel noise on each normal component
    normal_tilt_deg: float = 5.0  # a global bias rotation of the whole normal map
    depth_error_rel: float = 0.02  # smooth depth error as a fraction of the camera distance (±6 cm peak at 3.2 m)
    pose_sigma_deg: float = 2.0  # fitting error per bone and axis (a random rotation composed onto each bone; ~3° per joint)
    transl_sigma_m: float = 0.02  # per image, in metres for bodies; scaled by the subject size (0.1) for hands
    shape_sigma: float = 0.02  # one error per subject on each shape parameter (Anny phenotypes in [0, 1]; SMPL: times shape_scale)


@dataclass
class BenchmarkConfig:
    kind: str = "body"
    resolution: int = 512
    supersample: int = 2
    n_train: int = 8
    n_eval: int = 24
    texture_resolution: int = 1024
    shading: bool = True
    ambient: float = 0.45
    radius: Optional[float] = None  # camera distance; default 3.2 (body) / 0.5 (hand)
    fov_y_deg: Optional[float] = None  # default 34° (body) / 30° (hand)
    view_jitter_deg: float = 0.0  # random jitter of the training viewpoints
    noise: NoiseConfig = field(default_factory=NoiseConfig)

    def __post_init__(self) -> None:
        if self.kind not in MODEL_IDS:
            raise ValueError(f"BenchmarkConfig: kind must be 'body' or 'hand', got {self.kind!r}")
        if self.resolution < 16 or self.supersample < 1:
            raise ValueError(f"BenchmarkConfig: need resolution >= 16 and supersample >= 1, got {self.resolution}, {self.supersample}")
        if not (1 <= self.n_train <= len(TRAIN_AZIMUTHS)):
            raise ValueError(f"BenchmarkConfig: n_train must be in 1..{len(TRAIN_AZIMUTHS)}, got {self.n_train}")
        if self.n_eval < 1:
            raise ValueError(f"BenchmarkConfig: n_eval must be positive, got {self.n_eval}")
        if self.radius is None:
            self.radius = 3.2 if self.kind == "body" else 0.5
        if self.fov_y_deg is None:
            self.fov_y_deg = 34.0 if self.kind == "body" else 30.0


def _source(model, kind: str) -> str:
    """``fs-anny-body`` / ``fs-anny-hand`` (Anny), ``fs-smplx-body`` / ``fs-mano-hand`` (the licensed backends)."""
    backend = getattr(model, "backend", "anny")
    return SOURCES[kind] if backend == "anny" else f"fs-{backend}-{kind}"


def subject_seed(split: str, index: int) -> int:
    """The identity seed of subject ``index`` of ``split`` (``eval`` | ``val`` | ``prior``)."""
    if split not in SPLITS:
        raise ValueError(f"subject_seed(): split must be one of {sorted(SPLITS)}, got {split!r}")
    if not 0 <= int(index) < 199_000:
        raise ValueError(f"subject_seed(): index must be in [0, 199000) so that the splits stay disjoint, got {index}")
    return SPLITS[split] + int(index)


def subject_name(kind: str, split: str, index: int) -> str:
    return f"{kind}_{split}_{int(index):03d}"


# ------------------------------------------------------------------------------------------ identity
@dataclass
class Identity:
    """Everything that makes one subject: shape, texture, canonical geometry."""

    kind: str
    seed: int
    shape: torch.Tensor  # [S]
    texture: torch.Tensor  # [R, R, 3]
    canonical_verts: torch.Tensor  # [V, 3] canonical pose, offsets included
    offsets: torch.Tensor  # [V, 3] canonical offsets from the template
    description: dict


def _lights(kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    dirs = torch.tensor([[0.4, 0.7, 1.0], [-0.6, 0.3, -0.8], [0.0, -1.0, 0.3]])
    cols = torch.tensor([[0.55, 0.55, 0.53], [0.25, 0.26, 0.28], [0.08, 0.08, 0.08]])
    return dirs, cols


def _shape_from_unit(model, unit) -> torch.Tensor:
    """Shape parameters from samples ``unit`` in [0, 1] (centred at 0.5): Anny's phenotypes are the
    samples themselves; other backends spread them around their default by ``model.shape_scale``
    (SMPL betas: ``(u - 0.5) / 0.18``, i.e. standard-normal betas clipped to ±2.5)."""
    u = torch.as_tensor(np.asarray(unit, dtype=np.float64), dtype=torch.float32)
    if getattr(model, "backend", "anny") == "anny":
        return u
    return (model.shape_default.detach().cpu().float() + (u - 0.5) * float(model.shape_scale)).float()


def make_identity(model, kind: str, seed: int, texture_resolution: int = 1024) -> Identity:
    """Sample and paint one identity (deterministic in ``seed``)."""

    if kind == "body":
        desc = appearance.sample_body_identity(seed, model.num_shape)
        shape = _shape_from_unit(model, desc.shape)
        if getattr(model, "backend", "anny") != "anny":
            desc.shape = [float(s) for s in shape]
        verts, _ = model.template(shape)
        tex, vmask = appearance.paint_body_texture(desc, model, verts, texture_resolution)
        offsets = appearance.body_offsets(desc, model, verts, vmask)
    else:
        rng = np.random.default_rng([seed, 0x5A])
        shape = _shape_from_unit(model, np.clip(rng.normal(0.5, 0.18, size=model.num_shape), 0.05, 0.95))
        verts, _ = model.template(shape)

        dorsal_dir = torch.tensor([0.0, 0.0, -1.0])  # docs/BODY_MODELS.md: +Z is the palm normal
        dorsal = (vertex_normals(verts, model.faces) @ dorsal_dir) > 0.3
        desc = appearance.sample_hand_identity(seed, model.num_shape, verts, dorsal)
        desc.shape = [float(s) for s in shape]
        tex = appearance.paint_hand_texture(desc, model, verts, dorsal_dir, min(texture_resolution, 1024))
        offsets = torch.zeros_like(verts)
    return Identity(
        kind=kind,
        seed=int(seed),
        shape=shape,
        texture=torch.from_numpy(tex),
        canonical_verts=(verts + offsets).detach(),
        offsets=offsets.detach(),
        description=desc.to_dict(),
    )


# ------------------------------------------------------------------------------------------ rendering
def render_truth(model, ident: Identity, pose: torch.Tensor, expression: Optional[torch.Tensor], cams, cfg: BenchmarkConfig) -> dict:
    """Render the identity in ``pose`` for ``cams`` (supersampled, then box-downsampled).

    Returns numpy float32 maps for each camera: rgb [B,H,W,3], mask [B,H,W,1], normal [B,H,W,3]
    (world, unit, 0 outside), depth [B,H,W,1] (camera z in metres, 0 outside).
    """
    ss = cfg.supersample
    big = cams.resize(cams.width * ss, cams.height * ss)
    posed = pose_mesh(ident.canonical_verts, model.skin_weights, model, pose[None], shape=ident.shape[None],
                      E=model.expr_dirs if model.num_expr > 0 else None, expression=None if expression is None else expression[None])[0]
    lights = (*_lights(cfg.kind), cfg.ambient) if cfg.shading else None
    with torch.no_grad():
        out = render_mesh(posed, model.faces, big, uv=model.uv, face_uv=model.face_uv, texture=ident.texture, lights=lights)

    def down(x):  # [B, H*ss, W*ss, C] -> [B, H, W, C] box filter
        return F.avg_pool2d(x.permute(0, 3, 1, 2), ss).permute(0, 2, 3, 1) if ss > 1 else x

    cover = (out.rast[..., 3:4] > 0).float()
    mask = down(out.mask.clamp(0, 1))
    hard = down(cover)
    rgb = down(out.rgb.clamp(0, 1))
    normal = down(out.normal * cover)
    normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-8) * (hard > 0)
    depth = down(out.depth * cover) / hard.clamp_min(1e-8) * (hard > 0)
    return {k: v.numpy().astype(np.float32) for k, v in dict(rgb=rgb, mask=mask, normal=normal, depth=depth).items()}


def _smooth_field(rng: np.random.Generator, h: int, w: int, cells: int = 6) -> np.ndarray:
    """A smooth random field in about [-1, 1] (bicubic upsampling of a coarse Gaussian grid)."""
    import cv2

    g = rng.normal(size=(cells, cells)).astype(np.float32)
    return np.clip(cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC) / 1.5, -1.5, 1.5)


def _simulate_estimates(maps: dict, i: int, cam_dist: float, rng: np.random.Generator, noise: NoiseConfig) -> dict:
    """Estimator-like mask, normal and depth from the truth of view ``i`` (see module docstring)."""
    import cv2

    L = float(noise.level)
    mask = maps["mask"][i]
    normal = maps["normal"][i]
    depth = maps["depth"][i]
    if L <= 0:
        return {"mask": mask.copy(), "normal": normal.copy(), "depth": depth.copy(), "depth_kind": "metric"}
    h, w = mask.shape[:2]
    # masks: threshold a blurred mask at a smoothly varying level -> boundary moves by ~ +-px
    px = noise.mask_boundary * L * max(h, w)
    soft = cv2.GaussianBlur(mask[..., 0], (0, 0), max(px, 0.3))
    thr = 0.5 + 0.35 * _smooth_field(rng, h, w)
    est_mask = (soft > np.clip(thr, 0.05, 0.95)).astype(np.float32)[..., None]
    # normals: blur, a smooth random vector field (low-frequency error), per-pixel noise, a global tilt
    n = cv2.GaussianBlur(normal, (0, 0), max(noise.normal_blur * L * max(h, w), 0.3))
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    field = np.stack([_smooth_field(rng, h, w, 8) for _ in range(3)], axis=-1)
    n = n + noise.normal_field * L * field
    n = n + rng.normal(scale=noise.normal_sigma * L, size=n.shape).astype(np.float32)
    ang = math.radians(noise.normal_tilt_deg * L)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K
    n = n @ R.T.astype(np.float32)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-8)
    inside = est_mask[..., 0] > 0.5
    n[~inside] = 0.0
    # depth: unknown affine function of z + smooth error, defined inside the estimated mask
    z = depth[..., 0]
    zmed = float(np.median(z[z > 0])) if (z > 0).any() else cam_dist
    zf = np.where(z > 0, z, cv2.dilate(z, np.ones((5, 5), np.float32), iterations=3))
    zf = np.where(zf > 0, zf, zmed)
    err = noise.depth_error_rel * L * cam_dist * _smooth_field(rng, h, w, 4)
    scale, shift = float(rng.uniform(0.5, 2.0)), float(rng.uniform(-1.0, 1.0))
    rel = (scale * (zf + err - zmed) + 1.0 + 0.1 * shift).astype(np.float32)
    rel = np.maximum(rel, 1e-3)
    rel[~inside] = 0.0
    return {"mask": est_mask, "normal": n.astype(np.float32), "depth": rel[..., None], "depth_kind": "relative"}


def _noisy_params(pose, transl, rng, noise: NoiseConfig, size_m: float):

    L = float(noise.level)
    if L <= 0:
        return pose.clone(), transl.clone()
    p = pose.double().numpy().copy()
    sig = math.radians(noise.pose_sigma_deg) * L
    for b in range(p.shape[0]):
        d = rng.normal(scale=sig, size=3)
        p[b] = _matrix_to_rotvec(_rotvec_to_matrix(d) @ _rotvec_to_matrix(p[b]))
    t = transl.numpy() + rng.normal(scale=noise.transl_sigma_m * L * size_m, size=3)
    return torch.from_numpy(p).float(), torch.from_numpy(t).float()


@torch.no_grad()
def _root_offset(model, shape_true: torch.Tensor, shape_est: torch.Tensor) -> torch.Tensor:
    """float ``[3]``: the true rest root joint minus the estimated shape's (a translation that
    puts the estimated-shape model's root where the subject's is, in any pose; zeros if equal)."""
    if torch.equal(shape_true.float(), shape_est.float()):
        return torch.zeros(3)
    j = model.rest_joints(torch.stack([shape_true.float(), shape_est.float()]).to(model.device))[:, 0].cpu()
    return (j[0] - j[1]).float()


def _noisy_shape(shape, rng, noise: NoiseConfig, shape_scale: float = 1.0, shape_range=(0.0, 1.0)) -> torch.Tensor:
    """The subject's shape as a fitter would report it: one error for the whole subject (a fit
    estimates one shape from all the images), clipped to the model's range."""
    L = float(noise.level)
    if L <= 0:
        return shape.clone()
    s = np.clip(shape.numpy() + rng.normal(scale=noise.shape_sigma * L, size=shape.shape) * shape_scale, *shape_range)
    return torch.from_numpy(s).float()


def _fitting_radius(points: torch.Tensor, centre: torch.Tensor, polar, azim, fov_y_deg: float, margin: float = 1.08) -> torch.Tensor:
    """Per view, the camera distance at which ``points [N, 3]`` fit in the (square) frame.

    For the view direction ``d`` (from the target to the camera), the points' largest distance
    from the viewing axis must fit in the half field of view, seen from the points' nearest depth.
    """

    d = spherical_to_cartesian(torch.as_tensor(polar).reshape(-1), torch.as_tensor(azim).reshape(-1), 1.0)  # [n, 3]
    rel = points - centre  # [N, 3]
    along = rel @ d.T  # [N, n]
    perp = (rel.pow(2).sum(-1, keepdim=True) - along.pow(2)).clamp_min(0).sqrt()
    return (perp.max(0).values * margin / math.tan(math.radians(fov_y_deg) / 2) + along.max(0).values)


def posed_vertices(model, ident, pose) -> torch.Tensor:
    """The identity's canonical vertices (clothing and hair offsets included) skinned to ``pose`` [J, 3]."""
    return pose_mesh(ident.canonical_verts, model.skin_weights, model, pose[None], shape=ident.shape[None])[0].detach()


def fit_view_cameras(points: torch.Tensor, polar, azim, cfg: BenchmarkConfig, shared_radius: bool):
    """Cameras at the viewpoints, aimed at the bounding-box centre of ``points``, at the default
    distance or farther where the subject would not fit; ``shared_radius``: one distance for all."""

    lo, hi = points.min(0).values, points.max(0).values
    centre = (lo + hi) / 2
    need = _fitting_radius(points, centre, polar, azim, cfg.fov_y_deg)
    radius = need.clamp_min(cfg.radius)
    if shared_radius:
        radius = radius.max().expand_as(radius)
    r = float(radius.max())
    cams = cameras_from_spherical(
        polar, azim, radius, target=tuple(centre.tolist()), fov_y_deg=cfg.fov_y_deg,
        width=cfg.resolution, height=cfg.resolution, near=0.02 * r, far=10.0 * r,
    )
    return cams, radius, centre


def generate_subject(model, kind: str, seed: int, out_dir, cfg: Optional[BenchmarkConfig] = None, name: Optional[str] = None, overwrite: bool = False) -> Path:
    """Generate one subject into ``out_dir`` (the dataset format of docs/DATA.md), atomically."""

    cfg = cfg or BenchmarkConfig(kind=kind)
    if cfg.kind != kind:
        raise ValueError(f"generate_subject(): cfg.kind={cfg.kind!r} but kind={kind!r}")
    rng = np.random.default_rng([seed, 0x7E57])  # poses and views
    rng_noise = np.random.default_rng([seed, 0x401E])  # estimator noise: its own stream, so the
    # photos of a subject are the same at every noise level
    ident = make_identity(model, kind, seed, cfg.texture_resolution)
    size_m = 1.0 if kind == "body" else 0.1
    # the shared shape as a fitter would report it (noisy when noise is on; its own random stream)
    shape_est = _noisy_shape(ident.shape, np.random.default_rng([seed, 0x5A9E]), cfg.noise,
                             getattr(model, "shape_scale", 1.0), getattr(model, "shape_range", (0.0, 1.0))).numpy()
    # A fitter places the model where the image shows the subject: with another shape the model's
    # rest geometry sits elsewhere (the hand's wrist moves ~1.5 cm with Anny's body phenotypes), so
    # the fitted translation puts the estimated shape's root joint on the true one before its own
    # error is added; the evaluation poses the avatar root-aligned alike (noise-free). 0 without noise.
    root_offset = _root_offset(model, ident.shape, torch.from_numpy(shape_est))
    train_frames, truths = [], []
    for i in range(cfg.n_train):
        if kind == "body":
            pose, arch = sample_body_pose(model, rng, shape=ident.shape[None])
            expr = sample_expression(model.num_expr, rng)
        else:
            pose = sample_hand_pose(model, rng, torch.tensor([0.0, 0.0, 1.0]), shape=ident.shape[None])
            arch, expr = "hand", torch.zeros(0)
        polar = 90.0 + float(rng.uniform(-1, 1)) * cfg.view_jitter_deg
        azim = TRAIN_AZIMUTHS[i] + float(rng.uniform(-1, 1)) * cfg.view_jitter_deg
        cams, radius, _ = fit_view_cameras(posed_vertices(model, ident, pose), polar, azim, cfg, shared_radius=False)
        radius = float(radius[0])
        maps = render_truth(model, ident, pose, expr if expr.numel() else None, cams, cfg)
        est = _simulate_estimates(maps, 0, radius, rng_noise, cfg.noise)
        transl = torch.zeros(3)
        n_pose, n_transl = _noisy_params(pose, transl + root_offset, rng_noise, cfg.noise, size_m)
        truth = {"pose": pose.tolist(), "transl": transl.tolist(), "expression": expr.tolist(), "archetype": arch}
        truths.append(truth)
        train_frames.append(
            Frame(
                K=cams.K[0].numpy(), w2c=cams.w2c[0].numpy(), pose=n_pose.numpy(), transl=n_transl.numpy(),
                expression=expr.numpy() if kind == "body" else np.zeros(0, np.float32),
                rgb=maps["rgb"][0], mask=est["mask"], normal=est["normal"], depth=est["depth"], depth_kind=est["depth_kind"],
                view=View(polar=polar, azimuth=azim, radius=radius),
                extra={"truth": truth},
            )
        )
    # evaluation: canonical pose, neutral expression, sphere-distributed views, exact maps
    pose_c = model.canonical_pose()
    e_polar, e_azim = fibonacci_sphere(cfg.n_eval, EVAL_POLAR_RANGE)
    ecams, _, centre = fit_view_cameras(posed_vertices(model, ident, pose_c), e_polar, e_azim, cfg, shared_radius=True)
    eval_frames = []
    for i0 in range(0, cfg.n_eval, 8):  # render a few views per call (memory at 2x supersampling)
        sub = ecams[i0:i0 + 8]
        maps = render_truth(model, ident, pose_c, None, sub, cfg)
        for j in range(len(sub)):
            c = sub.centers[j] - centre
            r = float(c.norm())
            eval_frames.append(
                Frame(
                    K=sub.K[j].numpy(), w2c=sub.w2c[j].numpy(), pose=pose_c.numpy(), transl=root_offset.numpy().astype(np.float32),
                    expression=np.zeros(model.num_expr, np.float32), rgb=maps["rgb"][j], mask=maps["mask"][j],
                    normal=maps["normal"][j], depth=maps["depth"][j], depth_kind="metric",
                    view=View(polar=math.degrees(math.acos(float(c[1]) / r)), azimuth=math.degrees(math.atan2(float(c[0]), float(c[2]))), radius=r),
                )
            )
    meta = SubjectMeta(
        kind=kind, model=getattr(model, "model_id", MODEL_IDS[kind]), num_joints=model.num_joints, num_shape=model.num_shape, num_expr=model.num_expr,
        shape=shape_est.astype(np.float32), name=name, source=_source(model, kind), seed=int(seed),
        notes=f"generated by havefun.data.benchmark at {cfg.resolution}px, supersample {cfg.supersample}",
        noise=asdict(cfg.noise), shape_names=list(model.shape_names), expression_names=list(model.expression_names),
        joint_names=list(model.joint_names),
        extra={"truth": {"shape": ident.shape.tolist(), "identity": ident.description}, "config": {k: v for k, v in asdict(cfg).items() if k != "noise"}},
    )
    dst = Path(out_dir)
    # the true surface in the evaluation pose (the geometry metrics compare the avatar with it)
    gt_mesh = (posed_vertices(model, ident, pose_c).numpy(), model.faces.cpu().numpy())
    write_subject(dst, meta, train_frames, eval_frames, overwrite=overwrite, gt_mesh=gt_mesh)
    return dst


def generate_split(kind: str, split: str, count: int, out_root, cfg: Optional[BenchmarkConfig] = None, start: int = 0, overwrite: bool = False,
                   progress: bool = True, model=None) -> list[Path]:
    """Generate ``count`` subjects of ``split`` (``"eval"``, ``"val"`` or ``"prior"``) under ``out_root``
    (with ``model``, default the Anny model of ``kind``)."""

    model = model if model is not None else load_model(kind)
    cfg = cfg or BenchmarkConfig(kind=kind)
    out = []
    for i in range(start, start + count):
        name = subject_name(kind, split, i)
        t0 = time.time()
        out.append(generate_subject(model, kind, subject_seed(split, i), Path(out_root) / name, cfg, name=name, overwrite=overwrite))
        if progress:
            print(f"[benchmark] {name}: {time.time() - t0:.1f} s -> {out[-1]}", file=sys.stderr)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m havefun.data.benchmark", description=__doc__.split("\n\n")[0])
    p.add_argument("--kind", choices=["body", "hand"], required=True)
    p.add_argument("--split", choices=sorted(SPLITS), default="eval",
                   help="eval: the reported tables; val: choosing defaults and hyper-parameters; prior: the diffusion prior's training data")
    p.add_argument("--count", type=int, default=1)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--out", required=True, help="output root; subjects go to OUT/<kind>_<split>_<i>")
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--supersample", type=int, default=2)
    p.add_argument("--n-eval", type=int, default=24)
    p.add_argument("--texture-resolution", type=int, default=1024)
    p.add_argument("--noise-level", type=float, default=1.0)
    p.add_argument("--no-shading", action="store_true")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--model", choices=["anny", "smplx", "mano"], default="anny", help="body model backend (smplx: body, mano: hand)")
    p.add_argument("--model-dir", default=None, help="folder with SMPLX_*.npz|pkl / MANO_*.pkl (default $HAVEFUN_MODEL_DIR)")
    p.add_argument("--gender", default="neutral", help="SMPL-X gender: neutral | male | female")
    a = p.parse_args(argv)

    if a.model != "anny" and {"body": "smplx", "hand": "mano"}[a.kind] != a.model:
        p.error(f"--model {a.model} is not a {a.kind} model (body: anny | smplx, hand: anny | mano)")
    model = load_model(a.kind, backend=a.model, model_dir=a.model_dir, gender=a.gender)
    cfg = BenchmarkConfig(kind=a.kind, resolution=a.resolution, supersample=a.supersample, n_eval=a.n_eval,
                          texture_resolution=a.texture_resolution, shading=not a.no_shading, noise=NoiseConfig(level=a.noise_level))
    generate_split(a.kind, a.split, a.count, a.out, cfg, start=a.start, overwrite=a.overwrite, model=model)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
