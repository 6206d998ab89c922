"""The schemas of ``reconstruct`` and of the apps on its subjects and runs (``generate``, ``evaluate``, ``animate``),
and the parametric-model choice they share (:class:`ModelOptions`). See :mod:`havefun.config`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, List, Optional

from omegaconf import MISSING

from havefun.avatar import RepresentationConfig, TextureConfig  # noqa: F401 (TextureConfig: the model.texture schema)
from havefun.geometry.tetgrid import GRID_PRESETS
from havefun.guidance.base import GuidanceConfig
from havefun.variants import check_shots

__all__ = [
    "ModelOptions",
    "model_kwargs",
    "check_model_choice",
    "DataConfig",
    "ModelConfig",
    "LossConfig",
    "OptimConfig",
    "ReconstructConfig",
    "EvaluateConfig",
    "AnimateConfig",
    "GenerateConfig",
    "validate_reconstruct",
    "shot_factor",
    "sdf_residual_for_shots",
    "crop_weight_for_shots",
    "grid_for_views",
    "model_for_views",
    "loss_for_views",
]


@dataclass
class ModelOptions:
    """Options of the licensed backends (``body_model=smplx``, ``hand_model=mano``); Anny ignores them."""

    gender: str = "neutral"  # SMPL-X: neutral | male | female (SMPLX_<GENDER>.npz / .pkl)
    side: str = "right"  # MANO: right | left (MANO_<SIDE>.pkl); the benchmark's hand is a right hand
    num_betas: int = 10  # shape coefficients (SMPL-X up to 300 with the 2020 files, MANO up to 10)
    num_expression: int = 10  # SMPL-X expression coefficients (up to 100 / 10)
    pose_correctives: bool = True  # SMPL-X / MANO pose blendshapes in the model's forward()


def model_kwargs(kind: str, body_model: str = "anny", hand_model: str = "anny", model_dir: Optional[str] = None,
                 options: Optional[ModelOptions] = None) -> dict:
    """Keyword arguments of :func:`havefun.body.load_model` (after ``kind``) for a config's choice."""
    backend = body_model if kind == "body" else hand_model
    if backend == "anny":
        return {"backend": "anny"}
    o = options or ModelOptions()
    kw = {"backend": backend, "model_dir": model_dir, "num_betas": o.num_betas, "pose_correctives": o.pose_correctives}
    if backend == "smplx":
        kw.update(gender=o.gender, num_expression=o.num_expression)
    else:
        kw.update(side=o.side)
    return kw


def check_model_choice(body_model: str, hand_model: str, options: Optional[ModelOptions]) -> list[str]:
    """Problems of a config's model choice (empty when fine)."""
    from havefun.body import BACKENDS
    from havefun.body.smpl_model import GENDERS, SIDES

    problems = []
    if body_model not in BACKENDS["body"]:
        problems.append(f"body_model must be one of {list(BACKENDS['body'])}, got {body_model!r}")
    if hand_model not in BACKENDS["hand"]:
        problems.append(f"hand_model must be one of {list(BACKENDS['hand'])}, got {hand_model!r}")
    o = options or ModelOptions()
    if o.gender not in GENDERS:
        problems.append(f"model_options.gender must be one of {list(GENDERS)}, got {o.gender!r}")
    if o.side not in SIDES:
        problems.append(f"model_options.side must be one of {list(SIDES)}, got {o.side!r}")
    if o.num_betas < 1:
        problems.append(f"model_options.num_betas must be >= 1, got {o.num_betas}")
    if o.num_expression < 0:
        problems.append(f"model_options.num_expression must be >= 0, got {o.num_expression}")
    return problems


@dataclass
class DataConfig:
    subject_dir: str = MISSING  # a subject folder of the dataset format (docs/DATA.md)
    shots: int = 4  # the first N training images
    resolution: Optional[int] = None  # train at this square resolution (images are resized); None = as stored


@dataclass
class ModelConfig(RepresentationConfig):
    """The representation: :class:`havefun.avatar.RepresentationConfig` (grid, texture, ...; the method is the
    top-level ``method``) and what the reconstruction loop adds to it."""

    # the SDF may move at most this many grid cells from the template's (projected after every
    # step; 0 = unbounded): grid vertices further from the template keep their sign, so no
    # bubble or floater forms there (docs/GEOMETRY.md, "Learning rates, canonical offset, SDF band")
    sdf_band_cells: float = 0.0
    # the grid (model.grid's values: a preset or a number of cells) at 2, 4 and 8 training views (three values; a
    # count between them takes the nearer in log(views), below 2 the 2's, above 8 the 8's: grid_for_views); empty =
    # model.grid at every count. The CPU default's body: 64 cells at 2 photos (docs/RESULTS.md, round 11)
    grid_shots: List[str] = field(default_factory=list)


@dataclass
class LossConfig:
    """Weights of paper Eq. 10–12 (body defaults; the ``subject/hand`` config sets the hand's)."""

    rgb: float = 1.0  # MSE of the texture term
    perceptual: float = 0.1  # weight of the texture term's perceptual part (LPIPS, Eq. 10)
    # which perceptual term (docs/METRICS.md): lpips_vgg (the paper's) | lpips_alex | ssim (1 - SSIM; also the
    # recorded fallback without the LPIPS weights). The CPU default preset runs VGG16 on fewer, smaller images.
    perceptual_kind: str = "lpips_vgg"
    perceptual_resolution: int = 0  # LPIPS on the images area-downsampled to this longer side (0: as rendered)
    perceptual_images: int = 0  # LPIPS on this many images per view batch and step, in turn (0: all)
    normal: float = 0.5  # 1 - cosine
    depth: float = 0.5  # 1 - Pearson
    mask: float = 2.0  # MSE
    # the silhouette loss leaves out the pixels within this many pixels (at the training resolution) of
    # the estimated mask's outline, where estimated masks are wrong (losses.mask_boundary_weight); 0 = all
    mask_band: int = 0
    lap: float = 0.0  # λ_lap, Laplacian normal loss (Eq. 11; hand: 1)
    sdf_reg: float = 0.01  # DMTet sign-flip regulariser (decays linearly to 0 over the run)
    # mean squared SDF residual over the template's SDF, in grid cells (hand: 1, configs/subject/hand.yaml:
    # on val one component instead of 4.7, LPIPS 0.132 -> 0.128, masked PSNR -0.15 dB; docs/RESULTS.md)
    sdf_residual: float = 0.0
    # sdf_residual × these factors at 2, 4 and 8 training views (three values; between them interpolated in log(views)
    # and log(factor), below 2 the 2's, above 8 the 8's: sdf_residual_for_shots); empty = × 1 at every count. Fewer
    # photos pin down less of the surface (the CPU default's body, chosen on val: docs/RESULTS.md, round 8)
    sdf_residual_shot_factors: List[float] = field(default_factory=list)
    # × this on the grid vertices whose nearest template triangle no training view sees (the
    # surface stays at the template where no photo constrains it; hand: 10)
    sdf_unseen_weight: float = 1.0
    pose_reg: float = 1.0  # × mean squared pose correction (rad² per bone + translation², see optim.lr_pose)
    lambda_sds: Optional[float] = None  # λ_sds (Eq. 12); None = the paper's per-shot default
    # texture smoothness: mean |C(p) - C(p + δ)| over tex_smooth_points random surface points, δ ~ N(0, σ²)
    # with σ = tex_smooth_radius grid cells (colour where no pixel looks follows its surroundings)
    tex_smooth: float = 0.1  # val: body +0.4 dB masked PSNR with rgb_band, hand +0.07 (docs/RESULTS.md)
    tex_smooth_radius: float = 0.5  # the CPU default's hand 0.125 (configs/preset_kind/default_hand.yaml; val)
    tex_smooth_points: int = 8192
    # colour carried from the observed surface (objective.texture_carry): mean |C(p) - sg(C(q))| over
    # tex_carry_points random surface points p whose nearest template triangle no training view sees at a
    # cosine >= tex_carry_cos (unseen, or only at grazing angles), q the centroid of the nearest template
    # triangle that one does (canonical space); 0 = off
    tex_carry: float = 0.0
    tex_carry_cos: float = 0.5
    tex_carry_points: int = 4096
    crops: bool = True  # extra head and hand renders for the body (paper: 256²)
    crop_resolution: int = 256
    crop_weight: float = 1.0
    # crop_weight × these factors at 2, 4 and 8 training views, as sdf_residual_shot_factors (crop_weight_for_shots);
    # empty = × 1 at every count (the CPU default's body: lighter crops at 2 photos, docs/RESULTS.md, round 9)
    crop_weight_shot_factors: List[float] = field(default_factory=list)
    # where the texture terms (rgb, perceptual) compare colours: "image" (every pixel, the paper's
    # formulation) or "subject" (outside the true mask the render is replaced by the truth, so the
    # colour field is never pushed towards the background where the surface overshoots the
    # silhouette; the mask term alone moves the silhouette). "subject" on val (issue 18), 4 shots: masked PSNR
    # hand +1.5 dB for HaveFun and template alike, body +3.3 dB; LPIPS hand 0.23 -> 0.14, body 0.20 -> 0.17
    # (docs/RESULTS.md, "Quality changes, measured on val")
    rgb_region: str = "subject"
    # nor within this many pixels of the estimated mask's outline (losses.mask_boundary_weight): there the
    # photo's pixel mixes the subject with the background, or is background where the mask spills over
    rgb_band: int = 1  # val (round 2): masked PSNR hand +0.44 dB, body +0.53; the CPU defaults' 0 (body round 7, hand round 11: docs/RESULTS.md)


@dataclass
class OptimConfig:
    iterations: int = 600
    lr: float = 0.05  # the paper's learning rate (of the hash-grid table here)
    lr_mlp: float = 0.005
    # the SDF's Adam step in grid cells per iteration (its rate is lr_sdf × cell size, so hand and
    # body grids move alike). 0.05 on val: the old world-unit 0.002 was 0.05 cells for the body but
    # 0.44 for the hand, whose surface split into ~70 closed fragments (docs/GEOMETRY.md, RESULTS.md)
    lr_sdf: float = 0.05
    lr_deform: float = 0.002  # the displacement's (pre-tanh) rate; 0 = the displacement stays at zero
    lr_offset: float = 0.5  # model.offset's Adam step, in grid cells per iteration (val: 0.05 too slow, 2 worse)
    # refinement of the training images' estimated poses (havefun.pose_refine): Adam's step for the
    # per-bone rotation corrections (radians) and per-view translation (tenths of the template's
    # size); 0 = the estimates as given. 0.002 chosen on val with estimator noise on (docs/RESULTS.md)
    lr_pose: float = 0.002
    # refinement of the estimated shape on the photos' masks before the avatar is built
    # (havefun.shape_refine, with the pose corrections): Adam steps (0 = the estimate as given), the
    # step (shape units) and × the mean squared shape change. Off: on val (hand, 100 steps, shape_reg 10)
    # masked PSNR 23.00 -> 22.75 dB, worse on 2 of 3: the estimated masks are eroded at thin parts
    # and the shape follows them (docs/RESULTS.md, round 5)
    shape_steps: int = 0
    lr_shape: float = 0.005
    shape_reg: float = 0.0
    # the geometry (SDF, displacement, offset) stays as initialised for this share of the iterations:
    # the texture and the pose corrections settle first, so the surface does not bend to absorb the
    # photos' pose errors (0 = from the first step)
    geometry_from: float = 0.0
    # ... and from this share of the iterations on (1 = to the end): the texture's last steps on the final surface
    geometry_until: float = 1.0
    milestones: list[int] = field(default_factory=list)  # lr × gamma at these steps (paper body: 7500, 15000)
    gamma: float = 0.1
    checkpoint_every: int = 100
    log_every: int = 10
    render_every: int = 0  # also write progress renders every K steps (0 = only at the end)
    seed: int = 0


@dataclass
class ReconstructConfig:
    kind: str = MISSING  # body | hand (set by the subject group; must match the data)
    method: str = "havefun"  # havefun | template | static
    body_model: str = "anny"  # anny | smplx (the licensed SMPL-X files in model_dir)
    hand_model: str = "anny"  # anny | mano (the licensed MANO files in model_dir)
    model_dir: Optional[str] = None  # folder with SMPLX_*.npz|pkl / MANO_*.pkl (default $HAVEFUN_MODEL_DIR)
    model_options: ModelOptions = field(default_factory=ModelOptions)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)  # havefun/guidance/base.py
    out_dir: str = MISSING
    tag: str = ""  # a label of the run's variant (e.g. "sds=0.05,lap=1"), carried into meta.json and the tables
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: Optional[int] = 1  # torch intra-op threads on the CPU (None = torch's default). The ops are
    # small and Warp's CPU kernels are single-threaded: on the 2-core development machine 2 threads made an
    # iteration ~10x slower than 1 (OpenMP spinning against the Warp thread and other jobs).
    # out_dir/checkpoint.pt: auto = resume it when it was made with the same settings (config hash, subject,
    # shots, prior), else start over and say why; strict = resume a matching one, refuse any other;
    # never = start over (true/false mean auto/never). See havefun/checkpoint.py and docs/RELIABILITY.md.
    resume: str = "auto"
    progress: bool = True
    stop_after: Optional[int] = None  # stop (as if killed) after this many iterations (tests)


@dataclass
class EvaluateConfig:
    run_dir: str = MISSING  # a reconstruction run folder (holds avatar.pt)
    subject_dir: Optional[str] = None  # default: the one the run was trained on
    out_dir: Optional[str] = None  # default: <run_dir>/eval
    device: str = "auto"
    chunk: int = 8  # views rendered per call
    model_dir: Optional[str] = None  # where the avatar's SMPL-X / MANO file is now, if it moved since reconstruction
    geometry_points: int = 30000  # points sampled on each surface for the geometry metrics (docs/METRICS.md)


@dataclass
class AnimateConfig:
    run_dir: str = MISSING  # a reconstruction run folder (holds avatar.pt and meta.json)
    motions: Optional[list[str]] = None  # built-in motion names; None = all for the avatar's kind; [] = none
    bvh: list[str] = field(default_factory=list)  # BVH files, retargeted to the avatar's rig (Anny or SMPL-X)
    bvh_joint_map: str = "auto"  # auto | cmu | mixamo (havefun.motion.JOINT_MAPS)
    bvh_axes: str = "y_up"  # y_up | z_up: the BVH files' world frame
    fps: float = 30.0  # built-in motions are sampled at this rate, BVH files resampled to it
    frame_step: int = 1  # keep every k-th frame (fps / k): quick previews
    resolution: int = 256  # square video frames, a multiple of 16 (the H.264 macroblock)
    orbit: float = 0.0  # degrees the camera orbits about +Y over each clip (0 = a fixed camera)
    azimuth: float = 0.0  # camera azimuth (degrees; 0 = the front, +Z)
    color: str = "field"  # field (per pixel, the optimizer's render) | vertex (per vertex)
    turntable: bool = True
    turntable_frames: int = 72
    sheet_columns: int = 8
    sheet_tile: int = 160
    out_dir: Optional[str] = None  # default: <run_dir>/animate
    export: bool = True  # GLB + HTML viewer + OBJ/MTL/PNG
    texture_resolution: int = 1024  # baked UV atlas (export)
    require_viewer: bool = False  # fail (instead of skipping it with a warning) when the viewer cannot be written
    device: str = "auto"
    model_dir: Optional[str] = None  # where the avatar's SMPL-X / MANO file is now, if it moved since reconstruction
    batch_size: int = 32  # frames per LBS batch
    render_batch: int = 4  # frames per rasterizer call


@dataclass
class GenerateConfig:
    kind: str = MISSING  # body | hand
    split: str = "eval"  # eval (reported tables) | val (tuning) | prior (the diffusion prior), docs/DATA.md
    index: int = 0
    out_dir: str = MISSING
    resolution: int = 512
    supersample: int = 2
    n_eval: int = 24
    texture_resolution: int = 1024
    shading: bool = True
    noise_level: float = 0.0
    overwrite: bool = True  # replace an earlier subject in out_dir (a folder with subject.json; never another folder)
    body_model: str = "anny"  # anny | smplx
    hand_model: str = "anny"  # anny | mano
    model_dir: Optional[str] = None  # folder with the SMPL-X / MANO files (default $HAVEFUN_MODEL_DIR)
    model_options: ModelOptions = field(default_factory=ModelOptions)


def validate_reconstruct(cfg: ReconstructConfig) -> None:
    """Value checks the schema's types cannot express (raised before any work starts)."""
    from havefun.avatar import METHODS

    problems = []
    if cfg.kind not in ("body", "hand"):
        problems.append(f"kind must be 'body' or 'hand', got {cfg.kind!r}")
    problems += check_model_choice(cfg.body_model, cfg.hand_model, cfg.model_options)
    if cfg.method not in METHODS:
        problems.append(f"method must be one of {METHODS}, got {cfg.method!r}")
    try:
        check_shots(cfg.data.shots, "data.shots")
    except ValueError as e:
        problems.append(str(e))
    if cfg.data.resolution is not None and cfg.data.resolution < 16:
        problems.append(f"data.resolution must be >= 16, got {cfg.data.resolution}")
    if cfg.optim.iterations < 1:
        problems.append(f"optim.iterations must be >= 1, got {cfg.optim.iterations}")
    if cfg.optim.checkpoint_every < 1:
        problems.append(f"optim.checkpoint_every must be >= 1, got {cfg.optim.checkpoint_every}")
    for name in ("lr", "lr_mlp", "lr_sdf", "lr_offset"):
        if getattr(cfg.optim, name) <= 0:
            problems.append(f"optim.{name} must be > 0, got {getattr(cfg.optim, name)}")
    if cfg.optim.lr_deform < 0:
        problems.append(f"optim.lr_deform must be >= 0 (0 = no displacement), got {cfg.optim.lr_deform}")
    if cfg.loss.rgb_band < 0:
        problems.append(f"loss.rgb_band must be >= 0 (pixels), got {cfg.loss.rgb_band}")
    if cfg.loss.mask_band < 0:
        problems.append(f"loss.mask_band must be >= 0 (pixels), got {cfg.loss.mask_band}")
    if cfg.model.init_fit_steps < 0:
        problems.append(f"model.init_fit_steps must be >= 0, got {cfg.model.init_fit_steps}")
    if not 0.0 < cfg.optim.geometry_until <= 1.0 or cfg.optim.geometry_until <= cfg.optim.geometry_from:
        problems.append(f"optim.geometry_until must be in (optim.geometry_from, 1] (a share of the iterations), got {cfg.optim.geometry_until}")
    if not 0.0 <= cfg.optim.geometry_from < 1.0:
        problems.append(f"optim.geometry_from must be in [0, 1) (a share of the iterations), got {cfg.optim.geometry_from}")
    if cfg.optim.shape_steps < 0:
        problems.append(f"optim.shape_steps must be >= 0 (0 = the estimated shape as given), got {cfg.optim.shape_steps}")
    if not cfg.optim.lr_shape > 0:
        problems.append(f"optim.lr_shape must be > 0, got {cfg.optim.lr_shape}")
    if cfg.optim.shape_reg < 0:
        problems.append(f"optim.shape_reg must be >= 0, got {cfg.optim.shape_reg}")
    if cfg.optim.lr_pose < 0:
        problems.append(f"optim.lr_pose must be >= 0 (0 = no pose refinement), got {cfg.optim.lr_pose}")
    for name in ("rgb", "perceptual", "normal", "depth", "mask", "lap", "sdf_reg", "sdf_residual", "sdf_unseen_weight", "tex_smooth", "tex_smooth_radius", "tex_carry", "pose_reg", "crop_weight"):
        if getattr(cfg.loss, name) < 0:
            problems.append(f"loss.{name} must be >= 0, got {getattr(cfg.loss, name)}")
    if not 0.0 <= cfg.loss.tex_carry_cos < 1.0:
        problems.append(f"loss.tex_carry_cos must be in [0, 1), got {cfg.loss.tex_carry_cos}")
    if cfg.loss.tex_carry_points < 1:
        problems.append(f"loss.tex_carry_points must be >= 1, got {cfg.loss.tex_carry_points}")
    for name, off in (("sdf_residual", "no prior: loss.sdf_residual=0"), ("crop_weight", "no crops: loss.crops=false")):
        factors = list(getattr(cfg.loss, f"{name}_shot_factors"))
        if factors and (len(factors) != len(SHOT_FACTOR_VIEWS) or not all(f > 0 for f in factors)):
            problems.append(f"loss.{name}_shot_factors must be empty or three factors > 0 (at "
                            f"{', '.join(map(str, SHOT_FACTOR_VIEWS))} views; {off}), got {factors}")
    if cfg.loss.lambda_sds is not None and cfg.loss.lambda_sds < 0:
        problems.append(f"loss.lambda_sds must be >= 0 or null, got {cfg.loss.lambda_sds}")
    if cfg.loss.perceptual_kind not in ("lpips_vgg", "lpips_alex", "ssim"):
        problems.append(f"loss.perceptual_kind must be lpips_vgg, lpips_alex or ssim, got {cfg.loss.perceptual_kind!r}")
    for name in ("perceptual_resolution", "perceptual_images"):
        if getattr(cfg.loss, name) < 0:
            problems.append(f"loss.{name} must be >= 0 (0 = off), got {getattr(cfg.loss, name)}")
    if cfg.loss.rgb_region not in ("image", "subject"):
        problems.append(f"loss.rgb_region must be 'image' or 'subject', got {cfg.loss.rgb_region!r}")
    # cfg.guidance (GuidanceConfig) validates itself when the config is instantiated
    if cfg.model.sdf_band_cells < 0:
        problems.append(f"model.sdf_band_cells must be >= 0 (0 = unbounded), got {cfg.model.sdf_band_cells}")
    grids = [str(g) for g in cfg.model.grid_shots]
    if grids and (len(grids) != len(SHOT_FACTOR_VIEWS) or not all(g in GRID_PRESETS or (g.isdigit() and int(g) > 0) for g in grids)):
        problems.append(f"model.grid_shots must be empty or three grids (presets {sorted(GRID_PRESETS)} or numbers of cells) at "
                        f"{', '.join(map(str, SHOT_FACTOR_VIEWS))} views, got {grids}")
    if cfg.model.grid_shape not in ("cube", "box"):
        problems.append(f"model.grid_shape must be cube or box, got {cfg.model.grid_shape!r}")
    if str(cfg.resume).strip().lower() not in ("auto", "strict", "never", "true", "false", "yes", "no"):
        problems.append(f"resume must be auto, strict or never (or true/false), got {cfg.resume!r}")
    if cfg.device not in ("auto", "cpu", "cuda") and not cfg.device.startswith("cuda:"):
        problems.append(f"device must be auto, cpu, cuda or cuda:N, got {cfg.device!r}")
    if problems:
        raise ValueError("invalid reconstruction config:\n  " + "\n  ".join(problems))


#: the numbers of training views that the ``loss.*_shot_factors`` lists give factors at (the paper's shots)
SHOT_FACTOR_VIEWS = (2, 4, 8)


def shot_factor(factors, shots: int) -> float:
    """The factor for ``shots`` training views from ``factors`` given at :data:`SHOT_FACTOR_VIEWS` (2, 4, 8 views):
    between two of them interpolated linearly in log(views) and log(factor) (so ``[5, 0.3, 0.3]`` gives 0.96 at 3
    views), below 2 and above 8 the end's; 1 when ``factors`` is empty."""
    factors = [float(f) for f in factors]
    if not factors:
        return 1.0
    n = int(shots)
    table = list(zip(SHOT_FACTOR_VIEWS, factors))
    if n <= table[0][0]:
        return table[0][1]
    for (n0, f0), (n1, f1) in zip(table, table[1:]):
        if n == n1:
            return f1
        if n < n1:
            t = (math.log(n) - math.log(n0)) / (math.log(n1) - math.log(n0))
            return math.exp((1 - t) * math.log(f0) + t * math.log(f1))
    return table[-1][1]


def sdf_residual_for_shots(loss: LossConfig, shots: int) -> float:
    """The SDF residual prior's weight for ``shots`` training views: ``loss.sdf_residual`` times
    ``loss.sdf_residual_shot_factors``' factor at ``shots`` (:func:`shot_factor`)."""
    return float(loss.sdf_residual) * shot_factor(loss.sdf_residual_shot_factors, shots)


def crop_weight_for_shots(loss: LossConfig, shots: int) -> float:
    """The head and hand crops' weight for ``shots`` training views: ``loss.crop_weight`` times
    ``loss.crop_weight_shot_factors``' factor at ``shots`` (:func:`shot_factor`)."""
    return float(loss.crop_weight) * shot_factor(loss.crop_weight_shot_factors, shots)


def grid_for_views(model: ModelConfig, views: int) -> str:
    """The tet grid for ``views`` training views: ``model.grid``, or ``model.grid_shots``' entry at the count of
    :data:`SHOT_FACTOR_VIEWS` (2, 4, 8) nearest to ``views`` in log(views) (3 views: the 4's; 5: the 4's; 6 and 7: the
    8's), below 2 the 2's, above 8 the 8's."""
    grids = [str(g) for g in model.grid_shots]
    if not grids:
        return str(model.grid)
    n = max(int(views), 1)
    i = min(range(len(SHOT_FACTOR_VIEWS)), key=lambda k: (abs(math.log(n) - math.log(SHOT_FACTOR_VIEWS[k])), k))
    return grids[i]


def model_for_views(model: ModelConfig, views: int) -> ModelConfig:
    """``model`` with its grid resolved for ``views`` training views (:func:`grid_for_views`); a copy."""
    return replace(model, grid=grid_for_views(model, views), grid_shots=[])


def loss_for_views(loss: LossConfig, views: int) -> LossConfig:
    """``loss`` with the weights that depend on the number of training views resolved for ``views`` of them
    (``sdf_residual`` and ``crop_weight`` times their factors: :func:`sdf_residual_for_shots`,
    :func:`crop_weight_for_shots`); a copy, ``loss`` is unchanged."""
    return replace(loss, sdf_residual=sdf_residual_for_shots(loss, views), sdf_residual_shot_factors=[],
                   crop_weight=crop_weight_for_shots(loss, views), crop_weight_shot_factors=[])
