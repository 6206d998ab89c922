"""Reconstruct + evaluate val subjects with given overrides and print the quality figures (a script,
not a test): the experiment loop behind the "Quality changes, measured on val" tables of
docs/RESULTS.md.

    python benchmarks/quality.py --subjects /tmp/quality/subjects/hand_val_00{0,1,2} --shots 4 \
        --name band1 -- model.sdf_band_cells=1 [more Hydra overrides]
    python benchmarks/quality.py --subjects ... --name template -- method=template

Subjects are made once with the benchmark's generator and the default estimator noise, from the
val split (docs/DATA.md: every choice of a default is made on val, never on eval), e.g.
``python -m havefun.generate kind=hand split=val index=0 out_dir=/tmp/quality/subjects/hand_val_000
resolution=128 supersample=2 n_eval=24 texture_resolution=512 noise_level=1``.

Per subject: masked PSNR, PSNR, LPIPS, mask IoU, Chamfer distance to the true surface, the masked PSNR
over the views no training view covers (``unseen``), the extracted mesh's components, loose-face
share, boundary edges and genus, the surface share no training view sees, and the thread-CPU
seconds per iteration; then the mean over subjects. ``--jsonl FILE`` appends one JSON row per
subject (name, overrides, figures) so that tables can be built from several invocations.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cfg(subject: Path, out_dir: Path, kind: str, shots: int, overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from havefun.config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subject}", f"out_dir={out_dir}", f"subject={kind}",
                                                f"data.shots={shots}", "progress=false", *overrides])
    return OmegaConf.to_object(cfg)


def run_one(subject: Path, shots: int, overrides: list[str], work: Path) -> dict:
    import torch

    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate
    from havefun.reconstruct import reconstruct

    kind = json.loads((subject / "subject.json").read_text())["kind"]
    cfg = _cfg(subject, work / "run", kind, shots, overrides)
    c0, w0 = time.thread_time(), time.time()
    run = reconstruct(cfg)
    cpu, wall = time.thread_time() - c0, time.time() - w0
    m = evaluate(EvaluateConfig(run_dir=str(run), device="cpu"))
    meta = json.loads((run / "meta.json").read_text())
    mesh = meta["mesh"]

    def mean(d, k):
        v = (d.get(k) or {}).get("mean")
        return None if v is None else float(v)

    un = m.get("unseen") or {}
    return {
        "subject": subject.name, "shots": shots, "overrides": overrides,
        "psnr_masked": mean(m, "psnr_masked"), "psnr": mean(m, "psnr"), "lpips": mean(m, "lpips"), "ssim": mean(m, "ssim"),
        "mask_iou": mean(m, "mask_iou"), "unseen_psnr_masked": mean(un, "psnr_masked"), "unseen_lpips": mean(un, "lpips"),
        "chamfer_cm": m.get("chamfer_cm"), "normal_consistency": m.get("normal_consistency"),
        "components": mesh.get("components"), "loose_face_share": None if mesh.get("largest_component_face_share") is None
        else 1.0 - float(mesh["largest_component_face_share"]),
        "boundary_edges": mesh.get("boundary_edges"), "genus": mesh.get("genus"), "unseen_share": mesh.get("unseen_share"),
        "faces": mesh.get("faces"), "cpu_s_per_iter": cpu / max(1, int(meta["iterations"])), "wall_s": wall,
        "torch_threads": torch.get_num_threads(),
    }


COLS = [("psnr_masked", "mPSNR", "{:.2f}"), ("psnr", "PSNR", "{:.2f}"), ("lpips", "LPIPS", "{:.3f}"), ("mask_iou", "IoU", "{:.3f}"), ("chamfer_cm", "CD cm", "{:.2f}"),
        ("unseen_psnr_masked", "mPSNR-unseen", "{:.2f}"), ("components", "comp", "{:.1f}"), ("loose_face_share", "loose", "{:.3f}"),
        ("boundary_edges", "bnd", "{:.0f}"), ("genus", "genus", "{:.1f}"), ("unseen_share", "unseen", "{:.3f}"),
        ("cpu_s_per_iter", "cpu s/it", "{:.3f}")]


def _fmt(v, f):
    return "-" if v is None else f.format(v)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--subjects", nargs="+", required=True, type=Path)
    p.add_argument("--shots", type=int, default=4)
    p.add_argument("--name", default="")
    p.add_argument("--jsonl", type=Path, default=None, help="append one JSON row per subject")
    p.add_argument("--keep", type=Path, default=None, help="keep the run folders under this folder")
    p.add_argument("overrides", nargs="*", help="Hydra overrides of the reconstruction (after --)")
    a = p.parse_args(argv)
    rows = []
    print(f"# {a.name or 'run'}: shots={a.shots} overrides={a.overrides}", flush=True)
    print("subject".ljust(16) + "".join(h.rjust(max(7, len(h) + 1)) for _, h, _ in COLS), flush=True)
    for s in a.subjects:
        if a.keep is not None:
            work = a.keep / f"{a.name or 'run'}_{s.name}_{a.shots}"
            work.mkdir(parents=True, exist_ok=True)
            r = run_one(s, a.shots, a.overrides, work)
        else:
            with tempfile.TemporaryDirectory(prefix="quality_") as tmp:
                r = run_one(s, a.shots, a.overrides, Path(tmp))
        r["name"] = a.name
        rows.append(r)
        print(s.name.ljust(16) + "".join(_fmt(r[k], f).rjust(max(7, len(h) + 1)) for k, h, f in COLS), flush=True)
        if a.jsonl is not None:
            with open(a.jsonl, "a") as fh:
                fh.write(json.dumps(r) + "\n")
    if len(rows) > 1:
        line = "mean".ljust(16)
        for k, h, f in COLS:
            vals = [r[k] for r in rows if r[k] is not None]
            line += (_fmt(sum(vals) / len(vals), f) if vals else "-").rjust(max(7, len(h) + 1))
        print(line, flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
