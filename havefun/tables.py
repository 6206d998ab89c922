"""The paper's tables on our benchmarks, from the evaluation artifacts: a Hydra app.

``python -m havefun.tables table=comparison 'inputs=[a/metrics.json,b/metrics.json]' out_dir=results/tables``

Each table is written as Markdown and CSV, with the paper's rows and columns and the paper's own
figures alongside for reference (on FS-XHumans / FS-DART, which cannot be had here: ours are on
FS-Anny-Body / FS-Anny-Hand, see docs/DATA.md; runs on subjects of the licensed backends are rows
of their own, FS-SMPLX-Body / FS-MANO-Hand). Rows are grouped by what distinguishes the runs
(method, shots, variant) and averaged over subjects; the number of subjects is shown.

Tables: ``comparison`` (Table 2: HaveFun 2/4/8 shots vs the template and static baselines),
``ablation_sds`` (Table 1 top: λ_sds, 4-shot body), ``ablation_hand`` (Table 1 bottom: λ_sds and
λ_lap, 2-shot hand), ``ablation_normal_depth`` (supplement Table 5) and ``sds_8shot`` (supplement
Table 6).
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from omegaconf import MISSING

__all__ = ["TablesConfig", "PAPER", "make_table", "main"]

# The paper's figures: (PSNR, SSIM, LPIPS) keyed as our rows are.
PAPER = {
    "comparison": {
        ("body", "havefun", 2): (24.0, 0.955, 0.042),
        ("body", "havefun", 4): (25.6, 0.963, 0.035),
        ("body", "havefun", 8): (26.8, 0.967, 0.030),
        ("hand", "havefun", 2): (26.6, 0.967, 0.058),
        ("hand", "havefun", 4): (26.7, 0.968, 0.055),
        ("hand", "havefun", 8): (26.3, 0.967, 0.052),
        ("body", "selfrecon", 8): (19.9, 0.927, 0.065),
        ("hand", "selfrecon", 2): (20.8, 0.920, 0.096),
        ("hand", "selfrecon", 4): (21.3, 0.924, 0.090),
        ("hand", "selfrecon", 8): (21.7, 0.928, 0.087),
    },
    # variant names as the workflow writes them (rules/common.smk: variant_overrides)
    "ablation_sds": {  # 4-shot FS-XHumans
        "sds0": (24.54, 0.9522, 0.0379),
        "sds0.01": (25.64, 0.9627, 0.0347),
        "sds0.05": (25.10, 0.9562, 0.0373),
        "sds1": (24.56, 0.9413, 0.0403),
    },
    "ablation_hand": {  # 2-shot FS-DART
        "sds0_lap1": (25.62, 0.9532, 0.0627),
        "sds0.01_lap1": (26.22, 0.9635, 0.0559),
        "sds0.05_lap1": (26.61, 0.9673, 0.0577),
        "sds1_lap1": (26.01, 0.9656, 0.0736),
        "sds0.05_lap0": (26.13, 0.9648, 0.0725),
        "sds0.05_lap5": (25.69, 0.9633, 0.0602),
    },
    "ablation_normal_depth": {  # 4-shot FS-XHumans
        "normal_depth": (25.64, 0.9627, 0.0347),
        "normal": (25.08, 0.9601, 0.0352),
        "depth": (24.30, 0.9581, 0.0404),
        "none": (23.85, 0.9575, 0.0466),
    },
    "sds_8shot": {  # 8-shot FS-XHumans
        "sds0": (26.45, 0.9604, 0.0343),
        "sds0.01": (26.82, 0.9674, 0.0301),
        "sds1": (25.40, 0.9570, 0.0375),
    },
}
TITLES = {
    "comparison": "Comparison of few-shot reconstruction (paper Table 2)",
    "ablation_sds": "Effect of λ_sds, 4-shot body (paper Table 1, top)",
    "ablation_hand": "Effect of λ_sds and λ_lap, 2-shot hand (paper Table 1, bottom)",
    "ablation_normal_depth": "Effect of the normal and depth losses, 4-shot body (supplement Table 5)",
    "sds_8shot": "Effect of λ_sds, 8-shot body (supplement Table 6)",
}


@dataclass
class TablesConfig:
    table: str = MISSING  # one of PAPER's keys, "stage_costs" or "summary"
    inputs: list[str] = field(default_factory=list)  # metrics.json files
    out_dir: str = MISSING
    name: Optional[str] = None  # file stem (default: the table name)


def _mean(xs):
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return sum(xs) / len(xs) if xs else None


def _fmt(x, digits):
    return "n/a" if x is None else f"{x:.{digits}f}"


def _load(paths: list[str]) -> list[dict]:
    rows = []
    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise FileNotFoundError(f"tables: missing metrics file {path}")
        d = json.loads(path.read_text())
        meta, m = d.get("meta", {}), d.get("metrics", {})
        unseen = m.get("unseen") or {}
        unseen2 = m.get("unseen_by_2") or {}
        rows.append({
            "kind": meta.get("kind"),
            "model": meta.get("model") or f"anny-{meta.get('kind')}",
            "method": meta.get("method"),
            "shots": meta.get("shots"),
            "variant": meta.get("variant") or "",
            "subject": meta.get("subject"),
            "psnr": (m.get("psnr") or {}).get("mean"),
            "psnr_masked": (m.get("psnr_masked") or {}).get("mean"),
            "ssim": (m.get("ssim") or {}).get("mean"),
            "lpips": (m.get("lpips") or {}).get("mean"),
            "lpips_reason": (m.get("lpips") or {}).get("reason"),
            "unseen_psnr": (unseen.get("psnr") or {}).get("mean"),
            "unseen_psnr_masked": (unseen.get("psnr_masked") or {}).get("mean"),
            "unseen2_psnr": (unseen2.get("psnr") or {}).get("mean"),
            "unseen2_psnr_masked": (unseen2.get("psnr_masked") or {}).get("mean"),
        })
    return rows


# per table, run variants that stand for a paper row under another name (the paper's defaults)
ALIASES = {
    "ablation_normal_depth": {"base": "normal_depth"},
    "ablation_sds": {"base": "sds0"},
    "ablation_hand": {"base": "sds0_lap1", "sds0.01": "sds0.01_lap1", "sds0.05": "sds0.05_lap1", "sds1": "sds1_lap1"},
    "sds_8shot": {"base": "sds0"},
}


def _row_key(table: str, r: dict):
    if table == "comparison":
        family = str(r.get("model") or "anny").split("-")[0]
        # runs on the licensed backends (FS-SMPLX-Body, FS-MANO-Hand) are rows of their own
        return (r["kind"], r["method"], r["shots"]) if family == "anny" else (r["kind"], r["method"], r["shots"], family)
    return ALIASES.get(table, {}).get(r["variant"], r["variant"])


def _row_label(table: str, key) -> str:
    if table == "comparison":
        kind, method, shots = key[:3]
        family = {"anny": "Anny", "smplx": "SMPLX", "mano": "MANO"}.get(key[3] if len(key) > 3 else "anny", str(key[3:]))
        return f"FS-{family}-{'Body' if kind == 'body' else 'Hand'} | {method} | {shots}"
    return str(key)


def make_table(table: str, inputs: list[str]) -> tuple[str, list[dict]]:
    """(Markdown, CSV rows) of ``table`` from the metrics files ``inputs``."""
    if table not in PAPER:
        raise ValueError(f"tables: unknown table {table!r}; choose from {sorted(PAPER)}")
    runs = _load(inputs)
    groups: dict = defaultdict(list)
    for r in runs:
        groups[_row_key(table, r)].append(r)
    paper = PAPER[table]
    if table == "comparison":
        methods = ["havefun", "template", "static"]
        order = sorted(groups, key=lambda k: (str(k[0]), str(k[3:]), methods.index(k[1]) if k[1] in methods else 9, k[2]))
    else:  # the paper's row order, then any others
        known = list(paper)
        order = sorted(groups, key=lambda k: (known.index(k) if k in known else len(known), str(k)))
    head = "dataset | method | shots" if table == "comparison" else "setting"
    md = [f"### {TITLES[table]}", "",
          f"| {head} | subjects | PSNR ↑ | PSNR masked ↑ | SSIM ↑ | LPIPS ↓ | PSNR unseen ↑ | PSNR / masked, unseen by 2 shots ↑ | paper PSNR / SSIM / LPIPS |",
          "|" + "---|" * (len(head.split("|")) + 8)]
    csv_rows = []
    for k in order:
        rs = groups[k]
        vals = {m: _mean([r.get(m) for r in rs]) for m in ("psnr", "psnr_masked", "ssim", "lpips", "unseen_psnr", "unseen2_psnr", "unseen2_psnr_masked")}
        ref = paper.get(k)
        ref_s = "—" if ref is None else f"{ref[0]:.2f} / {ref[1]:.4f} / {ref[2]:.4f}"
        md.append(f"| {_row_label(table, k)} | {len(rs)} | {_fmt(vals['psnr'], 2)} | {_fmt(vals['psnr_masked'], 2)} | "
                  f"{_fmt(vals['ssim'], 4)} | {_fmt(vals['lpips'], 4)} | {_fmt(vals['unseen_psnr'], 2)} | "
                  f"{_fmt(vals['unseen2_psnr'], 2)} / {_fmt(vals['unseen2_psnr_masked'], 2)} | {ref_s} |")
        row = {"row": _row_label(table, k), "subjects": len(rs), **vals,
               "paper_psnr": ref[0] if ref else None, "paper_ssim": ref[1] if ref else None, "paper_lpips": ref[2] if ref else None}
        csv_rows.append(row)
    # reference rows the paper has and we do not (e.g. SelfRecon, TeCH): listed for completeness
    missing = [k for k in paper if k not in groups]
    if missing:
        md += ["", "Paper rows without a counterpart here: " + "; ".join(
            f"{_row_label(table, k)} = {paper[k][0]:.2f} / {paper[k][1]:.4f} / {paper[k][2]:.4f}" for k in missing) + "."]
    reasons = {r["lpips_reason"] for r in runs if r["lpips"] is None and r["lpips_reason"]}
    if reasons:
        md += ["", "LPIPS n/a: " + "; ".join(sorted(reasons)) + "."]
    md += ["", "Ours: FS-Anny benchmarks (docs/DATA.md), means over subjects of the means over the evaluation views; "
           "'unseen': the evaluation views more than 30° in azimuth from every training view of the run; 'unseen by 2 shots': "
           "one fixed set for every run of a subject, the views more than 30° from both of the first two training views "
           "(a run with N shots trains on the first N images), so 2-, 4- and 8-shot runs are compared on the same views. "
           "Paper: FS-XHumans / FS-DART."]
    return "\n".join(md) + "\n", csv_rows


def stage_costs(inputs: list[str]) -> tuple[str, list[dict]]:
    """Per-stage wall time and peak memory from Snakemake's ``benchmark:`` TSV files (``inputs``:
    files or folders searched recursively)."""
    files: list[Path] = []
    for p in inputs:
        p = Path(p)
        files += sorted(p.rglob("*.tsv")) if p.is_dir() else [p]
    per_rule: dict = defaultdict(list)
    for f in files:
        lines = [l for l in f.read_text().splitlines() if l.strip()]
        if len(lines) < 2:
            continue
        head, vals = lines[0].split("\t"), lines[1].split("\t")
        rec = dict(zip(head, vals))
        # results/timing/<rule>/...: the folder right below "timing"
        parts = f.parts
        rule = parts[parts.index("timing") + 1] if "timing" in parts else f.parent.name
        def num(k):
            try:
                return float(rec.get(k, "nan"))
            except ValueError:
                return float("nan")
        per_rule[rule].append((num("s"), num("max_rss")))
    md = ["### Stage costs (Snakemake benchmark: directives)", "", "| stage | jobs | total s | mean s | max s | peak RSS MiB |", "|---|---|---|---|---|---|"]
    rows = []
    for rule in sorted(per_rule):
        ts = [t for t, _ in per_rule[rule]]
        rss = [r for _, r in per_rule[rule] if not math.isnan(r)]
        row = {"stage": rule, "jobs": len(ts), "total_s": sum(ts), "mean_s": sum(ts) / len(ts), "max_s": max(ts), "peak_rss_mib": max(rss) if rss else None}
        rows.append(row)
        md.append(f"| {rule} | {row['jobs']} | {row['total_s']:.1f} | {row['mean_s']:.1f} | {row['max_s']:.1f} | {_fmt(row['peak_rss_mib'], 0)} |")
    return "\n".join(md) + "\n", rows


def summary(inputs: list[str]) -> str:
    """docs/RESULTS.md-style page: the given Markdown tables under a header naming the commit,
    the machine and the date (what the pipeline ran on)."""
    import os
    import platform
    import subprocess
    import time

    import torch

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parents[1]).stdout.strip() or "unknown"
    except OSError:
        commit = "unknown"
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    parts = ["# Results", "", f"Produced by the pipeline (`snakemake`) at commit `{commit}` on {cpu} ({os.cpu_count()} cores, {gpu}), "
             f"torch {torch.__version__}, {time.strftime('%Y-%m-%d')}.", ""]
    for p in inputs:
        parts += [Path(p).read_text().rstrip(), ""]
    return "\n".join(parts)


def write_table(cfg: TablesConfig) -> tuple[Path, Path]:
    from havefun.io import atomic_path

    if cfg.table == "summary":
        out = Path(cfg.out_dir)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / f"{cfg.name or 'RESULTS'}.md") as tmp:
            tmp.write_text(summary(list(cfg.inputs)))
        return out / f"{cfg.name or 'RESULTS'}.md", out / f"{cfg.name or 'RESULTS'}.md"
    if cfg.table == "stage_costs":
        md, rows = stage_costs(list(cfg.inputs))
    else:
        md, rows = make_table(cfg.table, list(cfg.inputs))
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = cfg.name or cfg.table
    with atomic_path(out / f"{stem}.md") as tmp:
        tmp.write_text(md)
    buf = io.StringIO()
    keys = list(rows[0]) if rows else ["row"]
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    with atomic_path(out / f"{stem}.csv") as tmp:
        tmp.write_text(buf.getvalue())
    return out / f"{stem}.md", out / f"{stem}.csv"


def _register():
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="tables_schema", node=TablesConfig)


_register()


def main() -> None:
    from havefun.io.signals import exit_on_sigterm

    exit_on_sigterm()  # a scheduler's SIGTERM (scancel, time limit) still cleans up temporaries
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path="../configs", config_name="tables")
    def _app(cfg) -> None:
        try:
            md, _ = write_table(OmegaConf.to_object(cfg))
        except (FileNotFoundError, ValueError) as e:
            print(f"tables: error: {e}", file=sys.stderr)
            raise SystemExit(1) from None
        print(md)

    _app()


if __name__ == "__main__":
    main()
