"""Where the time of one reconstruction iteration goes (a script, not a test).

    python benchmarks/profile_iteration.py [--subject DIR] [--kind body|hand|both] [--iterations 20]
        [--torch-profile] [--write] [Hydra overrides of the reconstruct config ...]

Sets up the reconstruction exactly as ``havefun.reconstruct`` does (same config composition, same
preset, its own helpers: pose refinement included), then runs its iteration (the extraction, the
whole objective of :mod:`havefun.objective`, every term, the backward and the step) with every
stage wrapped in a timer. Each timer accumulates the *exclusive* CPU time of its stage on this thread
(``time.thread_time``: what the stage costs, nearly independent of other processes loading the
machine; nested stages are subtracted from their parent) and its wall time. Backward passes of the
Warp ops are timed through their autograd functions; the rest of ``total.backward()`` is torch's
own backward ("backward: torch ops"; the perceptual network's backward is in it).
``--torch-profile`` also prints torch.profiler's op table.

Without ``--subject`` a subject of the preset's resolution is generated (index 1000 of the
evaluation split, as ``benchmarks/reconstruct.py`` does) into ``--data``. ``--write`` (with
``--kind both``: body and hand) writes the per-stage table into docs/PERFORMANCE.md, plus the
per-iteration total of the same iteration with the perceptual term switched to 1 - SSIM
(``--no-ssim-row`` skips that second run).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

from _common import ROOT, add_write_args, cpu_name, load_average, machine_line, write_section_blocks

TITLE = "Reconstruction iteration by stage"
INTRO = (
    "One iteration of the default preset's reconstruction (4 shots, no guidance), every stage timed by "
    "its thread CPU time (`time.thread_time`: what the stage costs on its own core, nearly independent of "
    "other processes on the machine; wall times on a shared machine are not), exclusive of the stages "
    "nested in it. *backward: torch ops* is the rest of `total.backward()` (torch's autograd, the "
    "perceptual network's backward included); each Warp op's backward is its own row. Median over the "
    "timed iterations after a warm-up. Regenerate with `python benchmarks/profile_iteration.py --kind both "
    "--write` (one thread, as every workflow job runs)."
)

_STACK: list = []
CPU = defaultdict(float)
WALL = defaultdict(float)
CALLS = defaultdict(int)


@contextlib.contextmanager
def section(name: str):
    """Exclusive thread-CPU and wall time of a stage (children subtracted from their parent)."""
    c0, w0 = time.thread_time(), time.perf_counter()
    _STACK.append([name, 0.0, 0.0])
    try:
        yield
    finally:
        _, cc, cw = _STACK.pop()
        dc, dw = time.thread_time() - c0, time.perf_counter() - w0
        CPU[name] += dc - cc
        WALL[name] += dw - cw
        CALLS[name] += 1
        if _STACK:
            _STACK[-1][1] += dc
            _STACK[-1][2] += dw


def wrap(owner, attr: str, name: str, static: bool = False, also=()):
    """Time ``owner.attr`` as stage ``name``; ``also``: modules that imported the same function by
    name (``from x import f``), whose binding is replaced too."""
    fn = owner.__dict__[attr] if static else getattr(owner, attr)
    fn = fn.__func__ if isinstance(fn, staticmethod) else fn

    @functools.wraps(fn)
    def timed(*a, **k):
        with section(name):
            return fn(*a, **k)

    setattr(owner, attr, staticmethod(timed) if static else timed)
    for mod in also:
        if getattr(mod, attr, None) is fn:
            setattr(mod, attr, timed)


def instrument() -> None:
    import havefun.avatar as A
    import havefun.geometry.dmtet as D
    import havefun.geometry.skinning as S
    import havefun.losses as L
    import havefun.objective as O
    import havefun.pose_refine as PR
    import havefun.render.mesh_renderer as MR
    import importlib

    RZ = importlib.import_module("havefun.render.rasterize")  # the package re-exports a function of that name
    TF = importlib.import_module("havefun.texture.field")
    HG = importlib.import_module("havefun.texture.hashgrid")
    from havefun.geometry import regularizers as REG
    import havefun.geometry as G

    wrap(D._dmtet_wp, "extract_topology", "extract: marching-tets topology")
    wrap(D._dmtet_wp._EdgeInterpFn, "forward", "extract: edge interpolation", static=True)
    wrap(D._dmtet_wp._EdgeInterpFn, "backward", "backward: edge interpolation", static=True)
    wrap(D.DMTet, "deformed_verts", "extract: deformed grid (tanh)")
    wrap(A, "transfer_skinning", "extract: skinning transfer")
    wrap(A.Avatar, "pose_vertices", "pose (rest)")
    wrap(A.Avatar, "_posed_mesh", "pose (rest)")
    wrap(A, "canonical_to_pose", "pose: bone transforms")
    wrap(importlib.import_module("havefun.geometry.drivable"), "lbs", "pose: LBS")  # DrivableMesh.pose -> pose_mesh -> lbs
    wrap(MR, "rasterize", "render: rasterize (+ checks)")
    wrap(MR, "interpolate", "render: interpolate (+ checks)")
    wrap(MR, "antialias", "render: antialias (+ checks)")
    wrap(MR, "vertex_normals", "render: vertex normals", also=(importlib.import_module("havefun.render"), A))
    wrap(MR.Cameras, "project", "render: project")
    wrap(MR.Cameras, "world_to_camera", "render: project")
    wrap(TF.TextureField, "forward", "texture: MLP + normalise")
    wrap(HG, "hash_encode", "texture: hash encode fwd", also=(TF,))
    wrap(HG._HashEncodeFn, "backward", "backward: hash encode", static=True)
    wrap(RZ._RasterizeFn, "backward", "backward: rasterize", static=True)
    wrap(RZ._InterpolateFn, "backward", "backward: interpolate", static=True)
    wrap(RZ._AntialiasFn, "backward", "backward: antialias", static=True)
    wrap(L, "ssim_per_image", "loss: SSIM")
    if hasattr(L, "Perceptual"):
        wrap(L.Perceptual, "__call__", "loss: perceptual fwd (LPIPS / SSIM)")
    wrap(L, "mse", "loss: mse/mask/normal/depth")
    wrap(L, "mask_loss", "loss: mse/mask/normal/depth")
    wrap(L, "normal_loss", "loss: mse/mask/normal/depth")
    wrap(L, "depth_loss", "loss: mse/mask/normal/depth")
    wrap(REG, "laplacian_normal_loss", "loss: Laplacian", also=(G, O))
    wrap(REG, "sdf_reg_loss", "loss: sdf_reg", also=(G, O))
    wrap(D.DMTet, "sdf_residual_cells", "loss: sdf_residual")
    wrap(O, "texture_smoothness", "loss: texture smoothness")
    wrap(O, "view_losses", "loss: views and crops (rest)")
    wrap(O.Objective, "__call__", "objective (rest)")
    wrap(A.Avatar, "render", "render: views and crops (rest)")
    wrap(PR.PoseRefinement, "forward", "pose refinement")
    wrap(PR.PoseRefinement, "penalty", "pose refinement")


def build(subject: str, kind: str, shots: int, overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from havefun.config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose("reconstruct", overrides=[f"subject={kind}", f"data.subject_dir={subject}", "out_dir=/tmp/unused",
                                                f"data.shots={shots}", "progress=false", *overrides])
    return OmegaConf.to_object(cfg)


def setup(cfg):
    """Everything ``havefun.reconstruct.reconstruct`` builds before its loop (its own helpers, in its order)."""
    import havefun.reconstruct as R
    from havefun.app import resolve_device
    from havefun.avatar import Avatar, AvatarConfig
    from havefun.config import loss_for_views
    from havefun.losses import Perceptual
    from havefun.objective import Objective

    device = resolve_device(cfg.device)
    if device.type == "cpu" and cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    model, shape, tgt, crops = R._load_targets(cfg, device)
    torch.manual_seed(cfg.optim.seed)
    avatar = Avatar(model, shape, AvatarConfig.of(cfg.model, cfg.method)).to(device)
    perceptual = Perceptual.from_config(cfg.loss)
    groups = R.optimizer_groups(cfg, avatar)
    pose_refine = R._make_pose_refinement(cfg, model, shape, tgt, device)
    if pose_refine is not None:
        groups.append({"params": list(pose_refine.parameters()), "lr": cfg.optim.lr_pose, "name": "pose"})
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15, fused=device.type in ("cpu", "cuda"))  # as havefun.reconstruct
    gen = torch.Generator(device="cpu").manual_seed(cfg.optim.seed)
    objective = Objective(loss_for_views(cfg.loss, len(tgt["cameras"])), avatar, tgt, crops=crops, pose_refine=pose_refine,
                          perceptual=perceptual, iterations=cfg.optim.iterations, model=model, shape=shape[None])
    return dict(avatar=avatar, perceptual=perceptual, opt=opt, gen=gen, objective=objective)


def iteration(cfg, s, step: int, iters: int) -> None:
    """The body of havefun.reconstruct's loop (no guidance, no logging, no checkpoints), stage by stage:
    the objective is :class:`havefun.objective.Objective`, every term of the run (the stages inside it are
    timed by :func:`instrument`'s wrappers; ``iters`` is the run's length here)."""
    avatar, opt, objective = s["avatar"], s["opt"], s["objective"]
    objective.iterations = iters  # sdf_reg's decay over the profiled run
    with section("iteration (rest: Python, glue)"):
        with section("extract (rest)"):
            mesh = avatar.extract(where=f"iteration {step}", training=True)
        terms = objective(mesh, step, s["gen"])
        with section("loss: sum + isfinite"):
            total = sum(terms.values())
            torch.isfinite(total).item()
        with section("backward: torch ops (rest)"):
            opt.zero_grad(set_to_none=True)
            total.backward()
        with section("optimizer step (Adam)"):
            opt.step()
            if cfg.model.sdf_band_cells > 0 and avatar.dmtet is not None:
                avatar.dmtet.clamp_sdf_(cfg.model.sdf_band_cells)


def generate(kind: str, data: Path, overrides: list[str]) -> Path:
    """A subject at the preset's resolution in ``data`` (made once), as benchmarks/reconstruct.py does."""
    from hydra import compose, initialize_config_dir

    from havefun.body import load_model
    from havefun.config import register_configs
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        probe = compose("reconstruct", overrides=[f"subject={kind}", "data.subject_dir=x", "out_dir=y", *overrides])
    res = int(probe.data.resolution or 256)
    subj = data / f"{kind}_{res}"
    if not (subj / "subject.json").is_file():
        generate_subject(load_model(kind), kind, 1000, subj,
                         BenchmarkConfig(kind=kind, resolution=res, n_eval=2, texture_resolution=512, noise=NoiseConfig(level=0.0)))
    return subj


def profile(subject: str, kind: str, shots: int, overrides: list[str], iterations: int, warmup: int) -> dict:
    """Per-iteration thread CPU / wall times and the per-stage sums of ``iterations`` timed iterations."""
    cfg = build(subject, kind, shots, overrides)
    s = setup(cfg)
    if not getattr(instrument, "done", False):
        instrument()
        instrument.done = True
    iters = warmup + iterations
    for step in range(warmup):
        iteration(cfg, s, step, iters)
    CPU.clear(), WALL.clear(), CALLS.clear()
    per_cpu, per_wall = [], []
    for step in range(warmup, iters):
        c0, w0 = time.thread_time(), time.perf_counter()
        iteration(cfg, s, step, iters)
        per_cpu.append(time.thread_time() - c0)
        per_wall.append(time.perf_counter() - w0)
    name = getattr(s["perceptual"], "name", "?")
    return dict(kind=kind, cfg=cfg, state=s, per_cpu=per_cpu, per_wall=per_wall, cpu=dict(CPU), wall=dict(WALL),
                calls=dict(CALLS), n=iterations, perceptual=name)


def print_profile(r: dict, shots: int) -> None:
    n, cpu = r["n"], r["cpu"]
    tot = sum(cpu.values())
    print(f"# {cpu_name()}, torch {torch.__version__}, threads {torch.get_num_threads()}; {r['kind']}, {shots} shots, {n} iterations, "
          f"perceptual {r['perceptual']}")
    print(f"# per iteration: thread CPU median {1e3 * statistics.median(r['per_cpu']):.1f} ms (min {1e3 * min(r['per_cpu']):.1f}); "
          f"wall median {1e3 * statistics.median(r['per_wall']):.1f} ms (min {1e3 * min(r['per_wall']):.1f})")
    print(f"{'stage':45s} {'CPU ms/it':>10s} {'share':>6s} {'wall ms/it':>11s} {'calls/it':>9s}")
    for k in sorted(cpu, key=lambda k: -cpu[k]):
        print(f"{k:45s} {1e3 * cpu[k] / n:10.2f} {100 * cpu[k] / tot:5.1f}% {1e3 * r['wall'][k] / n:11.2f} {r['calls'][k] / n:9.1f}")


def markdown(results: list[dict], ssim: dict, shots: int) -> str:
    kinds = [r["kind"] for r in results]
    med = {r["kind"]: 1e3 * statistics.median(r["per_cpu"]) for r in results}
    lines = [machine_line("cpu", load=True)]
    load = load_average()
    if load is not None and load > 1.25 * (os.cpu_count() or 1):
        lines[0] += (" The machine was shared (load above its core count): the thread CPU figures hold, wall times "
                     "would not; a stage's thread time still grows a little under load (shared caches).")
    lines.append("")
    per = "; ".join(f"{k} **{med[k]:.0f} ms** (min {1e3 * min(r['per_cpu']):.0f}), perceptual term {r['perceptual']}"
                    for k, r in zip(kinds, results))
    lines.append(f"Thread CPU time per iteration, {shots} shots, median of {results[0]['n']} iterations: {per}.")
    if ssim:
        alt = "; ".join(f"{k} {1e3 * statistics.median(r['per_cpu']):.0f} ms" for k, r in ssim.items())
        lines.append(f"The same iteration with `loss.perceptual_kind=ssim` (1 - SSIM instead of LPIPS): {alt}.")
    lines.append("")
    head = "| stage | " + " | ".join(f"{k} ms/it | {k} share" for k in kinds) + " |"
    lines += [head, "|---|" + "---:|---:|" * len(kinds)]
    names = sorted({k for r in results for k in r["cpu"]}, key=lambda k: -sum(r["cpu"].get(k, 0.0) for r in results))
    for name in names:
        cells = []
        for r in results:
            tot = sum(r["cpu"].values())
            v = r["cpu"].get(name)
            cells += ["–", "–"] if v is None else [f"{1e3 * v / r['n']:.1f}", f"{100 * v / tot:.1f}%"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **total** | " + " | ".join(f"**{1e3 * sum(r['cpu'].values()) / r['n']:.1f}** | 100%" for r in results) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--subject", default=None, help="a subject folder (one --kind); default: generate one into --data")
    p.add_argument("--data", type=Path, default=Path(os.environ.get("HAVEFUN_CACHE_DIR", Path.home() / ".cache" / "havefun")) / "bench",
                   help="where generated subjects live (default $HAVEFUN_CACHE_DIR/bench)")
    p.add_argument("--kind", default="body", choices=["body", "hand", "both"])
    p.add_argument("--shots", type=int, default=4)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--torch-profile", action="store_true")
    p.add_argument("--no-ssim-row", action="store_true", help="with --write: skip the run with the 1 - SSIM perceptual term")
    add_write_args(p)
    p.add_argument("overrides", nargs="*", help="Hydra overrides of the reconstruct config")
    a = p.parse_args(argv)
    kinds = ["body", "hand"] if a.kind == "both" else [a.kind]
    if a.subject is not None and len(kinds) > 1:
        p.error("--subject takes one --kind")
    torch.set_num_threads(1)
    subjects = {k: a.subject or str(generate(k, a.data, a.overrides)) for k in kinds}
    results = []
    for k in kinds:
        r = profile(subjects[k], k, a.shots, a.overrides, a.iterations, a.warmup)
        print_profile(r, a.shots)
        results.append(r)
    if a.torch_profile:
        from torch.profiler import ProfilerActivity, profile as tprofile

        r = results[-1]
        iters = a.warmup + a.iterations
        with tprofile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for step in range(3):
                iteration(r["cfg"], r["state"], iters + step, iters + 3)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=40))
        print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=40))
    if a.write:
        ssim = {}
        if not a.no_ssim_row and any(r["perceptual"] != "ssim" for r in results):
            for k in kinds:
                ssim[k] = profile(subjects[k], k, a.shots, [*a.overrides, "loss.perceptual_kind=ssim"], a.iterations, a.warmup)
        for r in results:
            r.pop("state"), r.pop("cfg")
        write_section_blocks("profile_iteration", TITLE, INTRO, "cpu", markdown(results, ssim, a.shots), a.perf_file)
        print(f"wrote the profile_iteration section of {a.perf_file}")


if __name__ == "__main__":
    sys.exit(main())
