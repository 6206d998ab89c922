"""The paper's tables on our benchmarks, from the evaluation artifacts: a Hydra app.

``python -m havefun.tables table=comparison 'inputs=[a/metrics.json,b/metrics.json]' out_dir=results/tables``

Each table is written as Markdown and CSV, with the paper's rows and columns and the paper's own
figures alongside for reference (on FS-XHumans / FS-DART, which cannot be had here: ours are on
FS-Anny-Body / FS-Anny-Hand, see docs/DATA.md; runs on subjects of the licensed backends are rows
of their own, FS-SMPLX-Body / FS-MANO-Hand). Rows are grouped by what distinguishes the runs
(method, shots, variant); every cell is the mean ± sample standard deviation over subjects, with
the subject count. Beside each table: ``<table>.subjects.csv`` (one line per subject and row) and
``<table>.pairs.csv``: each method-vs-baseline pair (and each ablation row against its reference
row) as the mean paired difference over subjects with its 95 % t-interval and a wins/losses count.
Image metrics, and the geometry metrics (Chamfer, normal consistency, F-score) and LPIPS when
the metrics files carry them.

Tables: ``comparison`` (Table 2: HaveFun 2/4/8 shots vs the template and static baselines),
``ablation_sds`` (Table 1 top: λ_sds, 4-shot body), ``ablation_hand`` (Table 1 bottom: λ_sds and
λ_lap, 2-shot hand), ``ablation_normal_depth`` (supplement Table 5), ``sds_8shot`` (supplement
Table 6), ``ablation_inputs`` (simulated estimator inputs against oracle inputs) and ``seeds``
(the spread over optim.seed of one subject). ``summary`` writes the results page, whose reading is
generated from the paired differences: what loses is listed as plainly as what wins.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from havefun.app import hydra_app
from havefun.config import TablesConfig, register_configs
from havefun.io import atomic_path
from havefun.variants import ABLATIONS, parse_variant

__all__ = ["TablesConfig", "PAPER", "TABLES", "METRICS", "make_table", "make_tables", "paired", "t975", "reading", "main"]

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
    # the rows' labels of havefun.variants.ABLATIONS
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
    "ablation_normal_depth": "Effect of the normal and depth losses, body (supplement Table 5)",
    "sds_8shot": "Effect of λ_sds, 8-shot body (supplement Table 6)",
    "ablation_inputs": "Effect of the estimator inputs: simulated estimates (the default) against oracle (noise-free) inputs",
    "seeds": "Seed spread: the same subject and inputs, one run per optim.seed",
}


#: the tables make_table knows: the comparison, the ablations of havefun.variants.ABLATIONS, the seeds
#: (the keys of rules/common.smk's TABLE_RUNS)
TABLES = ["comparison", *ABLATIONS, "seeds"]


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    digits: int
    higher_better: bool
    paths: tuple  # where a metrics.json holds it: tuples of keys into "metrics"; a dict found there gives its "mean"
    optional: bool = False  # a column only when some run has it (geometry beyond Chamfer, LPIPS-VGG); else always, n/a when missing
    paired: bool = False  # in the Markdown paired-difference table (the CSV has every metric)


METRICS = [
    Metric("psnr", "PSNR ↑", 2, True, (("psnr",),), paired=True),
    Metric("psnr_masked", "PSNR masked ↑", 2, True, (("psnr_masked",),), paired=True),
    Metric("ssim", "SSIM ↑", 4, True, (("ssim",),)),
    Metric("lpips", "LPIPS ↓", 4, False, (("lpips",), ("lpips_alex",)), paired=True),
    Metric("lpips_vgg", "LPIPS-VGG ↓", 4, False, (("lpips_vgg",),), optional=True),
    Metric("unseen_psnr", "PSNR unseen ↑", 2, True, (("unseen", "psnr"),)),
    Metric("unseen2_psnr", "PSNR unseen by 2 ↑", 2, True, (("unseen_by_2", "psnr"),)),
    Metric("unseen2_psnr_masked", "masked, unseen by 2 ↑", 2, True, (("unseen_by_2", "psnr_masked"),)),
    Metric("mask_iou", "mask IoU ↑", 3, True, (("mask_iou",),), optional=True),
    Metric("chamfer_cm", "Chamfer cm ↓", 2, False, (("chamfer_cm",), ("geometry", "chamfer_cm"), ("geometry", "chamfer")), paired=True),
    Metric("normal_consistency", "normal cons. ↑", 3, True, (("normal_consistency",), ("geometry", "normal_consistency")), optional=True),
    Metric("fscore_1cm", "F@1cm ↑", 3, True, (("fscore_1cm",), ("geometry", "fscore_1cm")), optional=True, paired=True),
    Metric("fscore_2cm", "F@2cm ↑", 3, True, (("fscore_2cm",), ("geometry", "fscore_2cm")), optional=True),
]
METRIC = {m.key: m for m in METRICS}

# the t quantile t_{0.975, df} for df = 1..30 (two-sided 95 % intervals); beyond, a Cornish-Fisher series
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    """The 97.5 % quantile of Student's t with ``df`` degrees of freedom (``df >= 1``)."""
    if df < 1:
        raise ValueError(f"t975(): df must be >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)


def _finite(xs):
    return [float(x) for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]


def _mean(xs):
    xs = _finite(xs)
    return sum(xs) / len(xs) if xs else None


def _sd(xs):
    """Sample standard deviation (n - 1); None below two values."""
    xs = _finite(xs)
    if len(xs) < 2:
        return None
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _fmt(x, digits):
    return "n/a" if x is None else f"{x:.{digits}f}"


def _fmt_ms(xs, digits):
    """``mean ± sd`` of the finite values (the mean alone for one value, n/a for none)."""
    m, sd = _mean(xs), _sd(xs)
    if m is None:
        return "n/a"
    return f"{m:.{digits}f}" if sd is None else f"{m:.{digits}f} ± {sd:.{digits}f}"


def paired(a: list, b: list) -> dict:
    """Paired comparison of A against B over the subjects both have (``a[i]``, ``b[i]`` the same
    subject; None where missing): n, the mean difference A − B, its 95 % t-interval (None for n < 2)."""
    d = [x - y for x, y in zip(a, b) if x is not None and y is not None and math.isfinite(x) and math.isfinite(y)]
    n = len(d)
    if n == 0:
        return {"n": 0, "mean_diff": None, "ci_lo": None, "ci_hi": None}
    m = sum(d) / n
    if n < 2:
        return {"n": n, "mean_diff": m, "ci_lo": None, "ci_hi": None}
    sd = math.sqrt(sum((x - m) ** 2 for x in d) / (n - 1))
    h = t975(n - 1) * sd / math.sqrt(n)
    return {"n": n, "mean_diff": m, "ci_lo": m - h, "ci_hi": m + h}


def _get(m: dict, path: tuple):
    v = m
    for k in path:
        if not isinstance(v, dict) or k not in v:
            return None
        v = v[k]
    if isinstance(v, dict):
        v = v.get("mean")
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _seed_of(variant: str) -> int:
    return parse_variant(variant, strict=False).seed


def _load(paths: list[str]) -> list[dict]:
    rows = []
    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise FileNotFoundError(f"tables: missing metrics file {path}")
        d = json.loads(path.read_text())
        meta, m = d.get("meta", {}), d.get("metrics", {})
        subject = meta.get("subject")
        row = {
            "kind": meta.get("kind"),
            "model": meta.get("model") or f"anny-{meta.get('kind')}",
            "method": meta.get("method"),
            "shots": meta.get("shots"),
            "variant": meta.get("variant") or "",
            "subject": Path(str(subject)).name if subject else path.parent.name,
            "lpips_reason": (m.get("lpips") or {}).get("reason") if isinstance(m.get("lpips"), dict) else None,
        }
        row["seed"] = _seed_of(row["variant"])
        for met in METRICS:
            row[met.key] = next((v for v in (_get(m, q) for q in met.paths) if v is not None), None)
        rows.append(row)
    return rows


# per ablation table (havefun.variants.ABLATIONS), the run variants that stand for a row under
# another name (the paper's defaults: "base" is the paper's "sds0"), and the row every other row is
# compared with (paired over subjects); ablation_inputs' rows are per kind (INPUT_ROWS)
ALIASES = {t: {r.variant.name: r.label for r in a.rows if r.variant.name != r.label} for t, a in ABLATIONS.items() if t != "ablation_inputs"}
REFERENCE = {t: a.reference.label for t, a in ABLATIONS.items() if t != "ablation_inputs"}
INPUT_ROWS = {r.variant.name: r.label for r in ABLATIONS["ablation_inputs"].rows}


def _family(r: dict) -> str:
    return str(r.get("model") or "anny").split("-")[0]


def _row_key(table: str, r: dict):
    if table == "comparison":
        # runs on the licensed backends (FS-SMPLX-Body, FS-MANO-Hand) are rows of their own
        return (r["kind"], r["method"], r["shots"]) if _family(r) == "anny" else (r["kind"], r["method"], r["shots"], _family(r))
    if table == "ablation_inputs":
        return (r["kind"], INPUT_ROWS.get(r["variant"], r["variant"]))
    if table == "seeds":
        return (r["kind"], r["shots"], r["subject"])
    return ALIASES.get(table, {}).get(r["variant"], r["variant"])


def _dataset(kind, family="anny") -> str:
    fam = {"anny": "Anny", "smplx": "SMPLX", "mano": "MANO"}.get(family, str(family))
    return f"FS-{fam}-{'Body' if kind == 'body' else 'Hand'}"


def _row_label(table: str, key) -> str:
    if table == "comparison":
        kind, method, shots = key[:3]
        return f"{_dataset(kind, key[3] if len(key) > 3 else 'anny')} | {method} | {shots}"
    if table == "ablation_inputs":
        return f"{_dataset(key[0])} | {key[1]}"
    if table == "seeds":
        return f"{_dataset(key[0])} | {key[1]} | {key[2]}"
    return str(key)


def _short_label(table: str, key) -> str:
    """A row's name inside a paired-difference line (no '|': the dataset is a column of its own)."""
    if table == "comparison":
        return f"{key[1]} {key[2]}-shot"
    if table == "ablation_inputs":
        return str(key[1])
    return str(key)


def _pair_dataset(table: str, key, kind) -> str:
    if table == "comparison" and len(key) > 3:
        return _dataset(kind, key[3])
    return _dataset(kind)


def _pairs(table: str, groups: dict) -> list:
    """(label A, label B, key A, key B, kind, shots): the method-vs-baseline pairs of a table."""
    out = []
    if table == "comparison":
        for k in groups:
            kind, method, shots, *fam = k
            if method != "havefun":
                continue
            for b in ("template", "static"):
                kb = (kind, b, shots, *fam)
                if kb in groups:
                    out.append((f"havefun − {b}", k, kb, kind, shots))
            for lo in (2, 4):  # more shots: 4 vs 2, 8 vs 4
                hi = {2: 4, 4: 8}[lo]
                if shots == hi and (kind, method, lo, *fam) in groups:
                    out.append((f"havefun {hi} − {lo} shots", k, (kind, method, lo, *fam), kind, shots))
    elif table == "ablation_inputs":
        for k in groups:
            if k[1] == INPUT_ROWS["oracle"] and (k[0], INPUT_ROWS["base"]) in groups:
                out.append(("oracle − estimated inputs", k, (k[0], INPUT_ROWS["base"]), k[0], groups[k][0]["shots"]))
    elif table in REFERENCE:
        ref = REFERENCE[table]
        if ref in groups:
            for k in groups:
                if k != ref:
                    r0 = groups[k][0]
                    out.append((f"{k} − {ref}", k, ref, r0["kind"], r0["shots"]))
    return out


def _verdict(metric: Metric, p: dict) -> str:
    if p["n"] == 0:
        return "no common subjects"
    if p["ci_lo"] is None:
        return "1 subject: no interval"
    better = (p["ci_lo"] > 0) if metric.higher_better else (p["ci_hi"] < 0)
    worse = (p["ci_hi"] < 0) if metric.higher_better else (p["ci_lo"] > 0)
    return "**A better**" if better else ("**A worse**" if worse else "no clear difference")


def make_table(table: str, inputs: list[str]) -> tuple[str, list[dict]]:
    """(Markdown, CSV rows) of ``table`` from the metrics files ``inputs``."""
    md, rows, _, _ = make_tables(table, inputs)
    return md, rows


def make_tables(table: str, inputs: list[str]) -> tuple[str, list[dict], list[dict], list[dict]]:
    """(Markdown, rows: mean and sd over subjects, per-subject rows, paired differences) of ``table``."""
    if table not in TABLES:
        raise ValueError(f"tables: unknown table {table!r}; choose from {sorted(TABLES)}")
    runs = _load(inputs)
    groups: dict = defaultdict(list)
    for r in runs:
        groups[_row_key(table, r)].append(r)
    paper = PAPER.get(table, {})
    if table == "comparison":
        methods = ["havefun", "template", "static"]
        order = sorted(groups, key=lambda k: (str(k[0]), str(k[3:]), methods.index(k[1]) if k[1] in methods else 9, k[2]))
    elif table in ("ablation_inputs", "seeds"):
        order = sorted(groups, key=lambda k: tuple(str(x) for x in k))
    else:  # the paper's row order, then any others
        known = list(paper)
        order = sorted(groups, key=lambda k: (known.index(k) if k in known else len(known), str(k)))
    shown = [m for m in METRICS if not m.optional or any(r.get(m.key) is not None for r in runs)]
    splits = sorted({str(r["subject"]).split("_")[1] for r in runs if str(r["subject"]).count("_") >= 2})
    head = {"comparison": "dataset | method | shots", "ablation_inputs": "dataset | inputs", "seeds": "dataset | shots | subject"}.get(table, "setting")
    count = "seeds" if table == "seeds" else "subjects"
    has_paper = bool(paper)
    cols = [head, count, *[m.label for m in shown]] + (["paper PSNR / SSIM / LPIPS"] if has_paper else [])
    ncols = len(head.split("|")) + 1 + len(shown) + (1 if has_paper else 0)
    split_s = f" — {'/'.join(splits)} split" if splits else ""
    if table not in ("comparison", "seeds"):  # one shot count per ablation table: say which
        shots = sorted({int(r["shots"]) for r in runs if r.get("shots") is not None})
        split_s += f", {'/'.join(map(str, shots))} shots" if shots else ""
    md = [f"### {TITLES[table]}{split_s}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * ncols]
    csv_rows, subject_rows = [], []
    for k in order:
        rs = sorted(groups[k], key=lambda r: (str(r["subject"]), r["seed"]))
        label = _row_label(table, k)
        ref = paper.get(k)
        cells = [label, str(len(rs))] + [_fmt_ms([r.get(m.key) for r in rs], m.digits) for m in shown]
        if has_paper:
            cells.append("—" if ref is None else f"{ref[0]:.2f} / {ref[1]:.4f} / {ref[2]:.4f}")
        md.append("| " + " | ".join(cells) + " |")
        row = {"row": label, count: len(rs)}
        for m in METRICS:
            vals = [r.get(m.key) for r in rs]
            row[m.key] = _mean(vals)
            row[f"{m.key}_sd"] = _sd(vals)
        if table == "seeds":
            ps = _finite([r.get("psnr") for r in rs])
            row["psnr_range"] = (max(ps) - min(ps)) if ps else None
        row.update({"paper_psnr": ref[0] if ref else None, "paper_ssim": ref[1] if ref else None, "paper_lpips": ref[2] if ref else None})
        csv_rows.append(row)
        for r in rs:
            subject_rows.append({"row": label, "subject": r["subject"], "seed": r["seed"], "method": r["method"], "shots": r["shots"],
                                 "variant": r["variant"], **{m.key: r.get(m.key) for m in METRICS}})
    # paired differences over subjects (A − B, per metric), wins/losses of A
    pair_rows = []
    for name, ka, kb, kind, shots in _pairs(table, groups):
        a = {(r["subject"], r["seed"]): r for r in groups[ka]}
        b = {(r["subject"], r["seed"]): r for r in groups[kb]}
        common = sorted(set(a) & set(b))
        for m in METRICS:
            va, vb = [a[s].get(m.key) for s in common], [b[s].get(m.key) for s in common]
            if not any(x is not None for x in va) or not any(x is not None for x in vb):
                continue
            p = paired(va, vb)
            both = [(x, y) for x, y in zip(va, vb) if x is not None and y is not None]
            wins = sum((x > y) if m.higher_better else (x < y) for x, y in both)
            losses = sum((x < y) if m.higher_better else (x > y) for x, y in both)
            pair_rows.append({"table": table, "pair": name, "dataset": _pair_dataset(table, ka, kind), "a": _short_label(table, ka),
                              "b": _short_label(table, kb), "kind": kind, "shots": shots,
                              "metric": m.key, **p, "wins": wins, "losses": losses, "ties": len(both) - wins - losses,
                              "verdict": _verdict(m, p).replace("*", "")})
    if pair_rows:
        md += ["", "Paired differences A − B over the subjects both rows have (mean, 95 % t-interval over subjects; "
               "wins / losses: subjects where A is better / worse by the metric's direction):", "",
               "| dataset | A | B | metric | n | mean A − B [95 % CI] | A wins / losses | reading |", "|---|---|---|---|---|---|---|---|"]
        for pr in pair_rows:
            m = METRIC[pr["metric"]]
            if not m.paired:
                continue
            ci = "" if pr["ci_lo"] is None else f" [{pr['ci_lo']:+.{m.digits}f}, {pr['ci_hi']:+.{m.digits}f}]"
            md.append(f"| {pr['dataset']} | {pr['a']} | {pr['b']} | {m.label.rstrip(' ↑↓')} | {pr['n']} | {pr['mean_diff']:+.{m.digits}f}{ci} | "
                      f"{pr['wins']} / {pr['losses']} | {_verdict(m, pr)} |")
    # reference rows the paper has and we do not (e.g. SelfRecon, TeCH): listed for completeness
    missing = [k for k in paper if k not in groups]
    if missing:
        md += ["", "Paper rows without a counterpart here: " + "; ".join(
            f"{_row_label(table, k)} = {paper[k][0]:.2f} / {paper[k][1]:.4f} / {paper[k][2]:.4f}" for k in missing) + "."]
    reasons = {r["lpips_reason"] for r in runs if r["lpips"] is None and r["lpips_reason"]}
    if reasons:
        md += ["", "LPIPS n/a: " + "; ".join(sorted(reasons)) + "."]
    if table == "seeds":
        md += ["", "Each row: one subject and its inputs, reconstructed once per seed (`optim.seed`: network initialisation, "
               "sampling); mean ± sd over the seeds. The sd is the run-to-run noise of one subject's figure; differences "
               "between settings smaller than about twice it cannot be told from noise on one subject."]
    md += ["", "Ours: FS-Anny benchmarks (docs/DATA.md), mean ± sample standard deviation over subjects of the means over "
           "the evaluation views (n = the subject count; one value: no sd); per-subject values in the .subjects.csv beside "
           "this table, every paired difference in the .pairs.csv. 'unseen': the evaluation views more than 30° in azimuth "
           "from every training view of the run; 'unseen by 2': one fixed set for every run of a subject, the views more "
           "than 30° from both of the first two training views, so 2-, 4- and 8-shot runs are compared on the same views."
           + (" Paper: FS-XHumans / FS-DART." if has_paper else "")]
    return "\n".join(md) + "\n", csv_rows, subject_rows, pair_rows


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
        per_rule[rule].append((num("s"), num("max_rss"), num("cpu_time")))
    md = ["### Stage costs (Snakemake benchmark: directives)", "",
          "| stage | jobs | total s | mean s | max s | CPU s | peak RSS MiB |", "|---|---|---|---|---|---|---|"]
    rows = []
    for rule in sorted(per_rule):
        ts = [t for t, _, _ in per_rule[rule]]
        rss = [r for _, r, _ in per_rule[rule] if not math.isnan(r)]
        cpu = [c for _, _, c in per_rule[rule] if not math.isnan(c)]
        row = {"stage": rule, "jobs": len(ts), "total_s": sum(ts), "mean_s": sum(ts) / len(ts), "max_s": max(ts),
               "cpu_s": sum(cpu) if cpu else None, "peak_rss_mib": max(rss) if rss else None}
        rows.append(row)
        md.append(f"| {rule} | {row['jobs']} | {row['total_s']:.1f} | {row['mean_s']:.1f} | {row['max_s']:.1f} | "
                  f"{_fmt(row['cpu_s'], 1)} | {_fmt(row['peak_rss_mib'], 0)} |")
    if rows:
        md += ["", f"All jobs with a benchmark record: {sum(r['total_s'] for r in rows):.0f} s of job wall time, "
               f"{sum(r['cpu_s'] or 0 for r in rows):.0f} s of CPU time. Wall times on a shared machine include waiting for "
               "the CPU; the CPU time does not."]
    return "\n".join(md) + "\n", rows


READING_METRICS = ("psnr", "psnr_masked", "lpips", "chamfer_cm")
_UNITS = {"psnr": " dB", "psnr_masked": " dB", "chamfer_cm": " cm"}


def _num(x):
    if x in (None, ""):
        return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return x


def _reading_name(m: Metric) -> str:
    """A metric's name in a sentence: its label less the arrow, and less a unit the value carries."""
    name = m.label.rstrip(" ↑↓")
    unit = _UNITS.get(m.key, "").strip()
    return name[: -len(unit) - 1] if unit and name.endswith(" " + unit) else name


def seed_spread(seed_rows: list[dict]) -> dict:
    """Per dataset (``FS-Anny-Body`` ...) and metric, the seed standard deviation of the seed table
    (rows of ``seeds.csv``: one per subject and shots; the mean over rows when there are several)."""
    out: dict = defaultdict(dict)
    for r in seed_rows:
        dataset = str(r.get("row", "")).split(" | ")[0]
        for m in METRICS:
            sd = _num(r.get(f"{m.key}_sd"))
            if isinstance(sd, float):
                out[dataset].setdefault(m.key, []).append(sd)
    return {d: {k: sum(v) / len(v) for k, v in ms.items()} for d, ms in out.items()}


def reading(pair_rows: list[dict], seeds: Optional[dict] = None, metrics=READING_METRICS) -> list[str]:
    """Plain sentences from paired differences (rows of a .pairs.csv): what loses first, then what
    wins, then what cannot be told apart. With ``seeds`` (:func:`seed_spread`), a one-subject
    difference within twice the seed standard deviation of its dataset is said to be within the
    seed noise; any other one-subject difference is still said to be one subject."""
    loses, wins, unclear = [], [], []
    for pr in pair_rows:
        m = METRIC.get(pr["metric"])
        if m is None or m.key not in metrics or pr.get("mean_diff") in (None, ""):
            continue
        n, d = int(_num(pr["n"])), _num(pr["mean_diff"])
        lo, hi = _num(pr.get("ci_lo")), _num(pr.get("ci_hi"))
        unit = _UNITS.get(m.key, "")
        ci = f" [95 % CI {lo:+.{m.digits}f}, {hi:+.{m.digits}f}]" if lo is not None else ""
        name = _reading_name(m)
        text = (f"{pr['dataset']}, {pr['a']} against {pr['b']}: {name} {d:+.{m.digits}f}{unit}{ci}, better on {int(_num(pr['wins']))} "
                f"and worse on {int(_num(pr['losses']))} of {n} subject{'s' if n != 1 else ''}")
        good = d > 0 if m.higher_better else d < 0
        sd = (seeds or {}).get(pr["dataset"], {}).get(m.key)
        if lo is None:
            if sd is not None and abs(d) <= 2 * sd:
                unclear.append(text + f" (one subject, within twice the seed sd of {sd:.{m.digits}f}{unit}).")
            else:
                (loses if not good else wins).append(text + " (one subject: no interval, not a conclusion).")
        elif (lo > 0 if m.higher_better else hi < 0):
            wins.append(text + ".")
        elif (hi < 0 if m.higher_better else lo > 0):
            loses.append(text + ".")
        else:
            unclear.append(text + " (the interval includes 0).")
    out = [f"- **Loses**: {t}" for t in loses] + [f"- **Wins**: {t}" for t in wins] + [f"- **No clear difference**: {t}" for t in unclear]
    return out


def seed_sentences(seeds: dict, seed_rows: list[dict]) -> list[str]:
    """The run-to-run noise, from the seed table: per dataset the seed sd of PSNR (and of LPIPS and
    Chamfer when measured), with the subject and shots it was measured on."""
    out = []
    for dataset, ms in sorted(seeds.items()):
        rows = [r for r in seed_rows if str(r.get("row", "")).startswith(dataset + " |")]
        where = "; ".join(f"{subj}, {shots}-shot" for _, shots, subj in (str(r["row"]).split(" | ") for r in rows))
        n = max((int(_num(r.get("seeds")) or 0) for r in rows), default=0)
        parts = [f"{_reading_name(METRIC[k])} {v:.{METRIC[k].digits}f}{_UNITS.get(k, '')}"
                 for k, v in ms.items() if k in READING_METRICS]
        if parts:
            out.append(f"- **Seed noise**, {dataset} ({where}, {n} seeds): standard deviation over seeds "
                       + ", ".join(parts) + "; a one-subject difference smaller than about twice that is noise.")
    return out


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _machine() -> str:
    import os
    import platform
    import subprocess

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
    return f"commit `{commit}` on {cpu} ({os.cpu_count()} cores, {gpu}), torch {torch.__version__}"


def _reading_section(inputs: list[str]) -> list[str]:
    pairs, seed_rows = [], []
    for p in inputs:
        q = Path(p).with_suffix(".pairs.csv")
        if q.is_file():
            pairs += _read_csv(q)
        if Path(p).stem == "seeds" and Path(p).with_suffix(".csv").is_file():
            seed_rows = _read_csv(Path(p).with_suffix(".csv"))
    seeds = seed_spread(seed_rows)
    lines = seed_sentences(seeds, seed_rows) + reading(pairs, seeds)
    if not lines:
        return []
    return ["## Reading: what loses and what wins", "",
            "Generated from the tables below: the paired differences (A − B per subject, mean and 95 % t-interval "
            "over subjects) and the seed table's spread. A row that loses is listed first, as plainly as one that wins.",
            "", *lines, ""]


def summary(inputs: list[str]) -> str:
    """docs/RESULTS.md-style page: the given Markdown tables under a header naming the commit,
    the machine and the date (what the pipeline ran on), and a reading generated from every
    table's paired differences (the ``.pairs.csv`` beside each table) and the seed table: the seed
    noise, then what loses, then what wins."""
    import time

    parts = ["# Results", "", f"Produced by the pipeline (`snakemake`) at {_machine()}, {time.strftime('%Y-%m-%d')}.", ""]
    parts += _reading_section(inputs)
    for p in inputs:
        parts += [Path(p).read_text().rstrip(), ""]
    return "\n".join(parts)


# --------------------------------------------------------------------------- publishing
# README.md and docs/RESULTS.md carry generated blocks between these markers; ``table=publish``
# rewrites them from a run's results/ (and copies its tables into docs/results/), and
# tests/test_tables.py checks that the committed blocks are what the committed tables give.
BEGIN, END = "<!-- BEGIN generated by `python -m havefun.tables table=publish`: do not edit -->", "<!-- END generated -->"
README_METRICS = ("psnr", "lpips", "chamfer_cm")


def _comparison_lines(rows: list[dict]) -> list[str]:
    cols = [m for m in (METRIC[k] for k in ("psnr", "psnr_masked", "lpips", "chamfer_cm", "fscore_1cm"))]
    md = ["| dataset | method | shots | subjects | " + " | ".join(m.label for m in cols) + " |", "|" + "---|" * (4 + len(cols))]
    for r in rows:
        cells = []
        for m in cols:
            v, sd = _num(r.get(m.key)), _num(r.get(f"{m.key}_sd"))
            cells.append("n/a" if not isinstance(v, float) else (f"{v:.{m.digits}f}" + (f" ± {sd:.{m.digits}f}" if isinstance(sd, float) else "")))
        md.append(f"| {r['row']} | {r.get('subjects', '')} | " + " | ".join(cells) + " |")
    return md


def readme_block(tables: str) -> str:
    """The README's results: the comparison (mean ± sd over subjects), the seed noise and the reading
    of the comparison and the inputs ablation (PSNR, LPIPS, Chamfer), from the tables in ``tables``
    (a run's results/tables/ or docs/results/)."""
    t = Path(tables)
    out = []
    info = t / "run.txt"
    if info.is_file():
        out += [info.read_text().strip(), ""]
    if (t / "comparison.csv").is_file():
        out += _comparison_lines(_read_csv(t / "comparison.csv")) + [""]
    seed_rows = _read_csv(t / "seeds.csv") if (t / "seeds.csv").is_file() else []
    seeds = seed_spread(seed_rows)
    pairs = []
    for name in ("comparison", "ablation_inputs"):  # the ablations of the losses: docs/RESULTS.md
        if (t / f"{name}.pairs.csv").is_file():
            pairs += _read_csv(t / f"{name}.pairs.csv")
    lines = seed_sentences(seeds, seed_rows) + reading(pairs, seeds, README_METRICS)
    out += lines
    return "\n".join(out).rstrip() + "\n"


def _replace_block(text: str, block: str, where: str) -> str:
    if BEGIN not in text or END not in text:
        raise ValueError(f"publish: {where} has no generated block (the lines {BEGIN!r} ... {END!r})")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return head + BEGIN + "\n" + block.rstrip() + "\n" + END + tail


def generated_block(text: str) -> Optional[str]:
    """The text between the markers (None when there are none)."""
    if BEGIN not in text or END not in text:
        return None
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"


def publish(results: str, root: str) -> list[Path]:
    """Copy a run's tables (``results``/tables/*.md|csv) into ``root``/docs/results/ and rewrite the
    generated blocks of ``root``/docs/RESULTS.md (the run's results page less its title) and of
    ``root``/README.md (:func:`readme_block`). Returns the files written."""
    import shutil

    res, root = Path(results), Path(root)
    src, dst = res / "tables", root / "docs" / "results"
    page = res / "RESULTS.md"
    if not page.is_file() or not src.is_dir():
        raise FileNotFoundError(f"publish: {page} and {src}/ come from a finished `snakemake` run")
    body = page.read_text().split("\n", 1)[1].lstrip("\n")  # less "# Results"
    if dst.is_dir():  # the last published run's tables go: docs/results/ is one run
        for f in dst.iterdir():
            if f.is_file() and (f.suffix in (".md", ".csv") or f.name == "run.txt"):
                f.unlink()
    dst.mkdir(parents=True, exist_ok=True)
    written = []
    # the tables of the page (results/tables/ may hold others, of another configfile's run)
    stems = [f.stem for f in sorted(src.glob("*.md")) if f.read_text().split("\n", 1)[0] in body]
    for f in sorted(src.iterdir()):
        if f.suffix in (".md", ".csv") and f.name.split(".")[0] in stems:
            shutil.copyfile(f, dst / f.name)
            written.append(dst / f.name)
    info = body.split("\n\n", 1)[0].strip()  # "Produced by the pipeline ... at commit ..."
    (dst / "run.txt").write_text(info + "\n")
    written.append(dst / "run.txt")
    for path, block in ((root / "docs" / "RESULTS.md", body), (root / "README.md", readme_block(str(dst)))):
        text = _replace_block(path.read_text(), block, str(path))
        with atomic_path(path) as tmp:
            tmp.write_text(text)
        written.append(path)
    return written


def _write_csv(path: Path, rows: list[dict], default_keys=("row",)) -> None:
    keys: list = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys or list(default_keys))
    w.writeheader()
    for r in rows:
        w.writerow(r)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


PAIR_KEYS = ("table", "pair", "dataset", "a", "b", "kind", "shots", "metric", "n", "mean_diff", "ci_lo", "ci_hi", "wins", "losses", "ties", "verdict")


def write_table(cfg: TablesConfig) -> tuple[Path, Path]:
    """Write the table's Markdown and CSV (and for the result tables the per-subject CSV
    ``<stem>.subjects.csv`` and the paired differences ``<stem>.pairs.csv``); returns (md, csv)."""
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.table == "publish":  # inputs: [the run's results folder]; out_dir: the checkout
        for p in publish(cfg.inputs[0] if cfg.inputs else "results", cfg.out_dir):
            print(f"publish: wrote {p}")
        return Path(cfg.out_dir) / "README.md", Path(cfg.out_dir) / "docs" / "RESULTS.md"
    if cfg.table == "summary":
        with atomic_path(out / f"{cfg.name or 'RESULTS'}.md") as tmp:
            tmp.write_text(summary(list(cfg.inputs)))
        return out / f"{cfg.name or 'RESULTS'}.md", out / f"{cfg.name or 'RESULTS'}.md"
    stem = cfg.name or cfg.table
    if cfg.table == "stage_costs":
        md, rows = stage_costs(list(cfg.inputs))
    else:
        md, rows, subject_rows, pair_rows = make_tables(cfg.table, list(cfg.inputs))
        _write_csv(out / f"{stem}.subjects.csv", subject_rows, ("row", "subject"))
        _write_csv(out / f"{stem}.pairs.csv", pair_rows, PAIR_KEYS)
    _write_csv(out / f"{stem}.csv", rows)
    with atomic_path(out / f"{stem}.md") as tmp:  # last: the Markdown stands for a complete table
        tmp.write_text(md)
    return out / f"{stem}.md", out / f"{stem}.csv"


@hydra_app("tables", register=register_configs, required=("table", "out_dir"),
           example="table=comparison 'inputs=[a/metrics.json,b/metrics.json]' out_dir=results/tables")
def main(cfg: TablesConfig) -> None:
    md, _ = write_table(cfg)
    print(md)


if __name__ == "__main__":
    main()
