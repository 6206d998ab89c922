"""Reconstruct an avatar from the first N images of a subject (paper Sec. 3.3): a Hydra app.

``python -m havefun.reconstruct data.subject_dir=DIR data.shots=4 out_dir=RUN [subject=hand] [preset=paper]``

Few-shot reference (Eq. 10–11): per training image, render the avatar in that image's pose and
camera and compare: texture (perceptual + MSE), normal (1 − cos), depth (1 − Pearson), mask (MSE);
for the body also 256² renders of the head and hand regions with the same losses; for the hand
texture + mask + λ_lap · Laplacian normal loss. Few-shot guidance (Eq. 12) adds λ_sds · SDS on novel
views when a prior is configured (``guidance=own|zero123``).

The run folder gets ``avatar.pt`` (the avatar checkpoint), ``config.yaml`` (the resolved config),
``losses.csv``, ``meta.json`` (perceptual term used, timings, sizes) and ``renders/`` (training
views, prediction beside truth). ``checkpoint.pt`` is written every ``optim.checkpoint_every`` steps
(atomically); a killed run started again with the same ``out_dir`` resumes from it and ends with
the same result as an unbroken run. The checkpoint is bound to what it computes: it stores a hash of
the resolved config (less device, threads, logging, progress, ``out_dir``, ``tag`` and the other
keys of :data:`NOT_HASHED`), of the subject's ``subject.json`` and its first ``data.shots`` training
frames, and of the prior's checkpoint; a run whose hashes differ never resumes from it.
``resume=auto`` (default) then starts over and says which settings changed, ``resume=strict``
refuses, ``resume=never`` always starts over. Starting over removes the stale final artifacts of
the earlier run first (``avatar.pt``, ``meta.json``, ``losses.csv``, ``renders/``), so they can
never pass for the new run's. A NaN loss or an empty surface stops the run with a clear message and
keeps the last good checkpoint. ``out_dir`` must be new, empty or a run folder (docs/RELIABILITY.md).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from havefun.app import hydra_app, resolve_device
from havefun.config import ReconstructConfig, register_configs, validate_reconstruct

__all__ = ["reconstruct", "ReconstructionError", "main", "prepare_views", "crop_views", "load_parametric_model",
           "check_subject_model", "optimizer_groups", "run_fingerprint", "NOT_HASHED", "RESUME_MODES"]

#: config keys that do not change what a run computes: left out of the checkpoint's config hash
#: (``data.subject_dir`` and ``guidance.checkpoint`` are hashed by content instead of by path)
NOT_HASHED = ("out_dir", "tag", "device", "threads", "progress", "resume", "stop_after", "optim.log_every", "optim.render_every",
              "optim.checkpoint_every", "data.subject_dir", "guidance.checkpoint")
#: ``resume=``: auto (resume a matching checkpoint, else start over and say so), strict (resume a
#: matching checkpoint, refuse any other), never (always start over)
RESUME_MODES = ("auto", "strict", "never")
#: the final artifacts of a run (removed before a run that starts over writes new ones)
FINAL_ARTIFACTS = ("avatar.pt", "meta.json", "losses.csv", "renders")
#: names a run folder holds (havefun.io.check_out_dir: a folder of only these is a run folder)
RUN_FILES = ("checkpoint.pt", "config.yaml", *FINAL_ARTIFACTS, "eval", "animate", "reconstruct.log")


class ReconstructionError(RuntimeError):
    """The run cannot go on (NaN loss, empty surface, bad input); the message says why."""


def _resize(img: torch.Tensor, size: int, mode: str) -> torch.Tensor:
    """[N,H,W,C] -> [N,size,size,C]."""
    x = img.permute(0, 3, 1, 2)
    if mode == "area":
        x = F.interpolate(x, size=(size, size), mode="area")
    else:
        x = F.interpolate(x, size=(size, size), mode="nearest")
    return x.permute(0, 2, 3, 1).contiguous()


def prepare_views(batch: dict, resolution: Optional[int]) -> dict:
    """The training targets at the training resolution (images resized, cameras rescaled)."""
    cams = batch["cameras"]
    out = dict(batch)
    if resolution is not None and (cams.width, cams.height) != (resolution, resolution):
        if cams.width != cams.height:
            raise ReconstructionError(f"data.resolution={resolution} needs square images, got {cams.width}x{cams.height}")
        for key, mode in (("rgb", "area"), ("mask", "area"), ("normal", "nearest"), ("depth", "nearest")):
            if out.get(key) is not None:
                out[key] = _resize(out[key], resolution, mode)
        out["cameras"] = cams.resize(resolution, resolution)
    return out


def _region_vertices(model, names_prefixes: tuple[str, ...], side: str | None = None) -> torch.Tensor:
    """Template vertex indices dominated (weight > 0.5) by the bones whose reference (Anny) names
    have these prefixes (``model.reference_names()``: SMPL-X's ``left_wrist`` is ``wrist.L``)."""
    names = model.reference_names() if hasattr(model, "reference_names") else list(model.joint_names)
    cols = [b for b, n in enumerate(names) if n.startswith(names_prefixes) and (side is None or n.endswith("." + side))]
    if not cols:
        return torch.zeros(0, dtype=torch.long)
    w = model.skin_weights[:, cols].sum(1)
    return torch.nonzero(w > 0.5).flatten()


def crop_views(model, batch: dict, shape: torch.Tensor, resolution: int, full: dict) -> Optional[dict]:
    """Head and hand crops (paper: 256² renders of the hand/head regions) of the body images.

    The boxes come from the projected posed template vertices of each region (bounding box, 1.25×,
    squared); the targets are resampled from the full-resolution images ``full`` (bilinear for RGB
    and masks, nearest for normal and depth). Returns a batch-like dict of 3N crop views, or None
    for the hand model.
    """
    from havefun.render import Cameras

    if model.kind != "body":
        return None
    regions = [_region_vertices(model, ("head", "jaw")), _region_vertices(model, ("wrist", "finger", "metacarpal"), "L"),
               _region_vertices(model, ("wrist", "finger", "metacarpal"), "R")]
    if any(len(r) == 0 for r in regions):
        return None
    cams_full = full["cameras"]
    with torch.no_grad():
        posed = model(batch["pose"], shape=shape, expression=batch["expression"] if model.num_expr else None, transl=batch["transl"]).vertices
        uv = cams_full.project_pixels(posed)  # [N, V, 2] at full resolution
    n = posed.shape[0]
    views, idx = [], []
    keys = {k: [] for k in ("rgb", "mask", "normal", "depth")}
    H, W = cams_full.height, cams_full.width
    for i in range(n):
        for r in regions:
            p = uv[i, r.to(uv.device)]
            lo, hi = p.min(0).values, p.max(0).values
            c = (lo + hi) / 2
            half = float((hi - lo).max()) * 0.625 + 2.0
            x0, y0 = float(c[0]) - half, float(c[1]) - half
            views.append(cams_full[i].crop(x0, y0, 2 * half, 2 * half, resolution, resolution))
            idx.append(i)
            # sampling grid in normalised coords of the full image (align_corners=False)
            t = (torch.arange(resolution, device=uv.device, dtype=torch.float32) + 0.5) / resolution
            xs = (x0 + t * 2 * half) / W * 2 - 1
            ys = (y0 + t * 2 * half) / H * 2 - 1
            grid = torch.stack(torch.meshgrid(ys, xs, indexing="ij")[::-1], -1)[None]
            for k in keys:
                src = full.get(k)
                if src is None:
                    continue
                mode = "bilinear" if k in ("rgb", "mask") else "nearest"
                pad = "border" if k == "rgb" else "zeros"
                img = F.grid_sample(src[i:i + 1].permute(0, 3, 1, 2), grid, mode=mode, padding_mode=pad, align_corners=False)
                if k == "rgb":  # outside the photo: white background
                    inside = ((grid.abs() <= 1).all(-1)).float()[:, None]
                    img = img * inside + (1 - inside)
                keys[k].append(img.permute(0, 2, 3, 1)[0])
    out = {k: (torch.stack(v) if v else None) for k, v in keys.items()}
    out["cameras"] = Cameras.cat(views)
    idx = torch.tensor(idx, device=batch["pose"].device)
    for k in ("pose", "expression", "transl"):
        out[k] = batch[k][idx]
    out["view_index"] = idx  # the training view each crop is cut from
    out["has_normal"] = batch["has_normal"][idx] if batch.get("has_normal") is not None else None
    out["has_depth"] = batch["has_depth"][idx] if batch.get("has_depth") is not None else None
    return out


def _view_losses(out, tgt: dict, cfg, perceptual) -> dict[str, torch.Tensor]:
    from havefun import losses as L

    lw = cfg.loss
    terms = {}
    rgb = out.rgb
    if lw.rgb_region == "subject" or lw.rgb_band > 0:  # colours compared on the subject only (LossConfig.rgb_region)
        inside = (tgt["mask"] > 0.5).to(rgb.dtype) if lw.rgb_region == "subject" else torch.ones_like(tgt["mask"])
        if lw.rgb_band > 0:  # ... and not on the estimated outline, where the photo's colour is the background's
            inside = inside * L.mask_boundary_weight(tgt["mask"], lw.rgb_band)
        rgb = inside * rgb + (1.0 - inside) * tgt["rgb"]
    if lw.rgb > 0:
        terms["rgb"] = lw.rgb * L.mse(rgb, tgt["rgb"])
    if lw.perceptual > 0:
        terms["perceptual"] = lw.perceptual * perceptual(rgb, tgt["rgb"])
    if lw.mask > 0:
        weight = L.mask_boundary_weight(tgt["mask"], lw.mask_band) if lw.mask_band > 0 else None
        terms["mask"] = lw.mask * L.mask_loss(out.mask, tgt["mask"], weight)
    if lw.normal > 0 and tgt.get("normal") is not None:
        valid = (tgt["mask"] > 0.5).float() * (out.mask.detach() > 0.5).float()
        if tgt.get("has_normal") is not None:
            valid = valid * tgt["has_normal"].float().reshape(-1, 1, 1, 1)
        terms["normal"] = lw.normal * L.normal_loss(out.normal, tgt["normal"], valid)
    if lw.depth > 0 and tgt.get("depth") is not None:
        valid = (tgt["mask"] > 0.5).float() * (out.mask.detach() > 0.5).float() * (tgt["depth"] > 0).float()
        if tgt.get("has_depth") is not None:
            valid = valid * tgt["has_depth"].float().reshape(-1, 1, 1, 1)
        terms["depth"] = lw.depth * L.depth_loss(out.depth, tgt["depth"], valid)
    return terms


def resume_mode(value) -> str:
    """The ``resume=`` mode: auto | strict | never (``true`` / ``false`` mean auto / never)."""
    v = str(value).strip().lower()
    v = {"true": "auto", "false": "never", "yes": "auto", "no": "never"}.get(v, v)
    if v not in RESUME_MODES:
        raise ValueError(f"resume must be one of {', '.join(RESUME_MODES)} (or true/false), got {value!r}")
    return v


def run_fingerprint(cfg: ReconstructConfig) -> dict:
    """What a run computes, as hashes: ``config`` (the resolved config less :data:`NOT_HASHED`),
    ``subject`` (``subject.json`` and the first ``data.shots`` training frames, by content) and
    ``prior`` (the guidance checkpoint, by content; None without one). ``items`` keeps the hashed
    config keys, so that a mismatch can name what changed."""
    from havefun.io.fingerprint import config_items, hash_files, hash_items, hash_path

    items = config_items(cfg, exclude=NOT_HASHED)
    root = Path(cfg.data.subject_dir)
    files = [root / "subject.json"]
    for k in range(int(cfg.data.shots)):
        d = root / "train" / f"{k:04d}"
        files += sorted(q for q in d.iterdir() if q.is_file() and not q.name.startswith("."))
    prior = cfg.guidance.checkpoint if cfg.guidance.backend != "none" else None
    return {"config": hash_items(items), "subject": hash_files(root, files), "prior": hash_path(prior), "items": items}


def _fingerprint_mismatch(old: Optional[dict], new: dict) -> Optional[str]:
    """None when ``old`` (a checkpoint's or meta.json's fingerprint) matches ``new``, else what differs."""
    from havefun.io.fingerprint import diff_items

    if not old:
        return "it records no settings (written by an older havefun)"
    why = []
    if old.get("config") != new["config"]:
        why.append("settings " + (diff_items(old.get("items") or {}, new["items"]) or "differ"))
    if old.get("subject") != new["subject"]:
        why.append("the subject's data (subject.json or its training frames) differ")
    if old.get("prior") != new["prior"]:
        why.append("the prior checkpoint differs")
    return "; ".join(why) or None


def _remove_stale(run_dir: Path, why: str) -> None:
    """Remove an earlier run's checkpoint and final artifacts before starting over."""
    import shutil

    gone = []
    for name in ("checkpoint.pt", *FINAL_ARTIFACTS, "eval", "animate"):
        p = run_dir / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
            gone.append(name + "/")
        elif p.exists() or p.is_symlink():
            p.unlink()
            gone.append(name)
    if gone:
        print(f"[reconstruct] starting over in {run_dir} ({why}): removed the earlier run's {', '.join(gone)}", file=sys.stderr)


def _save_checkpoint(path: Path, avatar, opt, sched, step: int, log_rows: list, gen_state, fingerprint: Optional[dict] = None,
                     pose_refine=None) -> None:
    from havefun.io import save_torch

    state = {
        "fingerprint": fingerprint,
        "step": step,
        "avatar": avatar.state(),
        "pose_refine": pose_refine.state_dict() if pose_refine is not None else None,
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "log": log_rows,
        "rng": gen_state,
    }
    save_torch(state, path)


def _write_renders(run_dir: Path, avatar, tgt: dict, pose_refine=None) -> None:
    import imageio.v3 as iio

    from havefun.io import atomic_path

    with torch.no_grad():
        pose, transl = pose_refine(tgt["pose"], tgt["transl"]) if pose_refine is not None else (tgt["pose"], tgt["transl"])
        out = avatar.render(tgt["cameras"], pose, tgt["expression"], transl)
    rows = [np.concatenate([out.rgb[i].cpu().numpy(), tgt["rgb"][i].cpu().numpy()], 1) for i in range(len(tgt["cameras"]))]
    img = (np.clip(np.concatenate(rows, 0), 0, 1) * 255).round().astype(np.uint8)
    with atomic_path(run_dir / "renders" / "train_views.png") as tmp:
        iio.imwrite(tmp, img)


def reconstruct(cfg: ReconstructConfig) -> Path:
    """Run (or resume) one reconstruction; returns the run folder."""
    from omegaconf import OmegaConf

    from havefun.avatar import Avatar, AvatarConfig
    from havefun.data import DatasetError, load_subject
    from havefun.geometry import EmptySurfaceError, laplacian_normal_loss, sdf_reg_loss
    from havefun.io import atomic_path, write_json_atomic
    from havefun.losses import Perceptual

    from havefun.io import check_out_dir, ensure_dir

    validate_reconstruct(cfg)
    mode = resume_mode(cfg.resume)
    device = resolve_device(cfg.device)
    if device.type == "cpu" and cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    run_dir = check_out_dir(cfg.out_dir, app="reconstruct", markers=("meta.json", "checkpoint.pt"), own=RUN_FILES,
                            inputs={"data.subject_dir": cfg.data.subject_dir, "guidance.checkpoint": cfg.guidance.checkpoint,
                                    "model_dir": cfg.model_dir})
    ensure_dir(run_dir, writable=True)  # read-only / no permission: one line now, not after the run
    t_start = time.time()

    try:
        subject = load_subject(cfg.data.subject_dir, shots=cfg.data.shots, splits=("train",))
    except DatasetError as e:
        raise ReconstructionError(f"cannot read the subject: {e}") from e
    if subject.meta.kind != cfg.kind:
        raise ReconstructionError(
            f"the subject at {cfg.data.subject_dir} is a {subject.meta.kind!r} but the config is for {cfg.kind!r}; pass subject={subject.meta.kind}"
        )
    batch = subject.batch("train", device=device)  # the first data.shots frames (load_subject)
    full = dict(batch)
    tgt = prepare_views(batch, cfg.data.resolution)
    model = load_parametric_model(cfg, device)
    check_subject_model(subject.meta, model, cfg.data.subject_dir)
    model.check_inputs = False
    shape = torch.as_tensor(subject.meta.shape, dtype=torch.float32, device=device)
    crops = None
    if cfg.kind == "body" and cfg.loss.crops:
        crops = crop_views(model, tgt, shape[None], cfg.loss.crop_resolution, full)

    torch.manual_seed(cfg.optim.seed)
    avatar = Avatar(model, shape, AvatarConfig.of(cfg.model, cfg.method)).to(device)
    perceptual = Perceptual.from_config(cfg.loss)
    groups = optimizer_groups(cfg, avatar)
    pose_refine = None
    if cfg.optim.lr_pose > 0:  # corrections of the photos' estimated poses (havefun.pose_refine)
        from havefun.pose_refine import PoseRefinement

        with torch.no_grad():
            rest = model.rest_vertices(shape[None])[0]
            size = float((rest.max(0).values - rest.min(0).values).norm())
        pose_refine = PoseRefinement(tgt["pose"].shape[0], tgt["pose"].shape[1], 0.1 * size, device=device)
        groups.append({"params": list(pose_refine.parameters()), "lr": cfg.optim.lr_pose, "name": "pose"})
    # fused: one kernel per parameter instead of ~8 passes over the hash table (2M entries at the
    # default preset): the step 23 -> 3.5 ms on the CPU, the same update to float rounding
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15, fused=device.type in ("cpu", "cuda"))
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(cfg.optim.milestones), gamma=cfg.optim.gamma)
    gen = torch.Generator(device="cpu").manual_seed(cfg.optim.seed)
    guidance = _make_guidance(cfg, tgt, device)
    sdf_weights = None
    if cfg.loss.sdf_residual > 0 and avatar.dmtet is not None and cfg.loss.sdf_unseen_weight != 1.0:
        sdf_weights = _sdf_prior_weights(avatar, model, tgt, shape[None], cfg.loss.sdf_unseen_weight)

    ckpt_path = run_dir / "checkpoint.pt"
    log_rows: list[dict] = []
    start = 0
    fingerprint = run_fingerprint(cfg)
    state = None
    if ckpt_path.is_file() and mode != "never":
        try:
            state = torch.load(ckpt_path, map_location=device, weights_only=False)
        except Exception as e:  # noqa: BLE001
            raise ReconstructionError(f"{ckpt_path} exists but cannot be read ({type(e).__name__}: {e}); delete it to start over") from e
        why = _fingerprint_mismatch(state.get("fingerprint") if isinstance(state, dict) else None, fingerprint)
        if why is not None:
            if mode == "strict":
                raise ReconstructionError(f"{ckpt_path} was made with other settings ({why}); resume=strict does not start over: "
                                          "pass another out_dir, delete the checkpoint, or resume=auto")
            state = None
            _remove_stale(run_dir, why)
    elif mode == "never" and ckpt_path.exists():
        _remove_stale(run_dir, "resume=never")
    elif ckpt_path.exists() and not ckpt_path.is_file():
        raise ReconstructionError(f"{ckpt_path} is not a file; remove it")
    if state is None:  # a finished run's artifacts of other settings (or of an unknown run) must not stay
        meta_path = run_dir / "meta.json"
        try:
            old = json.loads(meta_path.read_text()).get("fingerprint") if meta_path.is_file() else None
        except (OSError, ValueError, AttributeError):
            old = None
        if meta_path.exists() or (run_dir / "avatar.pt").exists():
            why = _fingerprint_mismatch(old, fingerprint)
            if why is not None:
                _remove_stale(run_dir, why)
    if state is not None:
        try:
            avatar.load_state_dict({**{k: v for k, v in avatar.state_dict().items() if k.startswith("model.")}, **state["avatar"]["state_dict"]})
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            gen.set_state(state["rng"])
            if pose_refine is not None:
                pose_refine.load_state_dict(state["pose_refine"])
            log_rows = state["log"]
            start = int(state["step"])
            print(f"[reconstruct] resuming {run_dir} from step {start} (its checkpoint was made with the same settings)", file=sys.stderr)
        except Exception as e:  # noqa: BLE001
            raise ReconstructionError(f"{ckpt_path} exists but cannot be resumed ({type(e).__name__}: {e}); delete it to start over") from e

    with atomic_path(run_dir / "config.yaml") as tmp:
        tmp.write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))

    from tqdm import tqdm

    iters = cfg.optim.iterations
    geometry_from = int(round(cfg.optim.geometry_from * iters))
    bar = tqdm(range(start, iters), initial=start, total=iters, disable=not cfg.progress, desc="reconstruct", file=sys.stderr)
    last_good = start
    step = start
    nonfinite, last_checked = None, start - 1
    for step in bar:
        if cfg.stop_after is not None and step >= cfg.stop_after:
            break
        try:
            mesh = avatar.extract(where=f"iteration {step}")
        except EmptySurfaceError as e:
            raise ReconstructionError(f"the surface vanished at iteration {step} ({e}); last good checkpoint: {ckpt_path if last_good else 'none'}") from e
        terms = {}
        perceptual.step = step  # which images LPIPS sees this step, when loss.perceptual_images > 0
        pose, transl = tgt["pose"], tgt["transl"]
        if pose_refine is not None:  # (the guidance keeps the estimates: its novel views are a function of the data)
            pose, transl = pose_refine(tgt["pose"], tgt["transl"])
            terms["pose_reg"] = cfg.loss.pose_reg * pose_refine.penalty()
        out = avatar.render(tgt["cameras"], pose, tgt["expression"], transl, mesh=mesh)
        terms.update(_view_losses(out, tgt, cfg, perceptual))
        if crops is not None:
            cpose, ctransl = crops["pose"], crops["transl"]
            if pose_refine is not None:
                cpose, ctransl = pose_refine(crops["pose"], crops["transl"], index=crops["view_index"])
            oc = avatar.render(crops["cameras"], cpose, crops["expression"], ctransl, mesh=mesh)
            for k, v in _view_losses(oc, crops, cfg, perceptual).items():
                terms["crop_" + k] = cfg.loss.crop_weight * v
        if cfg.loss.lap > 0 and avatar.dmtet is not None:
            terms["lap"] = cfg.loss.lap * laplacian_normal_loss(mesh.verts, mesh.faces)
        if cfg.loss.sdf_reg > 0 and avatar.dmtet is not None:
            w = cfg.loss.sdf_reg * max(0.0, 1.0 - step / iters)
            terms["sdf_reg"] = w * sdf_reg_loss(avatar.dmtet.sdf, avatar.dmtet.edges)
        if cfg.loss.sdf_residual > 0 and avatar.dmtet is not None:
            r2 = avatar.dmtet.sdf_residual_cells().square()
            terms["sdf_residual"] = cfg.loss.sdf_residual * (r2 if sdf_weights is None else sdf_weights * r2).mean()
        if cfg.loss.tex_smooth > 0:
            terms["tex_smooth"] = cfg.loss.tex_smooth * _texture_smoothness(avatar, mesh, cfg.loss, gen)
        if guidance is not None and cfg.guidance.active_at(step):
            terms["sds"] = guidance.step(avatar, mesh, tgt, step, iters, gen)
        total = sum(terms.values())
        # the NaN guard reads the device: every step on the CPU; on CUDA a flag accumulates on the
        # device and is read where the loop waits anyway (logging) and before every checkpoint
        finite = torch.isfinite(total)
        nonfinite = ~finite if nonfinite is None else nonfinite | ~finite
        if device.type != "cuda" or step % cfg.optim.log_every == 0 or step == iters - 1 or (step + 1) % cfg.optim.checkpoint_every == 0:
            if bool(nonfinite):
                bad = [k for k, v in terms.items() if not torch.isfinite(v)]
                where = f"iteration {step}" if device.type != "cuda" else f"an iteration in ({last_checked}, {step}]"
                raise ReconstructionError(
                    f"non-finite loss at {where} (terms {bad or 'of an earlier iteration'}); the last good checkpoint is "
                    f"{ckpt_path if ckpt_path.exists() else 'none yet'}"
                )
            last_checked = step
        opt.zero_grad(set_to_none=True)
        total.backward()
        if step < geometry_from:  # optim.geometry_from: Adam skips parameters without a gradient
            for p in avatar.geometry_parameters():
                p.grad = None
        opt.step()
        if cfg.model.sdf_band_cells > 0 and avatar.dmtet is not None:
            avatar.dmtet.clamp_sdf_(cfg.model.sdf_band_cells)
        sched.step()
        if step % cfg.optim.log_every == 0 or step == iters - 1:
            row = {"step": step, "total": float(total.detach()), **{k: float(v.detach()) for k, v in terms.items()}, "verts": mesh.verts.shape[0]}
            log_rows.append(row)
            bar.set_postfix({k: f"{v:.4f}" for k, v in row.items() if k not in ("step", "verts")})
        if (step + 1) % cfg.optim.checkpoint_every == 0:
            _save_checkpoint(ckpt_path, avatar, opt, sched, step + 1, log_rows, gen.get_state(), fingerprint, pose_refine)
            last_good = step + 1
    else:
        step = iters
    bar.close()
    if cfg.stop_after is not None and step < iters:
        return run_dir  # stopped as if killed: leave the checkpoint, no final artifacts

    avatar.save(run_dir / "avatar.pt")
    _write_losses(run_dir / "losses.csv", log_rows)
    _write_renders(run_dir, avatar, tgt, pose_refine)
    mesh = avatar.extract()
    if pose_refine is not None:  # the surface statistics in the poses the photos were matched in
        with torch.no_grad():
            p, t = pose_refine(tgt["pose"], tgt["transl"])
        tgt = {**tgt, "pose": p, "transl": t}
    mesh_stats = _mesh_stats(avatar, mesh, tgt)
    write_json_atomic(run_dir / "meta.json", {
        "subject": str(cfg.data.subject_dir),
        "kind": cfg.kind,
        "model": model.model_id,
        "method": cfg.method,
        "variant": cfg.tag,
        "shots": cfg.data.shots,
        "iterations": iters,
        "perceptual": perceptual.describe(),
        "guidance": cfg.guidance.backend,
        "lambda_sds": guidance.lambda_sds if guidance is not None else 0.0,
        "device": str(device),
        "seconds": time.time() - t_start,
        "mesh": mesh_stats,
        "pose_refinement": pose_refine.describe() if pose_refine is not None else None,
        "train_resolution": tgt["cameras"].width,
        "fingerprint": {k: v for k, v in fingerprint.items() if k != "items"},
    })
    return run_dir


def _texture_smoothness(avatar, mesh, lw, gen: torch.Generator) -> torch.Tensor:
    """Mean ``|C(p) - C(p + δ)|`` over ``lw.tex_smooth_points`` area-uniform random points ``p`` of the
    canonical surface, ``δ ~ N(0, σ²)`` with ``σ = lw.tex_smooth_radius`` grid cells (the template's box
    / 48 for ``method=template``). Gradients reach the texture field only (points detached)."""
    with torch.no_grad():
        v, f = mesh.verts.detach(), mesh.faces.long()
        tri = v[f]
        area = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=-1)
        n = int(lw.tex_smooth_points)
        face = torch.multinomial(area.cpu() + 1e-20, n, replacement=True, generator=gen).to(v.device)
        uv = torch.rand(n, 2, generator=gen).to(v.device)
        flip = uv.sum(1, keepdim=True) > 1
        uv = torch.where(flip, 1 - uv, uv)
        t = tri[face]
        p = t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])
        cell = avatar.dmtet.cell_size if avatar.dmtet is not None else float((v.max(0).values - v.min(0).values).max()) / 48
        q = p + torch.randn(n, 3, generator=gen).to(v.device) * (lw.tex_smooth_radius * cell)
    return (avatar.texture(p) - avatar.texture(q)).abs().mean()


@torch.no_grad()
def _sdf_prior_weights(avatar, model, tgt: dict, shape: torch.Tensor, unseen_weight: float) -> torch.Tensor:
    """Per grid vertex ``[Nv]``: 1 where the nearest template triangle is seen by a training view
    (front-most at some pixel of the posed template in that view's camera), ``unseen_weight``
    elsewhere: the weight of the SDF residual prior (``loss.sdf_unseen_weight``)."""
    from havefun.geometry import closest_faces
    from havefun.render import rasterize

    cams = tgt["cameras"]
    posed = model(tgt["pose"], shape=shape, expression=tgt["expression"] if model.num_expr else None, transl=tgt["transl"]).vertices
    faces = model.faces.to(device=posed.device, dtype=torch.int32).contiguous()
    rast = rasterize(cams.project(posed).contiguous(), faces, cams.resolution)
    seen = torch.zeros(faces.shape[0] + 1, dtype=torch.bool, device=posed.device)
    seen[rast[..., 3].reshape(-1).round().long()] = True
    face_idx, _ = closest_faces(avatar.dmtet.grid_verts, avatar.template)
    seen_v = seen[1:][face_idx.long()]
    return torch.where(seen_v, torch.ones_like(avatar.dmtet.sdf_init), torch.full_like(avatar.dmtet.sdf_init, float(unseen_weight)))


@torch.no_grad()
def _mesh_stats(avatar, mesh, tgt: dict) -> dict:
    """``meta.json["mesh"]``: size and topology of the extracted avatar (components, boundary and
    non-manifold edges, watertight, genus: :func:`havefun.geometry.meshstats.mesh_topology`) and
    ``unseen_share``, the share of its canonical surface area no training view shows (rasterised at
    512² at least, so that triangles smaller than a training pixel are not counted as unseen)."""
    from havefun.geometry.meshstats import mesh_topology, unseen_surface_share

    stats = mesh_topology(mesh.verts, mesh.faces)
    posed = avatar.pose_vertices(mesh, tgt["pose"], tgt["expression"], tgt["transl"])
    cams = tgt["cameras"]
    if cams.width == cams.height and cams.width < 512:  # at a low training resolution small triangles fall between pixels
        cams = cams.resize(512, 512)
    stats["unseen_share"] = unseen_surface_share(posed, mesh.faces, cams, canonical_vx3=mesh.verts)
    return stats


def optimizer_groups(cfg: ReconstructConfig, avatar) -> list[dict]:
    """Adam's parameter groups: the hash table (``optim.lr``), the MLP (``lr_mlp``), the SDF
    (``lr_sdf`` grid cells per step: the rate is ``lr_sdf × cell size`` in world units, so hand and
    body grids move alike), the displacement (``lr_deform``, pre-tanh) and the canonical offset
    (``lr_offset`` cells per step) where the avatar has them."""
    groups = [{"params": [avatar.texture.table], "lr": cfg.optim.lr, "name": "table"},
              {"params": list(avatar.texture.mlp.parameters()), "lr": cfg.optim.lr_mlp, "name": "mlp"}]
    if avatar.dmtet is not None:
        h = avatar.dmtet.cell_size
        groups.append({"params": [avatar.dmtet.sdf], "lr": cfg.optim.lr_sdf * h, "name": "sdf"})
        groups.append({"params": [avatar.dmtet.deform], "lr": cfg.optim.lr_deform, "name": "deform"})
        if avatar.offset is not None:
            groups.append({"params": [avatar.offset], "lr": cfg.optim.lr_offset * h, "name": "offset"})
    return groups


def load_parametric_model(cfg: ReconstructConfig, device):
    """The parametric model the config selects (``body_model`` / ``hand_model``, ``model_dir``,
    ``model_options``); a missing or bad SMPL-X / MANO file is a :class:`ReconstructionError`."""
    from havefun.body import ModelFileError, load_model
    from havefun.config import model_kwargs

    try:
        return load_model(cfg.kind, device=device, **model_kwargs(cfg.kind, cfg.body_model, cfg.hand_model, cfg.model_dir, cfg.model_options))
    except ModelFileError as e:
        raise ReconstructionError(f"cannot load the {cfg.kind} model: {e}") from e


def check_subject_model(meta, model, where) -> None:
    """The subject's body-model parameters must be for ``model`` (same backend id and sizes)."""
    option = "body_model" if model.kind == "body" else "hand_model"
    problems = []
    if meta.model != model.model_id:
        problems.append(f"its parameters are for the {meta.model!r} model, the config loads {model.model_id!r}")
    for field, ours, name in (("num_joints", model.num_joints, "joints"), ("num_shape", model.num_shape, "shape parameters"),
                              ("num_expr", model.num_expr, "expression coefficients")):
        theirs = getattr(meta, field)
        if theirs is not None and int(theirs) != ours:
            problems.append(f"it has {theirs} {name}, the model {ours}")
    if problems:
        from havefun.body import BACKENDS

        family = str(meta.model).split("-")[0]
        fix = (f"pass {option}={family}" if family in BACKENDS[model.kind] and family != model.backend
               else "match model_options (gender, side, num_betas, num_expression) to the subject")
        raise ReconstructionError(f"the subject at {where} does not fit the model: {'; '.join(problems)}; {fix}")


def _make_guidance(cfg: ReconstructConfig, tgt: dict, device):
    if cfg.guidance.backend == "none":
        return None
    from havefun.guidance.driver import SDSDriver

    # a missing or unreadable prior raises FileNotFoundError / ValueError naming the file and the
    # train_prior command for this kind (the app prints it as one line)
    return SDSDriver(cfg.guidance, tgt, device, shots=cfg.data.shots, lambda_sds=cfg.loss.lambda_sds, kind=cfg.kind)


def _write_losses(path: Path, rows: list[dict]) -> None:
    from havefun.io import atomic_path

    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            for r in rows:
                w.writerow(r)


# ------------------------------------------------------------------------------------------ Hydra app
# out_dir is Hydra's run folder: without it Hydra fails while resolving hydra.run.dir
@hydra_app("reconstruct", register=register_configs, required=("out_dir", "data.subject_dir"),
           example="data.subject_dir=SUBJECT out_dir=results/run", run_dir="out_dir", errors=(ReconstructionError,))
def main(cfg: ReconstructConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get()
    if hc.mode == RunMode.MULTIRUN:  # each job of a sweep gets its own run folder: out_dir/<overrides>
        cfg.out_dir = hc.runtime.output_dir
        cfg.tag = cfg.tag or hc.job.override_dirname
    print(reconstruct(cfg))


if __name__ == "__main__":
    main()
