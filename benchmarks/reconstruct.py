"""Time per iteration and total time of one reconstruction (a script, not a test).

    python benchmarks/reconstruct.py --preset default --kind body [--iterations 40] [--write]
    python benchmarks/reconstruct.py --preset paper --kind body --device cuda --iterations 60 --write
    python benchmarks/reconstruct.py --end-to-end --kind both --guidance none zero123 --profile 5 --write

``--end-to-end``: the paper's setting on CUDA (the paper preset: 512², the paper's tet grid, body 8 shots
and 17,000 iterations, hand 2 shots and 2,000), with SDS every step from a randomly initialised
Zero123-XL-sized network standing in for the real weights (``--guidance zero123``; the network of
benchmarks/guidance.py, fp16, ``--cuda-graph`` replays its UNet forward from a CUDA graph) and/or
without guidance (``none``). Wall time is measured over the whole run (set-up and the final
artifacts included) when ``--iterations`` is the schedule's, per-iteration time as the mean over the
steady iterations (the device synchronised only at the first and last of them, so host and device
overlap as in a real run). ``--profile K`` also runs the torch profiler over K steady iterations:
the top kernels and the summed kernel time per iteration against the wall time (a loop bound by
host overhead shows far less kernel time than wall time). ``--write`` puts the table in the
"End to end on the GPU" section of docs/PERFORMANCE.md.

Generates (or reuses) one FS-Anny subject at the preset's resolution, runs the reconstruction app
for ``--iterations`` steps and reports the median time per iteration after a warm-up, the time to
first iteration (set-up: model, grid, SDF initialisation), and the total for the preset's full
schedule (measured when ``--iterations`` equals it, otherwise extrapolated and marked so).
``--write`` replaces this device type's block of the "Reconstruction" section of
docs/PERFORMANCE.md (``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from _common import ROOT, add_write_args, machine_line, sync, write_block, write_section_blocks

TITLE = "Reconstruction"
INTRO = (
    "One subject, the whole reconstruction app: time per iteration (median after warm-up, synchronised, all "
    "losses and the optimiser step included) and the total for the preset's schedule."
)


E2E_TITLE = "End to end on the GPU: the paper's setting"
E2E_SECTION = f"{E2E_TITLE} (`benchmarks/reconstruct.py --end-to-end`)"  # the second section this script writes
E2E_INTRO = (
    "`benchmarks/reconstruct.py --end-to-end`: the paper preset (512², the paper's tet grid; body 8 shots, 17,000 "
    "iterations; hand 2 shots, 2,000 iterations) on one GPU, with SDS every step from a randomly initialised "
    "Zero123-XL-sized network (fp16; UNet2DConditionModel with SD 1.x's config and 8 input channels, the SD VAE, "
    "CLIP ViT-L/14: architecture only, for timing) or without guidance. *measured*: the whole run's wall time "
    "(set-up and final artifacts included); *N of M iterations measured*: a run of the full schedule stopped by "
    "`--deadline-s` (the N iterations' wall time is measured, the total adds (M − N) × the steady rate); "
    "*extrapolated*: set-up + iterations × the mean steady per-iteration time. Kernel ms: the torch profiler's summed "
    "device time per iteration over `--profile K` iterations right after the warm-up (not in the steady rate); "
    "GPU busy = kernel / wall. The texture loss's perceptual term is whatever `havefun.losses.Perceptual` finds on "
    "the machine (1 − SSIM where no LPIPS weights are there, as on the GPU machine unless they are carried there)."
)

_XL_CACHE: dict = {}


def _random_xl(device: str, cuda_graph: bool, size: str = "xl", channels_last: bool = False):
    """The randomly initialised Zero123-XL-sized prior (built once per process; ``size="tiny"``: the
    test-sized network, for a smoke run on the CPU)."""
    key = (device, cuda_graph, size, channels_last)
    if key not in _XL_CACHE:
        precision = "fp16" if torch.device(device).type == "cuda" else "fp32"
        if size == "xl":
            from guidance import xl_prior

            prior, _ = xl_prior(torch.device(device), precision)
        else:
            from havefun.guidance.zero123 import Zero123Prior, build_random_zero123

            parts = build_random_zero123("tiny", seed=0)
            pr = parts["cc_projection"].projection
            cc = torch.nn.Linear(pr.in_features, pr.out_features)
            cc.load_state_dict(pr.state_dict())
            prior = Zero123Prior(parts["unet"], parts["vae"], parts["image_encoder"], cc, parts["scheduler"].alphas_cumprod,
                                 precision=precision).to_device(device)
        if channels_last:  # NHWC convolutions (the tensor cores' layout) for the UNet and the VAE
            prior.unet.to(memory_format=torch.channels_last)
            prior.vae.to(memory_format=torch.channels_last)
        if cuda_graph:
            from havefun.guidance.base import GraphedForward

            prior._graphed = GraphedForward(prior._unet_eps)
        _XL_CACHE.clear()
        _XL_CACHE[key] = prior
    return _XL_CACHE[key]


def _kernel_table(prof, n_iter: int, top: int = 12) -> tuple[float, list[tuple[str, float, int]]]:
    """(summed device ms per iteration, [(kernel, ms per iteration, calls per iteration)] of the top kernels)."""
    rows = []
    total_us = 0.0
    for evt in prof.key_averages():
        us = float(getattr(evt, "self_device_time_total", 0.0) or 0.0)
        if us <= 0:
            continue
        total_us += us
        rows.append((evt.key, us / 1e3 / n_iter, evt.count / n_iter))
    rows.sort(key=lambda r: -r[1])
    return total_us / 1e3 / n_iter, rows[:top]


class _Deadline(Exception):
    """Raised from the optimiser's step once a run's ``deadline_s`` has passed (the run stops there)."""


def run(preset: str, kind: str, device: str, iterations: int, shots: int, data_root: Path, guidance: str = "none",
        profile: int = 0, cuda_graph: bool = False, mean_rate: bool = False, prior_size: str = "xl",
        channels_last: bool = False, deadline_s: float | None = None) -> dict:
    """One reconstruction of ``iterations`` steps, timed.

    ``deadline_s``: stop after the first iteration that ends more than this many seconds after the start
    (the schedule stays the full one): the wall time of the iterations done is measured, the rest
    extrapolated from the steady rate (``done`` in the row). ``profile``: the torch profiler over
    ``profile`` iterations right after the warm-up (excluded from the steady rate).
    """
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import havefun.reconstruct as R
    from havefun.body import load_model
    from havefun.config import register_configs
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        probe = compose("reconstruct", overrides=[f"subject={kind}", f"preset={preset}", "data.subject_dir=x", "out_dir=y"])
    res = int(probe.data.resolution or 256)
    full_iters = int(probe.optim.iterations)
    subj = data_root / f"{kind}_{res}"
    if not (subj / "subject.json").is_file():
        generate_subject(load_model(kind), kind, 1000, subj, BenchmarkConfig(kind=kind, resolution=res, n_eval=2, texture_resolution=512, noise=NoiseConfig(level=0.0)))
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        gov = ["guidance=zero123", "guidance.checkpoint=random-zero123-xl"] if guidance == "zero123" else []
        cfg = compose("reconstruct", overrides=[f"subject={kind}", f"preset={preset}", f"data.subject_dir={subj}", f"out_dir={data_root / f'run_{kind}_{guidance}'}",
                                                f"data.shots={shots}", f"optim.iterations={iterations}", f"device={device}", "progress=false",
                                                "resume=false", f"optim.checkpoint_every={iterations + 1}", "optim.log_every=1000000", *gov])
    obj = OmegaConf.to_object(cfg)

    import havefun.guidance.driver as D

    real_make = D.make_prior
    if guidance == "zero123":  # the random XL network stands in for a checkpoint folder
        prior = _random_xl(device, cuda_graph, prior_size, channels_last)
        D.make_prior = lambda gcfg, dev, **kw: prior

    # time every iteration through the optimiser's step (the end of an iteration). mean_rate: the device
    # is synchronised only at the first steady step and the last (host and device overlap as in a run)
    warm_n = min(5, max(iterations // 2 - 1, 1))
    prof_end = warm_n + profile if profile and iterations - 1 > warm_n + profile else warm_n  # profiled: (warm_n, prof_end]
    stamps = []
    real_step = torch.optim.Adam.step
    prof_box: dict = {}
    t0 = time.perf_counter()

    def timed_step(self, *a, **k):
        out = real_step(self, *a, **k)
        n = len(stamps)
        late = deadline_s is not None and time.perf_counter() - t0 > deadline_s and n > prof_end + 1
        if not mean_rate or late or n in (warm_n, prof_end, iterations - 1):
            sync(device)
        stamps.append(time.perf_counter())
        if prof_end > warm_n and n == warm_n:  # profile the iterations right after the warm-up
            from torch.profiler import ProfilerActivity, profile as tprofile

            acts = [ProfilerActivity.CUDA] if torch.device(device).type == "cuda" else [ProfilerActivity.CPU]
            prof_box["p"] = tprofile(activities=acts)
            prof_box["p"].__enter__()
            prof_box["t"] = time.perf_counter()
        if prof_end > warm_n and n == prof_end and "p" in prof_box:
            prof_box["wall"] = (time.perf_counter() - prof_box["t"]) / profile
            prof_box["p"].__exit__(None, None, None)
        if late:
            raise _Deadline
        return out

    torch.optim.Adam.step = timed_step
    t0 = time.perf_counter()
    stopped = False
    try:
        R.reconstruct(obj)
    except _Deadline:
        stopped = True
    finally:
        torch.optim.Adam.step = real_step
        D.make_prior = real_make
    t_end = time.perf_counter()
    per_it = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
    steady_start = prof_end  # the profiled iterations are not in the steady time
    if mean_rate:
        med = (stamps[-1] - stamps[steady_start]) / max(len(stamps) - 1 - steady_start, 1)
    else:
        warm = per_it[max(min(5, len(per_it) // 2), steady_start):] or per_it
        med = statistics.median(warm)
    setup = stamps[0] - t0 - med if stamps else float("nan")
    done = len(stamps)
    measured = iterations == full_iters and not stopped
    total = (t_end - t0) if measured else setup + med * full_iters
    row = dict(preset=preset, kind=kind, device=device, res=res, shots=shots, iterations=iterations,
               full_iterations=full_iters, per_it_ms=med * 1e3, setup_s=setup, total_s=total, measured=measured,
               done=done, wall_done_s=(stamps[-1] - t0) if stamps else float("nan"),
               guidance=guidance, cuda_graph=cuda_graph, channels_last=channels_last,
               cudnn_benchmark=bool(torch.backends.cudnn.benchmark))
    if "p" in prof_box:
        row["kernel_ms"], row["top"] = _kernel_table(prof_box["p"], profile)
        row["prof_wall_ms"] = prof_box["wall"] * 1e3
        row["profiled"] = profile
    return row


def _how(r: dict) -> str:
    if r["measured"]:
        return "measured"
    done = r.get("done", r["iterations"])
    if done < r["full_iterations"] and "wall_done_s" in r:
        return (f"{done} of {r['full_iterations']} iterations measured ({r['wall_done_s']:.0f} s wall, set-up included), "
                "the rest extrapolated")
    return "extrapolated from {} iterations".format(r["iterations"])


def _deadline(specs: list[str] | None, kind: str, guidance: str) -> float | None:
    """``--deadline-s`` entries ``S``, ``KIND=S`` or ``KIND:GUIDANCE=S``: the most specific one that matches."""
    best, rank = None, -1
    for spec in specs or []:
        key, _, val = spec.rpartition("=")
        k, _, g = key.partition(":")
        r = (2 if g else 1) if k else 0
        if (not k or k == kind) and (not g or g == guidance) and r > rank:
            best, rank = float(val), r
    return best


def e2e_markdown(rows: list[dict], device: torch.device) -> str:
    """The end-to-end block: machine line, the table, then each profiled row's top kernels."""
    head = rows[0]["machine"] if rows and "machine" in rows[0] else machine_line(device, packages=("warp", "diffusers"))
    lines = [head, "",
             "| kind | shots | guidance | ms / iteration | kernel ms / iteration | GPU busy | set-up s | iterations | wall time | |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        tot = f"{r['total_s'] / 60:.1f} min" if r["total_s"] > 120 else f"{r['total_s']:.1f} s"
        how = _how(r)
        opts = [o for o, on in (("UNet as CUDA graph", r.get("cuda_graph")), ("channels-last", r.get("channels_last")),
                                 ("cudnn.benchmark", r.get("cudnn_benchmark"))) if on and r["guidance"] != "none"]
        g = r["guidance"] + (f" ({', '.join(opts)})" if opts else "")
        k = f"{r['kernel_ms']:.1f}" if "kernel_ms" in r else "–"
        busy = f"{100 * r['kernel_ms'] / r['prof_wall_ms']:.0f}%" if "kernel_ms" in r else "–"
        lines.append(f"| {r['kind']} | {r['shots']} | {g} | {r['per_it_ms']:.1f} | {k} | {busy} | {r['setup_s']:.1f} | "
                     f"{r['full_iterations']} | {tot} | {how} |")
    for r in rows:
        if "top" not in r:
            continue
        lines += ["", f"Top kernels, {r['kind']} {r['shots']} shots, guidance {r['guidance']} ({r['profiled']} profiled iterations; "
                  f"wall {r['prof_wall_ms']:.1f} ms / iteration under the profiler, kernels {r['kernel_ms']:.1f} ms):", "",
                  "| kernel | ms / iteration | launches / iteration |", "|---|---:|---:|"]
        for name, ms, calls in r["top"]:
            name = name.replace("|", "\\|")
            lines.append(f"| `{name[:90]}` | {ms:.2f} | {calls:.0f} |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict], device: torch.device) -> str:
    """This device's block: the machine line (with the host load average) and the table."""
    lines = [machine_line(device, load=True), "",
             "| preset | kind | image | shots | ms / iteration | set-up s | iterations | total | |", "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        tot = f"{r['total_s'] / 60:.1f} min" if r["total_s"] > 120 else f"{r['total_s']:.1f} s"
        how = "measured" if r["measured"] else "extrapolated from {} iterations".format(r["iterations"])
        lines.append(f"| {r['preset']} | {r['kind']} | {r['res']}² | {r['shots']} | {r['per_it_ms']:.1f} | {r['setup_s']:.1f} | {r['full_iterations']} | {tot} | {how} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="default")
    p.add_argument("--kind", default="body", choices=["body", "hand", "both"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--shots", type=int, default=4)
    p.add_argument("--data", default=None, help="folder for the generated subject (default: a temp folder)")
    p.add_argument("--end-to-end", action="store_true", help="the paper's setting on CUDA (module docstring)")
    p.add_argument("--guidance", nargs="+", choices=["none", "zero123"], default=None,
                   help="end to end: runs without guidance and/or with the random Zero123-XL-sized prior (default: both)")
    p.add_argument("--profile", type=int, default=0, help="profile the last K iterations of each run (torch profiler)")
    p.add_argument("--cuda-graph", action="store_true", help="end to end: replay the prior's UNet forward from a CUDA graph")
    p.add_argument("--channels-last", action="store_true", help="end to end: the prior's UNet and VAE in channels-last layout")
    p.add_argument("--cudnn-benchmark", action="store_true", help="torch.backends.cudnn.benchmark = True (autotuned convolutions)")
    p.add_argument("--deadline-s", nargs="+", default=None, metavar="[KIND[:GUIDANCE]=]S",
                   help="end to end: stop a run after S seconds (the schedule stays the full one; the rest is extrapolated)")
    p.add_argument("--json", type=Path, default=None, help="end to end: append each run's row to this JSON-lines file when it ends")
    p.add_argument("--from-json", type=Path, default=None,
                   help="end to end: write the table from rows another run saved with --json (the machine line saved with them)")
    p.add_argument("--prior-size", choices=["xl", "tiny"], default="xl", help="tiny: a test-sized network (CPU smoke runs only)")
    add_write_args(p)
    a = p.parse_args(argv)
    kinds = ["body", "hand"] if a.kind == "both" else [a.kind]
    root = Path(a.data) if a.data else Path(tempfile.mkdtemp(prefix="havefun-bench-"))
    if a.cudnn_benchmark:
        torch.backends.cudnn.benchmark = True
    if a.end_to_end and a.from_json is not None:
        import json

        rows = [json.loads(ln) for ln in a.from_json.read_text().splitlines() if ln.strip()]
        text = e2e_markdown(rows, None)
        print("\n" + text)
        if a.write:
            section = E2E_SECTION
            write_block("reconstruct_e2e:intro", E2E_INTRO, a.perf_file, section=section, first=True)
            write_block("reconstruct_e2e:cuda", f"### CUDA\n\n{text.strip()}", a.perf_file, section=section)
            print(f"wrote {a.perf_file}")
        return
    if a.end_to_end:
        device = "cuda" if a.device == "cpu" and torch.cuda.is_available() else a.device
        rows = []
        for k in kinds:
            shots = a.shots if a.shots != 4 else (8 if k == "body" else 2)
            for g in a.guidance or ["none", "zero123"]:
                its = a.iterations if a.iterations != 40 else None
                if its is None:
                    from hydra import compose, initialize_config_dir

                    from havefun.config import register_configs

                    register_configs()
                    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
                        its = int(compose("reconstruct", overrides=[f"subject={k}", "preset=paper", "data.subject_dir=x", "out_dir=y"]).optim.iterations)
                r = run("paper", k, device, its, shots, root, guidance=g, profile=a.profile, cuda_graph=a.cuda_graph, mean_rate=True,
                        prior_size=a.prior_size, channels_last=a.channels_last, deadline_s=_deadline(a.deadline_s, k, g))
                r["machine"] = machine_line(torch.device(device), packages=("warp", "diffusers"))
                rows.append(r)
                if a.json is not None:
                    import json

                    with open(a.json, "a") as fh:
                        fh.write(json.dumps(r) + "\n")
                print(f"{k:5s} {shots} shots guidance={g:8s} {r['per_it_ms']:.1f} ms/it  setup {r['setup_s']:.1f} s  total "
                      f"{r['total_s']:.1f} s ({'measured' if r['measured'] else 'extrapolated'})"
                      + (f"  kernels {r['kernel_ms']:.1f} ms/it (profiled wall {r['prof_wall_ms']:.1f})" if "kernel_ms" in r else ""), flush=True)
        dev = torch.device(device)
        text = e2e_markdown(rows, dev)
        print("\n" + text)
        if a.write:
            section = E2E_SECTION
            write_block("reconstruct_e2e:intro", E2E_INTRO, a.perf_file, section=section, first=True)
            write_block(f"reconstruct_e2e:{dev.type}", f"### {dev.type.upper()}\n\n{text.strip()}", a.perf_file, section=section)
            print(f"wrote {a.perf_file}")
        return
    rows = [run(a.preset, k, a.device, a.iterations, a.shots, root) for k in kinds]
    for r in rows:
        print(f"{r['preset']:8s} {r['kind']:5s} {r['device']:5s} {r['res']}px  {r['per_it_ms']:.1f} ms/it  setup {r['setup_s']:.1f} s  "
              f"total {r['total_s']:.1f} s ({'measured' if r['measured'] else 'extrapolated'})")
    device = torch.device(a.device)
    text = markdown(rows, device)
    print("\n" + text)
    if a.write:
        write_section_blocks("reconstruct", TITLE, INTRO, device, text, a.perf_file)
        print(f"wrote {a.perf_file}")


if __name__ == "__main__":
    main()
