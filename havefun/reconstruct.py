"""Reconstruct an avatar from the first N images of a subject (paper Sec. 3.3): a Hydra app.

``python -m havefun.reconstruct data.subject_dir=DIR data.shots=4 out_dir=RUN [subject=hand] [preset=paper]``

Few-shot reference (Eq. 10–11): per training image, render the avatar in that image's pose and
camera and compare: texture (perceptual + MSE), normal (1 − cos), depth (1 − Pearson), mask (MSE);
for the body also 256² renders of the head and hand regions with the same losses; for the hand
texture + mask + λ_lap · Laplacian normal loss. Few-shot guidance (Eq. 12) adds λ_sds · SDS on novel
views when a prior is configured (``guidance=own|zero123``). The objective is
:class:`havefun.objective.Objective`, the checkpoint and its resumption rules
:mod:`havefun.checkpoint`; this module builds the run (subject, model, avatar, optimiser,
objective, guidance), loops and writes.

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
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf
from tqdm import tqdm

from havefun.app import hydra_app, resolve_device
from havefun.avatar import Avatar, AvatarConfig
from havefun.body import BACKENDS, ModelFileError, load_model
from havefun.checkpoint import (FINAL_ARTIFACTS, NOT_HASHED, RESUME_MODES, RUN_FILES, load_checkpoint, restore, resume_mode,
                                run_fingerprint, save_checkpoint)
from havefun.config import ReconstructConfig, loss_for_views, model_for_views, model_kwargs, register_configs, validate_reconstruct
from havefun.data import DatasetError, load_subject
from havefun.geometry import EmptySurfaceError
from havefun.guidance.driver import SDSDriver
from havefun.geometry.meshstats import mesh_topology, unseen_surface_share
from havefun.io import atomic_path, check_out_dir, ensure_dir, write_json_atomic
from havefun.io.errors import ReconstructionError
from havefun.losses import Perceptual
from havefun.objective import Objective, crop_views, prepare_views, view_losses
from havefun.pose_refine import PoseRefinement
from havefun.shape_refine import refine_shape

__all__ = ["reconstruct", "ReconstructionError", "main", "prepare_views", "crop_views", "view_losses", "load_parametric_model",
           "check_subject_model", "optimizer_groups", "run_fingerprint", "NOT_HASHED", "RESUME_MODES", "FINAL_ARTIFACTS", "RUN_FILES",
           "resume_mode"]


def _write_renders(run_dir: Path, avatar, tgt: dict, pose_refine, mesh) -> None:
    """``renders/train_views.png``: the avatar (its extracted ``mesh``) beside each photo, in the poses it was
    matched in."""
    with torch.no_grad():
        pose, transl = pose_refine(tgt["pose"], tgt["transl"]) if pose_refine is not None else (tgt["pose"], tgt["transl"])
        out = avatar.render(tgt["cameras"], pose, tgt["expression"], transl, mesh=mesh)
    rows = [np.concatenate([out.rgb[i].cpu().numpy(), tgt["rgb"][i].cpu().numpy()], 1) for i in range(len(tgt["cameras"]))]
    img = (np.clip(np.concatenate(rows, 0), 0, 1) * 255).round().astype(np.uint8)
    with atomic_path(run_dir / "renders" / "train_views.png") as tmp:
        iio.imwrite(tmp, img)


def reconstruct(cfg: ReconstructConfig) -> Path:
    """Run (or resume) one reconstruction; returns the run folder."""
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

    model, shape, tgt, crops = _load_targets(cfg, device)
    pose_refine = _make_pose_refinement(cfg, model, shape, tgt, device)
    ckpt_path = run_dir / "checkpoint.pt"
    fingerprint = run_fingerprint(cfg)
    state = load_checkpoint(run_dir, mode, fingerprint, device)
    shape_info = None
    if cfg.optim.shape_steps > 0:  # the estimated shape refined on the photos' masks (havefun.shape_refine)
        if state is not None:  # resuming: the shape the run was built with
            shape = state["avatar"]["shape"].to(device=device, dtype=torch.float32).reshape(-1)
            shape_info = state.get("shape_refinement")
        else:
            shape, shape_info = refine_shape(model, shape, tgt, steps=cfg.optim.shape_steps, lr=cfg.optim.lr_shape,
                                             shape_reg=cfg.optim.shape_reg, pose_refine=pose_refine, lr_pose=cfg.optim.lr_pose,
                                             pose_reg=cfg.loss.pose_reg)

    torch.manual_seed(cfg.optim.seed)
    # the grid for this many photos (model.grid_shots), saved with the avatar
    avatar = Avatar(model, shape, AvatarConfig.of(model_for_views(cfg.model, len(tgt["cameras"])), cfg.method)).to(device)
    if avatar.dmtet is not None and cfg.optim.lr_deform == 0:
        avatar.dmtet.deform.requires_grad_(False)  # optim.lr_deform=0: the displacement stays at zero
    perceptual = Perceptual.from_config(cfg.loss)
    groups = optimizer_groups(cfg, avatar)
    if pose_refine is not None:
        groups.append({"params": list(pose_refine.parameters()), "lr": cfg.optim.lr_pose, "name": "pose"})
    # fused: one kernel per parameter instead of ~8 passes over the hash table (2M entries at the
    # default preset): the step 23 -> 3.5 ms on the CPU, the same update to float rounding
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15, fused=device.type in ("cpu", "cuda"))
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=list(cfg.optim.milestones), gamma=cfg.optim.gamma)
    gen = torch.Generator(device="cpu").manual_seed(cfg.optim.seed)
    guidance = _make_guidance(cfg, tgt, device)
    iters = cfg.optim.iterations
    objective = Objective(loss_for_views(cfg.loss, len(tgt["cameras"])), avatar, tgt, crops=crops, pose_refine=pose_refine,
                          perceptual=perceptual, iterations=iters, model=model, shape=shape[None])

    log_rows: list[dict] = []
    start = 0
    if state is not None:
        log_rows, start = restore(state, run_dir, avatar, opt, sched, gen, pose_refine)

    with atomic_path(run_dir / "config.yaml") as tmp:
        tmp.write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))

    geometry_from = int(round(cfg.optim.geometry_from * iters))
    geometry_until = int(round(cfg.optim.geometry_until * iters))
    bar = tqdm(range(start, iters), initial=start, total=iters, disable=not cfg.progress, desc="reconstruct", file=sys.stderr)
    last_good = start
    step = start
    nonfinite, last_checked = None, start - 1
    for step in bar:
        if cfg.stop_after is not None and step >= cfg.stop_after:
            break
        try:
            mesh = avatar.extract(where=f"iteration {step}", training=True)
        except EmptySurfaceError as e:
            raise ReconstructionError(f"the surface vanished at iteration {step} ({e}); last good checkpoint: {ckpt_path if last_good else 'none'}") from e
        terms = objective(mesh, step, gen)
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
        if step < geometry_from or step >= geometry_until:  # optim.geometry_from/_until: Adam skips parameters without a gradient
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
            save_checkpoint(ckpt_path, avatar, opt, sched, step + 1, log_rows, gen.get_state(), fingerprint, pose_refine,
                            shape_refinement=shape_info)
            last_good = step + 1
    else:
        step = iters
    bar.close()
    if cfg.stop_after is not None and step < iters:
        return run_dir  # stopped as if killed: leave the checkpoint, no final artifacts

    _write_results(run_dir, cfg, avatar, model, tgt, log_rows, objective=objective, pose_refine=pose_refine, perceptual=perceptual,
                   guidance=guidance, device=device, t_start=t_start, fingerprint=fingerprint, shape_refinement=shape_info)
    return run_dir


def _load_targets(cfg: ReconstructConfig, device):
    """The parametric model, the subject's shape ``[S]``, its first ``data.shots`` training views at the
    training resolution (:func:`prepare_views`) and, for the body with ``loss.crops``, the region
    crops (:func:`crop_views`, resampled from the full-resolution images)."""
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
    return model, shape, tgt, crops


def _make_pose_refinement(cfg: ReconstructConfig, model, shape: torch.Tensor, tgt: dict, device):
    """Corrections of the photos' estimated poses (:mod:`havefun.pose_refine`; ``optim.lr_pose > 0``), else None."""
    if cfg.optim.lr_pose <= 0:
        return None
    with torch.no_grad():
        rest = model.rest_vertices(shape[None])[0]
        size = float((rest.max(0).values - rest.min(0).values).norm())
    return PoseRefinement(tgt["pose"].shape[0], tgt["pose"].shape[1], 0.1 * size, device=device)


def _write_results(run_dir: Path, cfg: ReconstructConfig, avatar, model, tgt: dict, log_rows: list[dict], *, objective, pose_refine, perceptual,
                   guidance, device, t_start: float, fingerprint: dict, shape_refinement: dict | None = None) -> None:
    """The final artifacts: ``avatar.pt``, ``losses.csv``, ``renders/`` and ``meta.json`` (written last)."""
    avatar.save(run_dir / "avatar.pt")
    _write_losses(run_dir / "losses.csv", log_rows)
    mesh = avatar.extract()  # once: the void fill (model.fill_voids) makes it several times a training extraction
    _write_renders(run_dir, avatar, tgt, pose_refine, mesh)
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
        "iterations": cfg.optim.iterations,
        "perceptual": perceptual.describe(),
        "guidance": cfg.guidance.backend,
        "lambda_sds": guidance.lambda_sds if guidance is not None else 0.0,
        # the weights the objective used, resolved for the number of views (config.loss_for_views)
        "sdf_residual": objective.lw.sdf_residual,
        "crop_weight": objective.lw.crop_weight if objective.crops is not None else None,
        "grid": avatar.cfg.grid if avatar.dmtet is not None else None,  # model.grid, or model.grid_shots' for the views
        "device": str(device),
        "seconds": time.time() - t_start,
        "mesh": mesh_stats,
        "pose_refinement": pose_refine.describe() if pose_refine is not None else None,
        "shape_refinement": shape_refinement,
        "train_resolution": tgt["cameras"].width,
        "fingerprint": {k: v for k, v in fingerprint.items() if k != "items"},
    })


@torch.no_grad()
def _mesh_stats(avatar, mesh, tgt: dict) -> dict:
    """``meta.json["mesh"]``: size and topology of the extracted avatar (components, boundary and
    non-manifold edges, watertight, genus: :func:`havefun.geometry.meshstats.mesh_topology`) and
    ``unseen_share``, the share of its canonical surface area no training view shows (rasterised at
    512² at least, so that triangles smaller than a training pixel are not counted as unseen)."""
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
    body grids move alike), the displacement (``lr_deform``, pre-tanh; none at 0: it stays at zero) and
    the canonical offset (``lr_offset`` cells per step) where the avatar has them."""
    groups = [{"params": [avatar.texture.table], "lr": cfg.optim.lr, "name": "table"},
              {"params": list(avatar.texture.mlp.parameters()), "lr": cfg.optim.lr_mlp, "name": "mlp"}]
    if avatar.dmtet is not None:
        h = avatar.dmtet.cell_size
        groups.append({"params": [avatar.dmtet.sdf], "lr": cfg.optim.lr_sdf * h, "name": "sdf"})
        if cfg.optim.lr_deform > 0:
            groups.append({"params": [avatar.dmtet.deform], "lr": cfg.optim.lr_deform, "name": "deform"})
        if avatar.offset is not None:
            groups.append({"params": [avatar.offset], "lr": cfg.optim.lr_offset * h, "name": "offset"})
    return groups


def load_parametric_model(cfg: ReconstructConfig, device):
    """The parametric model the config selects (``body_model`` / ``hand_model``, ``model_dir``,
    ``model_options``); a missing or bad SMPL-X / MANO file is a :class:`ReconstructionError`."""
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
        family = str(meta.model).split("-")[0]
        fix = (f"pass {option}={family}" if family in BACKENDS[model.kind] and family != model.backend
               else "match model_options (gender, side, num_betas, num_expression) to the subject")
        raise ReconstructionError(f"the subject at {where} does not fit the model: {'; '.join(problems)}; {fix}")


def _make_guidance(cfg: ReconstructConfig, tgt: dict, device):
    if cfg.guidance.backend == "none":
        return None
    # a missing or unreadable prior raises FileNotFoundError / ValueError naming the file and the
    # train_prior command for this kind (the app prints it as one line)
    return SDSDriver(cfg.guidance, tgt, device, shots=cfg.data.shots, lambda_sds=cfg.loss.lambda_sds, kind=cfg.kind)


def _write_losses(path: Path, rows: list[dict]) -> None:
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
    hc = HydraConfig.get()
    if hc.mode == RunMode.MULTIRUN:  # each job of a sweep gets its own run folder: out_dir/<overrides>
        cfg.out_dir = hc.runtime.output_dir
        cfg.tag = cfg.tag or hc.job.override_dirname
    print(reconstruct(cfg))


if __name__ == "__main__":
    main()
