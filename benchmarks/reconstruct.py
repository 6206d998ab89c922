"""Time per iteration and total time of one reconstruction (a script, not a test).

    python benchmarks/reconstruct.py --preset default --kind body [--iterations 40] [--write]
    python benchmarks/reconstruct.py --preset paper --kind body --device cuda --iterations 60 --write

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

from _common import ROOT, add_write_args, machine_line, sync, write_section_blocks

TITLE = "Reconstruction"
INTRO = (
    "One subject, the whole reconstruction app: time per iteration (median after warm-up, synchronised, all "
    "losses and the optimiser step included) and the total for the preset's schedule."
)


def run(preset: str, kind: str, device: str, iterations: int, shots: int, data_root: Path) -> dict:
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
        cfg = compose("reconstruct", overrides=[f"subject={kind}", f"preset={preset}", f"data.subject_dir={subj}", f"out_dir={data_root / 'run'}",
                                                f"data.shots={shots}", f"optim.iterations={iterations}", f"device={device}", "progress=false",
                                                "resume=false", f"optim.checkpoint_every={iterations + 1}", "optim.log_every=1000000"])
    obj = OmegaConf.to_object(cfg)

    # time every iteration through the optimiser's step (the end of an iteration)
    stamps = []
    real_step = torch.optim.Adam.step

    def timed_step(self, *a, **k):
        out = real_step(self, *a, **k)
        sync(device)
        stamps.append(time.perf_counter())
        return out

    torch.optim.Adam.step = timed_step
    t0 = time.perf_counter()
    try:
        R.reconstruct(obj)
    finally:
        torch.optim.Adam.step = real_step
    t_end = time.perf_counter()
    per_it = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
    warm = per_it[min(5, len(per_it) // 2):]
    med = statistics.median(warm)
    setup = stamps[0] - t0 - med if stamps else float("nan")
    measured = iterations == full_iters
    total = (t_end - t0) if measured else setup + med * full_iters
    return dict(preset=preset, kind=kind, device=device, res=res, shots=shots, iterations=iterations,
                full_iterations=full_iters, per_it_ms=med * 1e3, setup_s=setup, total_s=total, measured=measured)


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
    add_write_args(p)
    a = p.parse_args(argv)
    kinds = ["body", "hand"] if a.kind == "both" else [a.kind]
    root = Path(a.data) if a.data else Path(tempfile.mkdtemp(prefix="havefun-bench-"))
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
