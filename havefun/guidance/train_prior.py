"""Train and evaluate the project's own view-conditioned prior (:mod:`havefun.guidance.own_prior`).

Data: multi-view renders of the benchmark's **prior split** identities (``subject_seed("prior", i)``,
a seed range disjoint from the evaluation subjects), rendered with the benchmark's own renderer and
framing (:func:`havefun.data.benchmark.render_truth`; cameras aimed at the posed subject's box
centre, at the benchmark distance or farther where it would not fit, Lambertian shading on a white
background). Each *group* is one identity in one pose — a random pose
(:func:`~havefun.data.benchmark.poses.sample_body_pose` / ``sample_hand_pose``) or the canonical pose — seen from
``views_per_pose`` random viewpoints (polar in ``polar_range_deg``, azimuth uniform, radius jittered);
training pairs (reference view, target view, ΔR) are drawn on the fly from within a group, so the two
images of a pair always show the same pose. The renders are cached to a ``.npz`` keyed by the data
config (atomic write), so a rerun skips rendering.

Training: ε- or v-prediction MSE under the cosine schedule, uniform ``t``, the reference dropped 10% of the
time (classifier-free guidance), AdamW, gradient clipping, an EMA of the weights (used for sampling).
The checkpoint (state dict + EMA + model config + training metadata) is written atomically, also
every ``checkpoint_every`` steps, with a resume file beside it.

Evaluation (:func:`evaluate_prior`): held-out prior-split identities (indices after the training ones),
DDIM novel views vs copying the reference image, PSNR and SSIM against the true view, a sample grid PNG.

    python -m havefun.guidance.train_prior kind=hand out=results/prior/hand.pt [prior_preset=cpu|gpu|test] [eval=true]

(a Hydra app, ``configs/train_prior.yaml``; ``steps=``, ``identities=``, ``workers=``, ... override the preset.)
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from havefun.app import hydra_app
from havefun.config import TrainPriorAppConfig, register_configs
from havefun.guidance.base import relative_view
from havefun.guidance.own_prior import (
    OwnPrior,
    OwnPriorConfig,
    OwnPriorUNet,
    cosine_alphas_cumprod,
    save_checkpoint,
)
from havefun.body import load_model
from havefun.data.benchmark import (
    BenchmarkConfig,
    fit_view_cameras,
    make_identity,
    posed_vertices,
    render_truth,
    subject_seed,
)
from havefun.data.benchmark.poses import sample_body_pose, sample_expression, sample_hand_pose
from havefun.io.atomic import atomic_path, write_json_atomic
from havefun.metrics import psnr as _psnr, ssim as _ssim
from havefun.render import cameras_from_spherical

__all__ = [
    "PriorDataConfig",
    "TrainPriorConfig",
    "PRESETS",
    "preset",
    "render_prior_groups",
    "load_or_render_groups",
    "PairSampler",
    "diffusion_loss",
    "train_prior",
    "evaluate_prior",
    "psnr",
    "ssim",
    "main",
]


# ------------------------------------------------------------------------------------------ configs
@dataclass
class PriorDataConfig:
    """Which prior-split renders to make.

    Attributes:
        kind: ``"body"`` or ``"hand"``.
        n_identities: identities ``prior_000 .. prior_{n-1}`` (training); evaluation uses the next ones.
        start_index: first prior-split index.
        random_poses: random poses per identity (each a group); plus the canonical pose if ``canonical_pose``.
        views_per_pose: viewpoints per group.
        resolution, supersample, texture_resolution, shading: the render (benchmark renderer).
        polar_range_deg: polar angles of the views, uniform in solid angle within the band.
        radius_jitter: each view's distance × (1 + U(-j, j)) around the benchmark framing distance.
    """

    kind: str = "hand"
    n_identities: int = 24
    start_index: int = 0
    random_poses: int = 2
    canonical_pose: bool = True
    views_per_pose: int = 8
    resolution: int = 64
    supersample: int = 2
    texture_resolution: int = 256
    shading: bool = True
    polar_range_deg: Sequence[float] = (45.0, 135.0)
    radius_jitter: float = 0.1

    def __post_init__(self) -> None:
        if self.kind not in ("body", "hand"):
            raise ValueError(f"PriorDataConfig: kind must be 'body' or 'hand', got {self.kind!r}")
        if self.n_identities < 1 or self.views_per_pose < 2 or self.random_poses < 0:
            raise ValueError(
                f"PriorDataConfig: need n_identities >= 1, views_per_pose >= 2, random_poses >= 0, got "
                f"{self.n_identities}, {self.views_per_pose}, {self.random_poses}"
            )
        if self.random_poses == 0 and not self.canonical_pose:
            raise ValueError("PriorDataConfig: no poses (random_poses=0 and canonical_pose=False)")
        self.polar_range_deg = tuple(float(v) for v in self.polar_range_deg)
        lo, hi = self.polar_range_deg
        if not (0.0 <= lo < hi <= 180.0):
            raise ValueError(f"PriorDataConfig: polar_range_deg must satisfy 0 <= lo < hi <= 180, got {self.polar_range_deg}")

    def key(self) -> str:
        d = asdict(self)
        d["polar_range_deg"] = list(d["polar_range_deg"])
        return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


@dataclass
class TrainPriorConfig:
    """Everything :func:`train_prior` needs (a plain dataclass; the lead wraps it in Hydra).

    Attributes:
        out: checkpoint path (``.pt``); the resume file is ``<out>.resume.pt``.
        data: the training renders; model: the network.
        steps, batch_size, lr, weight_decay, warmup_steps, grad_clip: optimisation.
        ema_decay: EMA of the weights (sampling uses the EMA).
        p_uncond: probability of dropping the reference (classifier-free guidance).
        device: ``"cpu"`` / ``"cuda"``; amp: bf16 autocast on CUDA.
        threads: torch intra-op threads on CPU (0 = leave as is; the cpu preset uses 1, which is robust
            on a shared 2-core machine).
        seed: everything random (data renders are seeded by identity, not by this).
        cache_dir: where the render cache goes (default: ``<out dir>/prior_cache``).
        checkpoint_every, log_every: in steps. resume: continue from ``<out>.resume.pt`` if it matches.
        workers: processes rendering the data (0 = this process).
        progress: show a progress bar.
    """

    out: str = "results/prior/hand.pt"
    data: PriorDataConfig = field(default_factory=PriorDataConfig)
    model: OwnPriorConfig = field(default_factory=OwnPriorConfig)
    steps: int = 1500
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.0
    warmup_steps: int = 50
    grad_clip: float = 1.0
    ema_decay: float = 0.995
    p_uncond: float = 0.1
    device: str = "cpu"
    amp: bool = True
    threads: int = 0
    seed: int = 0
    cache_dir: Optional[str] = None
    checkpoint_every: int = 500
    log_every: int = 50
    resume: bool = True
    workers: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.data, dict):
            self.data = PriorDataConfig(**self.data)
        if isinstance(self.model, dict):
            self.model = OwnPriorConfig(**self.model)
        if self.data.resolution != self.model.resolution:
            raise ValueError(
                f"TrainPriorConfig: data.resolution ({self.data.resolution}) must equal model.resolution ({self.model.resolution})"
            )
        for name in ("steps", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrainPriorConfig: {name} must be >= 1, got {getattr(self, name)}")
        if not (0.0 <= self.p_uncond < 1.0):
            raise ValueError(f"TrainPriorConfig: p_uncond must be in [0, 1), got {self.p_uncond}")
        if not (0.0 <= self.ema_decay < 1.0):
            raise ValueError(f"TrainPriorConfig: ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.lr <= 0:
            raise ValueError(f"TrainPriorConfig: lr must be > 0, got {self.lr}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise ValueError(f"TrainPriorConfig: device must be 'cpu' or 'cuda[:N]', got {self.device!r}")


def preset(name: str, kind: str = "hand", out: str = "results/prior/hand.pt", **overrides) -> TrainPriorConfig:
    """The ``"cpu"`` preset (64² images through a 4× pixel-shuffle stem, so the UNet runs at 16²; ~1.3M
    parameters; a few minutes on 2 cores), the ``"gpu"`` preset (128², ~30M parameters, more identities and steps, bf16) or
    ``"test"`` (seconds)."""
    if name == "cpu":
        cfg = TrainPriorConfig(
            out=out,
            data=PriorDataConfig(kind=kind, n_identities=48, random_poses=2, views_per_pose=8, resolution=64, texture_resolution=256),
            model=OwnPriorConfig(resolution=64, base_channels=32, channel_mults=(1, 2, 2), attn_resolutions=(8, 4), patch=4, emb_dim=128,
                                 prediction="v"),
            steps=1500, batch_size=16, lr=1e-3, warmup_steps=50, ema_decay=0.995, device="cpu",
            threads=1,  # a second intra-op thread stalls at OpenMP barriers on a busy 2-core machine (3-9x slower)
        )
    elif name == "gpu":
        cfg = TrainPriorConfig(
            out=out,
            data=PriorDataConfig(kind=kind, n_identities=160, random_poses=5, views_per_pose=12, resolution=128, texture_resolution=512),
            model=OwnPriorConfig(resolution=128, base_channels=64, channel_mults=(1, 2, 3, 4), num_res_blocks=2,
                                 attn_resolutions=(16, 8), patch=2, emb_dim=256, dropout=0.05, prediction="v"),
            steps=12000, batch_size=64, lr=2e-4, warmup_steps=500, ema_decay=0.999, device="cuda", amp=True,
            checkpoint_every=2000, log_every=200, workers=8,
        )
    elif name == "test":
        cfg = TrainPriorConfig(
            out=out,
            data=PriorDataConfig(kind=kind, n_identities=2, random_poses=1, canonical_pose=True, views_per_pose=3,
                                 resolution=32, supersample=1, texture_resolution=64),
            model=OwnPriorConfig(resolution=32, base_channels=8, channel_mults=(1, 2), attn_resolutions=(8,), patch=2, emb_dim=32, heads=2,
                                 prediction="v"),
            steps=4, batch_size=4, lr=1e-3, warmup_steps=1, checkpoint_every=1000, log_every=1, progress=False,
        )
    else:
        raise ValueError(f"preset(): name must be 'cpu', 'gpu' or 'test', got {name!r}")
    data_over = {k[5:]: v for k, v in overrides.items() if k.startswith("data.")}
    model_over = {k[6:]: v for k, v in overrides.items() if k.startswith("model.")}
    top = {k: v for k, v in overrides.items() if "." not in k}
    unknown = [k for k in top if k not in TrainPriorConfig.__dataclass_fields__]
    unknown += [f"data.{k}" for k in data_over if k not in PriorDataConfig.__dataclass_fields__]
    unknown += [f"model.{k}" for k in model_over if k not in OwnPriorConfig.__dataclass_fields__]
    if unknown or "data" in top or "model" in top:
        raise ValueError(f"preset(): unknown overrides {unknown or ['data', 'model']}; use data.<field> / model.<field> for the nested ones")
    data = replace(cfg.data, **data_over) if data_over else cfg.data
    model = replace(cfg.model, **model_over) if model_over else cfg.model
    return replace(cfg, data=data, model=model, **top)


PRESETS = ("cpu", "gpu", "test")


# ------------------------------------------------------------------------------------------ data
def _render_identity(kind: str, index: int, dcfg: PriorDataConfig) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Groups of one identity: ``images uint8 [G, V, R, R, 3]``, ``views float32 [G, V, 3]``, canonical flags."""
    model = load_model(kind)
    seed = subject_seed("prior", index)
    ident = make_identity(model, kind, seed, dcfg.texture_resolution)
    bcfg = BenchmarkConfig(kind=kind, resolution=dcfg.resolution, supersample=dcfg.supersample,
                           texture_resolution=dcfg.texture_resolution, shading=dcfg.shading)
    rng = np.random.default_rng([seed, 0x9210])
    imgs, views, canon = [], [], []
    n_groups = dcfg.random_poses + int(dcfg.canonical_pose)
    lo, hi = (math.cos(math.radians(a)) for a in dcfg.polar_range_deg)
    for g in range(n_groups):
        is_canon = dcfg.canonical_pose and g == n_groups - 1
        expr = None
        if is_canon:
            pose = model.canonical_pose()
        elif kind == "body":
            pose, _ = sample_body_pose(model, rng, shape=ident.shape[None])
            expr = sample_expression(model.num_expr, rng)
        else:
            pose = sample_hand_pose(model, rng, torch.tensor([0.0, 0.0, 1.0]), shape=ident.shape[None])
        V = dcfg.views_per_pose
        polar = np.degrees(np.arccos(rng.uniform(hi, lo, size=V)))
        azim = rng.uniform(-180.0, 180.0, size=V)
        pts = posed_vertices(model, ident, pose)
        _, radius, centre = fit_view_cameras(pts, torch.tensor(polar, dtype=torch.float32), torch.tensor(azim, dtype=torch.float32),
                                         bcfg, shared_radius=True)
        radius = radius.double().numpy() * (1.0 + dcfg.radius_jitter * rng.uniform(-1, 1, size=V))
        r = float(radius.max())
        cams = cameras_from_spherical(polar, azim, radius, target=tuple(centre.tolist()), fov_y_deg=bcfg.fov_y_deg,
                                      width=dcfg.resolution, height=dcfg.resolution, near=0.02 * r, far=10.0 * r)
        maps = render_truth(model, ident, pose, expr if (expr is not None and expr.numel()) else None, cams, bcfg)
        imgs.append(np.clip(np.round(maps["rgb"] * 255.0), 0, 255).astype(np.uint8))
        views.append(np.stack([polar, azim, radius], axis=-1).astype(np.float32))
        canon.append(int(is_canon))
    return np.stack(imgs), np.stack(views), canon


def _render_range(args) -> tuple[list, list, list, list]:
    kind, indices, dcfg_dict = args
    dcfg = PriorDataConfig(**dcfg_dict)
    torch.set_num_threads(1)
    out = ([], [], [], [])
    for i in indices:
        im, vw, cn = _render_identity(kind, i, dcfg)
        out[0].append(im)
        out[1].append(vw)
        out[2].extend(cn)
        out[3].extend([i] * len(cn))
    return out


def render_prior_groups(dcfg: PriorDataConfig, workers: int = 0, progress: bool = True) -> dict:
    """Render the groups of ``dcfg`` (identities ``start_index .. start_index + n_identities - 1`` of the
    prior split). Returns numpy arrays: ``images uint8 [G, V, R, R, 3]``, ``views float32 [G, V, 3]``
    (polar°, azimuth°, radius m), ``identity int32 [G]`` (prior-split index), ``canonical bool [G]``."""
    indices = list(range(dcfg.start_index, dcfg.start_index + dcfg.n_identities))
    dd = asdict(dcfg)
    t0 = time.time()
    if workers and workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        chunks = [indices[k::workers] for k in range(workers) if indices[k::workers]]
        with ProcessPoolExecutor(max_workers=len(chunks), mp_context=mp.get_context("spawn")) as ex:
            parts = list(ex.map(_render_range, [(dcfg.kind, c, dd) for c in chunks]))
    else:
        parts = []
        it = indices
        if progress:
            try:
                from tqdm import tqdm

                it = tqdm(indices, desc=f"render prior {dcfg.kind}", file=sys.stderr)
            except ImportError:  # pragma: no cover
                pass
        for i in it:
            parts.append(_render_range((dcfg.kind, [i], dd)))
    images = np.concatenate([np.concatenate(p[0]) for p in parts])
    views = np.concatenate([np.concatenate(p[1]) for p in parts])
    canon = np.asarray([c for p in parts for c in p[2]], dtype=bool)
    ident = np.asarray([c for p in parts for c in p[3]], dtype=np.int32)
    order = np.argsort(ident, kind="stable")
    return {"images": images[order], "views": views[order], "identity": ident[order], "canonical": canon[order],
            "render_seconds": np.float64(time.time() - t0)}


def load_or_render_groups(dcfg: PriorDataConfig, cache_dir: Optional[str], workers: int = 0, progress: bool = True) -> tuple[dict, Optional[Path]]:
    """The groups of ``dcfg`` from ``cache_dir/prior_<kind>_<key>.npz`` (rendered and cached on a miss)."""
    path = None
    if cache_dir:
        path = Path(cache_dir) / f"prior_{dcfg.kind}_{dcfg.resolution}px_{dcfg.key()}.npz"
        if path.is_file():
            with np.load(path) as z:
                return {k: z[k] for k in z.files}, path
    data = render_prior_groups(dcfg, workers=workers, progress=progress)
    if path is not None:
        with atomic_path(path) as tmp:
            np.savez(tmp, **data, config=np.asarray(json.dumps(asdict(dcfg))))
    return data, path


class PairSampler:
    """Random (reference, target, ΔR) pairs from within groups, as float tensors on ``device``.

    ``sample(B, gen)`` → ``ref [B, 3, R, R]``, ``tgt [B, 3, R, R]`` in ``[-1, 1]``, ``delta_view [B, 4]``
    (relative radius, :func:`~havefun.guidance.relative_view`).
    """

    def __init__(self, data: dict, device="cpu"):
        imgs = torch.from_numpy(np.ascontiguousarray(data["images"]))  # [G, V, R, R, 3] uint8
        self.images = imgs.to(device)
        self.views = torch.from_numpy(np.ascontiguousarray(data["views"])).double()
        self.G, self.V = imgs.shape[:2]
        self.device = torch.device(device)

    def _img(self, g, v) -> torch.Tensor:
        return self.images[g, v].permute(0, 3, 1, 2).float().div(127.5).sub(1.0)

    def sample(self, B: int, gen: torch.Generator):
        g = torch.randint(0, self.G, (B,), generator=gen)
        i = torch.randint(0, self.V, (B,), generator=gen)
        j = torch.randint(0, self.V, (B,), generator=gen)
        return self.pairs(g, i, j)

    def pairs(self, g, i, j):
        vr, vt = self.views[g, i], self.views[g, j]
        dv = relative_view(vr[:, 0], vr[:, 1], vr[:, 2], vt[:, 0], vt[:, 1], vt[:, 2], radius_mode="relative")
        dev = self.device
        return self._img(g.to(dev), i.to(dev)), self._img(g.to(dev), j.to(dev)), dv.to(dev)


# ------------------------------------------------------------------------------------------ training
def _cfg_dict(cfg: TrainPriorConfig) -> dict:
    d = asdict(cfg)
    d["data"]["polar_range_deg"] = list(d["data"]["polar_range_deg"])
    d["model"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d["model"].items()}
    return d


def _lr_at(cfg: TrainPriorConfig, step: int) -> float:
    w = max(int(cfg.warmup_steps), 1)
    if step < w:
        return cfg.lr * (step + 1) / w
    frac = (step - w) / max(cfg.steps - w, 1)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0))))  # cosine to 10%


def diffusion_loss(net: OwnPriorUNet, ref: torch.Tensor, tgt: torch.Tensor, dv: torch.Tensor, alphas_cumprod: torch.Tensor,
                   gen: torch.Generator, p_uncond: float = 0.1) -> torch.Tensor:
    """MSE of one batch on the network's target (ε, or ``v = √ᾱ ε − √(1−ᾱ) x_0`` for v-prediction):
    ``t ~ U{0..T-1}``, the reference dropped with probability ``p_uncond``."""
    B = tgt.shape[0]
    dev = tgt.device
    T = alphas_cumprod.shape[0]
    t = torch.randint(0, T, (B,), generator=gen).to(dev)
    noise = torch.randn(tgt.shape, generator=gen).to(dev)
    keep = (torch.rand(B, generator=gen) >= p_uncond).float().to(dev)
    a = alphas_cumprod.to(dev)[t].view(-1, 1, 1, 1)
    x_t = a.sqrt() * tgt + (1 - a).sqrt() * noise
    ref = ref * keep.view(-1, 1, 1, 1)
    dv = dv * keep.view(-1, 1)
    out = net(x_t, t, ref, dv, keep)
    target = noise if net.cfg.prediction == "eps" else a.sqrt() * noise - (1 - a).sqrt() * tgt
    return F.mse_loss(out.float(), target)


def train_prior(cfg: TrainPriorConfig) -> Path:
    """Render (or load) the data, train, write the checkpoint atomically; returns its path.

    Resumes from ``<out>.resume.pt`` when ``cfg.resume`` and that file was written by the same
    configuration. The checkpoint metadata records the config, the data (identity range, groups,
    cache file), the loss curve, timings, the machine and the library versions.
    """
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("train_prior(): device='cuda' but CUDA is not available; use --preset cpu or device=cpu")
    if cfg.threads and device.type == "cpu":
        torch.set_num_threads(int(cfg.threads))
    t_start = time.time()
    cache_dir = cfg.cache_dir or str(out.parent / "prior_cache")
    data, cache_path = load_or_render_groups(cfg.data, cache_dir, workers=cfg.workers, progress=cfg.progress)
    t_data = time.time() - t_start
    sampler = PairSampler(data, device)

    torch.manual_seed(cfg.seed)
    net = OwnPriorUNet(cfg.model).to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    ema = {k: v.detach().clone() for k, v in net.state_dict().items()}
    gen = torch.Generator().manual_seed(cfg.seed)
    alphas = cosine_alphas_cumprod(cfg.model.num_timesteps).float().to(device)
    step0, history, t_train_prev = 0, [], 0.0
    cfg_json = _cfg_dict(cfg)
    resume_path = out.with_name(out.name + ".resume.pt")
    if cfg.resume and resume_path.is_file():
        st = torch.load(resume_path, map_location="cpu", weights_only=False)
        if st.get("config") == {k: v for k, v in cfg_json.items() if k not in ("steps", "progress", "resume", "workers", "threads")}:
            net.load_state_dict(st["state_dict"])
            opt.load_state_dict(st["optimizer"])
            ema = {k: v.to(device) for k, v in st["ema"].items()}
            gen.set_state(st["generator"])
            step0, history, t_train_prev = int(st["step"]), list(st["history"]), float(st.get("train_seconds", 0.0))
            print(f"[train_prior] resumed from {resume_path} at step {step0}", file=sys.stderr)

    use_amp = bool(cfg.amp) and device.type == "cuda"
    n_params = sum(p.numel() for p in net.parameters())

    def metadata(step: int, t_train: float) -> dict:
        return {
            "config": cfg_json,
            "step": step,
            "n_params": n_params,
            "data": {
                "kind": cfg.data.kind, "split": "prior",
                "identities": [int(cfg.data.start_index), int(cfg.data.start_index + cfg.data.n_identities)],
                "groups": int(sampler.G), "views_per_group": int(sampler.V), "cache": str(cache_path) if cache_path else None,
                "render_seconds": float(data.get("render_seconds", 0.0)),
            },
            "history": history,
            "final_loss": history[-1][1] if history else None,
            "train_seconds": t_train,
            "data_seconds": t_data,
            "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                        "device": str(device) if device.type == "cpu" else torch.cuda.get_device_name(device),
                        "torch_threads": torch.get_num_threads(), "torch": torch.__version__},
            "written": time.strftime("%Y-%m-%d %H:%M:%S"),
        }

    def save(step: int, t_train: float) -> None:
        save_checkpoint(out, net, ema, metadata(step, t_train))
        with atomic_path(resume_path) as tmp:
            torch.save({"config": {k: v for k, v in cfg_json.items() if k not in ("steps", "progress", "resume", "workers", "threads")},
                        "state_dict": net.state_dict(), "optimizer": opt.state_dict(), "ema": ema,
                        "generator": gen.get_state(), "step": step, "history": history, "train_seconds": t_train}, tmp)

    bar = None
    if cfg.progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=cfg.steps, initial=step0, desc=f"train prior {cfg.data.kind}", file=sys.stderr)
        except ImportError:  # pragma: no cover
            bar = None
    t0 = time.time()
    net.train()
    running = None
    for step in range(step0, cfg.steps):
        for g in opt.param_groups:
            g["lr"] = _lr_at(cfg, step)
        ref, tgt, dv = sampler.sample(cfg.batch_size, gen)
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
            loss = diffusion_loss(net, ref, tgt, dv, alphas, gen, cfg.p_uncond)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        opt.step()
        decay = min(cfg.ema_decay, (1 + step) / (10 + step))
        with torch.no_grad():
            for k, v in net.state_dict().items():
                if v.dtype.is_floating_point:
                    ema[k].mul_(decay).add_(v.detach(), alpha=1 - decay)
                else:
                    ema[k].copy_(v)
        lv = float(loss.detach())
        running = lv if running is None else 0.98 * running + 0.02 * lv
        if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
            history.append([step + 1, running])
            if bar is not None:
                bar.set_postfix(loss=f"{running:.4f}")
        if bar is not None:
            bar.update(1)
        if (step + 1) % cfg.checkpoint_every == 0 and step + 1 < cfg.steps:
            save(step + 1, t_train_prev + time.time() - t0)
    if bar is not None:
        bar.close()
    save(cfg.steps, t_train_prev + time.time() - t0)
    return out


# ------------------------------------------------------------------------------------------ metrics
def psnr(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """PSNR (dB) per image of ``a, b [N, H, W, 3]`` in ``[0, 1]`` (:func:`havefun.metrics.psnr`)."""
    return _psnr(a, b)


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """SSIM per image of ``a, b [N, H, W, 3]`` in ``[0, 1]`` (:func:`havefun.metrics.ssim`: Gaussian
    window 11 / σ 1.5, as scikit-image's ``structural_similarity``)."""
    return _ssim(a, b)


# ------------------------------------------------------------------------------------------ evaluation
def evaluate_prior(checkpoint, *, n_identities: int = 4, start_index: Optional[int] = None, pairs_per_group: int = 4,
                   steps: int = 30, guidance_scale: float = 2.0, samples: int = 1, out_png=None, device: str = "cpu",
                   seed: int = 0, cache_dir: Optional[str] = None, progress: bool = False, max_rows: int = 12) -> dict:
    """Novel-view quality of a trained prior on held-out prior-split identities.

    Identities ``start_index ..`` (default: right after the training ones recorded in the checkpoint, so
    never seen in training) are rendered with the training data settings; in each group, ``pairs_per_group``
    (reference, target) pairs of distinct views are drawn. For each pair: DDIM (``steps``, eta 0, CFG
    ``guidance_scale``) samples the target from the reference and ΔR; the trivial baseline copies the
    reference. Metrics are PSNR / SSIM on the whole image (white background) against the true target view.

    Returns a dict: ``psnr_prior``, ``ssim_prior``, ``psnr_copy``, ``ssim_copy`` (means), and when
    ``samples > 1`` also ``psnr_prior_mean`` / ``ssim_prior_mean`` (the average of the samples, an MMSE
    estimate), per-|Δazimuth| bins, counts, timings; writes a grid PNG (rows: reference | truth | copy |
    sample(s)) to ``out_png`` when given.
    """
    prior = OwnPrior.from_checkpoint(checkpoint, device=device)
    meta = prior.metadata
    dd = dict(meta["config"]["data"])
    first = start_index if start_index is not None else int(meta["data"]["identities"][1])
    used = range(*meta["data"]["identities"])
    if any(i in used for i in range(first, first + n_identities)):
        raise ValueError(f"evaluate_prior(): identities {first}..{first + n_identities - 1} overlap the training ones {used}")
    dcfg = PriorDataConfig(**{**dd, "n_identities": n_identities, "start_index": first})
    t0 = time.time()
    data, _ = load_or_render_groups(dcfg, cache_dir, progress=progress)
    sampler = PairSampler(data, device)
    gen = torch.Generator().manual_seed(seed)
    G, V = sampler.G, sampler.V
    g = torch.arange(G).repeat_interleave(pairs_per_group)
    i = torch.randint(0, V, (len(g),), generator=gen)
    j = (i + torch.randint(1, V, (len(g),), generator=gen)) % V  # a different view
    ref, tgt, dv = sampler.pairs(g, i, j)
    ref01, tgt01 = (ref + 1) / 2, (tgt + 1) / 2
    cond = prior.encode_reference(ref01.permute(0, 2, 3, 1))
    t1 = time.time()
    outs = []
    for s in range(samples):
        gs = torch.Generator().manual_seed(seed * 1000 + s + 1)
        chunks = [prior.sample(cond[k:k + 32], dv[k:k + 32], steps=steps, guidance_scale=guidance_scale, generator=gs)
                  for k in range(0, len(g), 32)]
        outs.append(torch.cat(chunks))
    t_sample = time.time() - t1
    truth = tgt01.permute(0, 2, 3, 1)
    copy = ref01.permute(0, 2, 3, 1)
    sample = outs[0]
    res = {
        "psnr_prior": float(psnr(sample, truth).mean()), "ssim_prior": float(ssim(sample, truth).mean()),
        "psnr_copy": float(psnr(copy, truth).mean()), "ssim_copy": float(ssim(copy, truth).mean()),
    }
    if samples > 1:
        mean = torch.stack(outs).mean(0)
        res.update(psnr_prior_mean=float(psnr(mean, truth).mean()), ssim_prior_mean=float(ssim(mean, truth).mean()))
    daz = torch.rad2deg(torch.atan2(dv[:, 1], dv[:, 2])).abs().cpu()
    bins = {}
    for lo, hi in ((0, 45), (45, 90), (90, 135), (135, 180.1)):
        m = (daz >= lo) & (daz < hi)
        if m.any():
            bins[f"{lo}-{int(hi)}"] = {
                "n": int(m.sum()),
                "psnr_prior": float(psnr(sample[m], truth[m]).mean()), "psnr_copy": float(psnr(copy[m], truth[m]).mean()),
                "ssim_prior": float(ssim(sample[m], truth[m]).mean()), "ssim_copy": float(ssim(copy[m], truth[m]).mean()),
            }
    res.update(
        by_delta_azimuth=bins, n_pairs=int(len(g)), n_identities=int(n_identities), identities=[first, first + n_identities],
        ddim_steps=steps, guidance_scale=guidance_scale, samples=samples, sample_seconds=t_sample, render_seconds=t1 - t0,
        checkpoint=str(checkpoint), resolution=prior.resolution,
    )
    if out_png is not None:
        rows = min(max_rows, len(g))
        pick = torch.linspace(0, len(g) - 1, rows).round().long()
        tiles = torch.cat([copy[pick], truth[pick]] + [o[pick] for o in outs], dim=2)  # [rows, R, (2 + S) R, 3]
        grid = tiles.reshape(-1, *tiles.shape[2:])  # rows stacked vertically
        img = (grid.clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)
        import imageio.v2 as imageio

        with atomic_path(Path(out_png)) as tmp:
            imageio.imwrite(tmp, img)
        res["grid_png"] = str(out_png)
        res["grid_columns"] = ["reference (= copy baseline)", "true view"] + [f"DDIM sample {s + 1}" for s in range(samples)]
    return res


# ------------------------------------------------------------------------------------------ CLI
def run_app(a: TrainPriorAppConfig) -> Path:
    """Train (and with ``eval`` evaluate) as the app's config says; returns the checkpoint path."""
    if a.kind not in ("body", "hand"):
        raise ValueError(f"train_prior: kind must be 'body' or 'hand', got {a.kind!r}")
    if a.prior_preset not in PRESETS:
        raise ValueError(f"train_prior: prior_preset must be one of {PRESETS}, got {a.prior_preset!r}")
    over = {}
    for k in ("steps", "batch_size", "device", "threads", "workers", "cache_dir"):
        v = getattr(a, k)
        if v is not None:
            over[k] = v
    if a.identities is not None:
        over["data.n_identities"] = a.identities
    over["resume"] = bool(a.resume)
    over["progress"] = bool(a.progress)
    cfg = preset(a.prior_preset, kind=a.kind, out=a.out, **over)
    t0 = time.time()
    ckpt = train_prior(cfg)
    print(f"[train_prior] wrote {ckpt} in {time.time() - t0:.1f} s", file=sys.stderr)
    if a.eval:
        out = Path(a.out)
        res = evaluate_prior(ckpt, n_identities=a.eval_identities, steps=a.eval_steps, guidance_scale=a.eval_guidance,
                             samples=a.eval_samples, out_png=out.with_suffix(".eval.png"), device=cfg.device,
                             cache_dir=cfg.cache_dir or str(out.parent / "prior_cache"), progress=bool(a.progress))
        write_json_atomic(out.with_suffix(".eval.json"), res)
        print(json.dumps({k: v for k, v in res.items() if k != "by_delta_azimuth"}, indent=1))
    return Path(ckpt)


@hydra_app("train_prior", register=register_configs, required=("kind", "out"), example="kind=hand out=results/prior/hand.pt",
           errors=(RuntimeError,))
def main(cfg: TrainPriorAppConfig) -> None:
    """``python -m havefun.guidance.train_prior kind=hand out=results/prior/hand.pt [prior_preset=cpu|gpu|test] [eval=true] ...``

    A Hydra app (``configs/train_prior.yaml``, schema :class:`TrainPriorAppConfig`): a typo or a bad
    value fails before any work starts; ``-m`` sweeps (e.g. ``steps=1500,3000``) work as usual."""
    run_app(cfg)


if __name__ == "__main__":
    main()
