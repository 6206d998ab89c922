"""Photos → fit → reconstruction on FS-Anny subjects whose truth is known (docs/RESULTS.md, "Real-photo path").

For each kind: the benchmark subject's 8 training renders are written as JPEG "photos" carrying only an
EXIF ``FocalLengthIn35mmFilm`` (rounded to a millimetre, as a camera writes it), then go through the
real-photo chain: ``havefun.data.photos.preprocess_album`` (MediaPipe masks and keypoints) and
``havefun.fitting.fit_album`` (no truth used). The fit is measured against the truth
(:func:`havefun.fitting.metrics.fit_errors`), and the reconstruction (``havefun.reconstruct``, preset
``default``, 4 shots, no guidance) is run twice and evaluated on the subject's 24 true evaluation
views: on the benchmark with its **true** parameters and true masks, and on the **fitted** subject;
both without normal and depth maps, which real photos do not have.

    python benchmarks/photos.py --out results/photos_bench [--bench DIR] [--skip-reconstruct]

Prints a Markdown summary and writes ``OUT/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def _photos(subject: Path, dst: Path) -> None:
    import PIL.Image

    from havefun.data import load_subject

    s = load_subject(subject, splits=("train",))
    dst.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(s.train):
        img = PIL.Image.open(subject / "train" / f"{i:04d}" / "rgb.png").convert("RGB")
        diag = math.hypot(f.width, f.height)
        f35 = round(float(f.K[0, 0]) * math.hypot(36.0, 24.0) / diag)
        exif = PIL.Image.Exif()
        exif.get_ifd(0x8769)[41989] = int(f35)
        img.save(dst / f"{i:04d}.jpg", quality=95, exif=exif.tobytes())


def _run(cmd, log: Path) -> float:
    t0 = time.time()
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)}; see {log}")
    return time.time() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--bench", help="folder with body_eval_000 / hand_eval_000 (generated at 512² noise-free if missing)")
    p.add_argument("--kinds", nargs="+", default=["body", "hand"])
    p.add_argument("--shots", type=int, default=4)
    p.add_argument("--skip-reconstruct", action="store_true")
    p.add_argument("--reconstruct", nargs="+", default=["true", "fitted", "fitted_height"],
                   help="which subjects to reconstruct: true (benchmark), fitted, fitted_height (body)")
    p.add_argument("--iterations", type=int, default=None, help="optim.iterations (default: the preset's)")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from havefun.data.photos import PreprocessConfig, preprocess_album
    from havefun.fitting import FitConfig, fit_album
    from havefun.fitting.metrics import fit_errors

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bench = Path(a.bench) if a.bench else out / "bench"
    summary = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
               "date": time.strftime("%Y-%m-%d"), "kinds": {}}
    for kind in a.kinds:
        subj = bench / f"{kind}_eval_000"
        if not subj.exists():
            from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_split

            generate_split(kind, "eval", 1, bench, BenchmarkConfig(kind=kind, resolution=512, noise=NoiseConfig(level=0.0)))
        photos = out / kind / "photos"
        _photos(subj, photos)
        t0 = time.time()
        res = preprocess_album(photos, out / kind / "preprocessed", PreprocessConfig(kind=kind), progress=False)
        t_pre = time.time() - t0
        entry = {"preprocess_s": round(t_pre, 1), "found": sum(r.ok for r in res), "photos": len(res),
                 "failed": {r.file: r.error for r in res if not r.ok}, "fits": {}}
        variants = [("fitted", None)]
        if kind == "body":
            height = None
            from havefun.body import load_model
            from havefun.data import load_subject

            m = load_model("body")
            sh = torch.tensor(load_subject(subj, splits=("train",), load_images=False).meta.extra["truth"]["shape"])[None]
            v = m.rest_vertices(sh)[0, :, 1]
            height = round(float(v.max() - v.min()), 2)
            variants.append(("fitted_height", height))
            entry["true_height_m"] = height
        for name, h in variants:
            t0 = time.time()
            fitted = fit_album(out / kind / "preprocessed", out / kind / name, FitConfig(kind=kind, height_m=h), eval_from=subj, progress=False)
            err = fit_errors(fitted, subj)
            err["fit_s"] = round(time.time() - t0, 1)
            entry["fits"][name] = err
            print(f"[photos-bench] {kind} {name}: {json.dumps({k: round(v, 3) for k, v in err['mean'].items()})}", file=sys.stderr)
        if not a.skip_reconstruct:
            entry["reconstruct"] = {}
            runs = [r for r in [("true", subj)] + [(n, out / kind / n) for n, _ in variants] if r[0] in a.reconstruct]
            for name, sdir in runs:
                rd = out / kind / "runs" / name
                rd.mkdir(parents=True, exist_ok=True)
                secs = _run([sys.executable, "-m", "havefun.reconstruct", f"data.subject_dir={sdir}", f"out_dir={rd}", f"subject={kind}",
                             "preset=default", f"data.shots={a.shots}", "progress=false", "loss.normal=0", "loss.depth=0", "device=cpu"]
                            + ([f"optim.iterations={a.iterations}"] if a.iterations else []),
                            rd / "reconstruct.log")
                _run([sys.executable, "-m", "havefun.evaluate", f"run_dir={rd}", f"subject_dir={sdir}", f"out_dir={rd / 'eval'}", "device=cpu"],
                     rd / "evaluate.log")
                m = json.loads((rd / "eval" / "metrics.json").read_text())["metrics"]
                flat = {k: v["mean"] for k, v in m.items() if isinstance(v, dict) and "mean" in v}
                flat.update({f"unseen_{k}": v["mean"] for k, v in m.get("unseen", {}).items() if isinstance(v, dict) and "mean" in v})
                entry["reconstruct"][name] = {"metrics": flat, "seconds": round(secs, 1)}
                print(f"[photos-bench] {kind} reconstruct {name}: {json.dumps(entry['reconstruct'][name]['metrics'])[:300]}", file=sys.stderr)
        summary["kinds"][kind] = entry
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
