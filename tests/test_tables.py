"""Tables from evaluation artifacts: grouping, mean ± sd over subjects, paired differences with t-intervals,
wins/losses, the per-subject and pairs CSVs, the generated reading, the paper's figures, stage costs."""

import json
import statistics

import pytest

from havefun.tables import PAPER, TablesConfig, make_table, make_tables, paired, reading, stage_costs, summary, t975, write_table


def _metrics(path, kind, method, shots, variant, psnr, lpips=None, model=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    m = {"psnr": {"mean": psnr}, "psnr_masked": {"mean": psnr - 5}, "ssim": {"mean": 0.9},
         "lpips": {"mean": lpips, "reason": None if lpips is not None else "unavailable: test"},
         "unseen": {"psnr": {"mean": psnr - 1}}}
    meta = {"kind": kind, "method": method, "shots": shots, "variant": variant, "subject": str(path)}
    if model:
        meta["model"] = model
    path.write_text(json.dumps({"meta": meta, "metrics": m}))
    return str(path)


def test_comparison_groups_and_averages(tmp_path):
    ins = [
        _metrics(tmp_path / "a.json", "body", "havefun", 2, "base", 20.0),
        _metrics(tmp_path / "b.json", "body", "havefun", 2, "base", 22.0),
        _metrics(tmp_path / "c.json", "body", "template", 2, "base", 18.0),
        _metrics(tmp_path / "d.json", "hand", "havefun", 8, "base", 25.0, lpips=0.05),
    ]
    md, rows = make_table("comparison", ins)
    by = {r["row"]: r for r in rows}
    assert by["FS-Anny-Body | havefun | 2"]["psnr"] == pytest.approx(21.0) and by["FS-Anny-Body | havefun | 2"]["subjects"] == 2
    assert by["FS-Anny-Body | havefun | 2"]["paper_psnr"] == PAPER["comparison"][("body", "havefun", 2)][0]
    assert by["FS-Anny-Hand | havefun | 8"]["lpips"] == pytest.approx(0.05)
    assert by["FS-Anny-Body | template | 2"]["paper_psnr"] is None
    assert "LPIPS n/a: unavailable: test" in md and "selfrecon" in md  # the paper-only rows are listed
    # havefun before template, as the paper orders methods
    assert [r["row"] for r in rows][:2] == ["FS-Anny-Body | havefun | 2", "FS-Anny-Body | template | 2"]


def test_licensed_backend_runs_are_rows_of_their_own(tmp_path):
    ins = [_metrics(tmp_path / "a.json", "body", "havefun", 4, "base", 20.0, model="anny-body"),
           _metrics(tmp_path / "b.json", "body", "havefun", 4, "base", 24.0, model="smplx-neutral"),
           _metrics(tmp_path / "c.json", "hand", "havefun", 4, "base", 26.0, model="mano-right")]
    _, rows = make_table("comparison", ins)
    by = {r["row"]: r for r in rows}
    assert by["FS-Anny-Body | havefun | 4"]["psnr"] == pytest.approx(20.0)
    assert by["FS-SMPLX-Body | havefun | 4"]["psnr"] == pytest.approx(24.0) and by["FS-MANO-Hand | havefun | 4"]["subjects"] == 1


def test_ablation_rows_follow_the_paper_and_files(tmp_path):
    # "base" (the comparison run, normal + depth on) stands for the paper's "normal_depth" row
    ins = [_metrics(tmp_path / f"{v}.json", "body", "havefun", 4, v, 20.0 + i) for i, v in enumerate(["none", "base", "depth"])]
    md, rows = make_table("ablation_normal_depth", ins)
    assert [r["row"] for r in rows] == ["normal_depth", "depth", "none"]
    assert rows[0]["paper_psnr"] == 25.64
    md_path, csv_path = write_table(TablesConfig(table="ablation_normal_depth", inputs=ins, out_dir=str(tmp_path / "t")))
    assert md_path.read_text() == md and csv_path.read_text().splitlines()[0].startswith("row,subjects,psnr")


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown table"):
        make_table("table9", [])
    with pytest.raises(FileNotFoundError, match="missing metrics file"):
        make_table("comparison", [str(tmp_path / "nope.json")])


def test_stage_costs(tmp_path):
    head = "s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
    for rule, secs in (("reconstruct", [10.0, 30.0]), ("evaluate", [2.0])):
        for i, s in enumerate(secs):
            p = tmp_path / "timing" / rule / f"x{i}.tsv"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(head + f"{s}\t0:00:{int(s)}\t{100 * (i + 1)}\t0\t0\t0\t0\t0\t0\t{s}\n")
    md, rows = stage_costs([str(tmp_path / "timing")])
    by = {r["stage"]: r for r in rows}
    assert by["reconstruct"]["jobs"] == 2 and by["reconstruct"]["total_s"] == 40.0 and by["reconstruct"]["peak_rss_mib"] == 200
    assert by["evaluate"]["mean_s"] == 2.0 and "| reconstruct | 2 | 40.0 |" in md and by["reconstruct"]["cpu_s"] == 40.0


def _run(tmp_path, name, kind, method, shots, variant, subject, psnr, **extra):
    """A metrics.json of one run of ``subject`` (its name as the evaluation writes it: the subject folder)."""
    path = tmp_path / name / "metrics.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    m = {"psnr": {"mean": psnr}, "psnr_masked": {"mean": psnr - 8}, "ssim": {"mean": 0.9 + psnr / 1000},
         "lpips": {"mean": extra.pop("lpips", None), "reason": "unavailable: test"},
         "unseen_by_2": {"psnr": {"mean": psnr - 1}, "psnr_masked": {"mean": psnr - 9}}}
    m.update(extra)
    meta = {"kind": kind, "method": method, "shots": shots, "variant": variant, "subject": f"results/benchmark/{subject}"}
    path.write_text(json.dumps({"meta": meta, "metrics": m}))
    return str(path)


def test_t_quantile_matches_scipy():
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in list(range(1, 40)) + [50, 100, 1000]:
        assert t975(df) == pytest.approx(scipy_stats.t.ppf(0.975, df), abs=2e-3), df
    with pytest.raises(ValueError, match="df"):
        t975(0)


def test_paired_difference_interval():
    scipy_stats = pytest.importorskip("scipy.stats")
    a, b = [25.0, 26.5, 24.0, None], [21.0, 23.0, 22.5, 20.0]
    p = paired(a, b)  # the fourth subject has no A: left out
    d = [4.0, 3.5, 1.5]
    lo, hi = scipy_stats.t.interval(0.95, 2, loc=sum(d) / 3, scale=scipy_stats.sem(d))
    assert p["n"] == 3 and p["mean_diff"] == pytest.approx(3.0)
    assert p["ci_lo"] == pytest.approx(lo, abs=1e-3) and p["ci_hi"] == pytest.approx(hi, abs=1e-3)
    assert paired([1.0], [0.5]) == {"n": 1, "mean_diff": 0.5, "ci_lo": None, "ci_hi": None}


def test_mean_sd_per_subject_csv_pairs_and_reading(tmp_path):
    ins = []
    for i, (hf, tp) in enumerate([(25.0, 21.5), (26.5, 23.0), (24.0, 21.0)]):
        s = f"body_val_{i:03d}"
        ins.append(_run(tmp_path, f"b{i}h", "body", "havefun", 4, "base", s, hf, lpips=0.05))
        ins.append(_run(tmp_path, f"b{i}t", "body", "template", 4, "base", s, tp, lpips=0.04 + 0.02 * (i != 1)))
        # the hand template wins on every subject
        ins.append(_run(tmp_path, f"h{i}h", "hand", "havefun", 4, "base", f"hand_val_{i:03d}", 25.0 + i))
        ins.append(_run(tmp_path, f"h{i}t", "hand", "template", 4, "base", f"hand_val_{i:03d}", 31.0 + i))
    md, rows, subj, pairs = make_tables("comparison", ins)
    by = {r["row"]: r for r in rows}
    row = by["FS-Anny-Body | havefun | 4"]
    assert row["subjects"] == 3 and row["psnr"] == pytest.approx(25.1667, abs=1e-4)
    assert row["psnr_sd"] == pytest.approx(statistics.stdev([25.0, 26.5, 24.0]))
    assert "| FS-Anny-Body | havefun | 4 | 3 | 25.17 ± 1.26 |" in md and "val split" in md
    assert len(subj) == 12 and {r["subject"] for r in subj} >= {"body_val_000", "hand_val_002"}
    pb = {(p["pair"], p["kind"], p["metric"]): p for p in pairs}
    psnr = pb[("havefun − template", "body", "psnr")]
    assert psnr["n"] == 3 and psnr["mean_diff"] == pytest.approx(3.3333, abs=1e-4) and (psnr["wins"], psnr["losses"]) == (3, 0)
    assert psnr["ci_lo"] > 0 and psnr["verdict"] == "A better"
    lp = pb[("havefun − template", "body", "lpips")]  # lower is better: havefun 0.05 vs 0.06, 0.04, 0.06
    assert (lp["wins"], lp["losses"]) == (2, 1)
    hand = pb[("havefun − template", "hand", "psnr")]
    assert hand["mean_diff"] == pytest.approx(-6.0) and (hand["wins"], hand["losses"]) == (0, 3) and hand["verdict"] == "A worse"
    assert "**A worse**" in md
    lines = reading(pairs)
    assert lines[0].startswith("- **Loses**: FS-Anny-Hand, havefun 4-shot against template 4-shot: PSNR -6.00 dB")
    assert any(line.startswith("- **Wins**: FS-Anny-Body, havefun 4-shot against template 4-shot: PSNR +3.33") for line in lines)
    # the files beside the table
    write_table(TablesConfig(table="comparison", inputs=ins, out_dir=str(tmp_path / "t")))
    for name in ("comparison.md", "comparison.csv", "comparison.subjects.csv", "comparison.pairs.csv"):
        assert (tmp_path / "t" / name).is_file(), name
    head = (tmp_path / "t" / "comparison.pairs.csv").read_text().splitlines()[0]
    assert head.startswith("table,pair,dataset,a,b,kind,shots,metric,n,mean_diff,ci_lo,ci_hi,wins,losses")
    # the results page reads the pairs beside each table: the loss first
    page = summary([str(tmp_path / "t" / "comparison.md")])
    assert page.index("**Loses**") < page.index("**Wins**") < page.index("### Comparison")


def test_geometry_and_optional_columns_only_when_present(tmp_path):
    plain = [_run(tmp_path, "a", "body", "havefun", 4, "base", "body_eval_000", 25.0)]
    md, rows = make_table("comparison", plain)
    assert "| Chamfer cm ↓ |" in md and "F@1cm" not in md and rows[0]["chamfer_cm"] is None  # LPIPS and Chamfer always: n/a
    assert md.count("| n/a |") >= 1
    geo = [_run(tmp_path, "b", "body", "havefun", 4, "base", "body_eval_000", 25.0, geometry={"chamfer_cm": 1.5, "fscore_1cm": 0.4}),
           _run(tmp_path, "c", "body", "havefun", 4, "base", "body_eval_001", 25.0, chamfer_cm={"mean": 2.5}, fscore_1cm=0.6)]
    md, rows = make_table("comparison", geo)
    assert "Chamfer cm ↓" in md and "F@1cm ↑" in md and "normal cons." not in md
    assert rows[0]["chamfer_cm"] == pytest.approx(2.0) and rows[0]["fscore_1cm"] == pytest.approx(0.5)


def test_seed_table_and_inputs_ablation(tmp_path):
    ins = [_run(tmp_path, f"s{seed}", "body", "havefun", 4, "base" if seed == 0 else f"seed{seed}", "body_eval_000", 25.0 + 0.2 * seed)
           for seed in range(3)]
    md, rows, subj, pairs = make_tables("seeds", ins)
    assert len(rows) == 1 and rows[0]["seeds"] == 3 and rows[0]["psnr_range"] == pytest.approx(0.4)
    assert rows[0]["psnr_sd"] == pytest.approx(0.2) and sorted(r["seed"] for r in subj) == [0, 1, 2] and pairs == []
    assert "| FS-Anny-Body | 4 | body_eval_000 | 3 | 25.20 ± 0.20 |" in md
    ins = [_run(tmp_path, f"i{i}{v}", "hand", "havefun", 4, v, f"hand_eval_{i:03d}", 25.0 + i + (1.0 if v == "oracle" else 0.0))
           for i in range(2) for v in ("base", "oracle")]
    md, rows, _, pairs = make_tables("ablation_inputs", ins)
    assert [r["row"] for r in rows] == ["FS-Anny-Hand | estimated inputs (default)", "FS-Anny-Hand | oracle inputs"]
    p = next(p for p in pairs if p["metric"] == "psnr")
    assert p["pair"] == "oracle − estimated inputs" and p["mean_diff"] == pytest.approx(1.0) and p["n"] == 2


def test_ablation_rows_are_compared_with_the_reference_row(tmp_path):
    ins = [_run(tmp_path, f"{v}{i}", "body", "havefun", 4, v, f"body_eval_{i:03d}", 24.0 + i + (1.0 if v == "base" else 0.0))
           for i in range(2) for v in ("base", "normal")]
    _, _, _, pairs = make_tables("ablation_normal_depth", ins)
    p = next(p for p in pairs if p["metric"] == "psnr")
    assert p["pair"] == "normal − normal_depth" and p["mean_diff"] == pytest.approx(-1.0) and (p["wins"], p["losses"]) == (0, 2)


def test_one_subject_differences_are_read_against_the_seed_spread(tmp_path):
    from havefun.tables import seed_sentences, seed_spread

    seed_rows = [{"row": "FS-Anny-Body | 4 | body_eval_000", "seeds": "3", "psnr": "25.2", "psnr_sd": "0.30", "lpips_sd": ""}]
    seeds = seed_spread(seed_rows)
    assert seeds == {"FS-Anny-Body": {"psnr": pytest.approx(0.30)}}
    assert seed_sentences(seeds, seed_rows) == [
        "- **Seed noise**, FS-Anny-Body (body_eval_000, 4-shot, 3 seeds): standard deviation over seeds PSNR 0.30 dB; "
        "a one-subject difference smaller than about twice that is noise."]
    small = {"dataset": "FS-Anny-Body", "a": "depth", "b": "normal_depth", "metric": "psnr", "n": "1", "mean_diff": "-0.5",
             "ci_lo": "", "ci_hi": "", "wins": "0", "losses": "1"}
    big = dict(small, a="none", mean_diff="-1.5")
    lines = reading([small, big], seeds)
    assert lines[0].startswith("- **Loses**: FS-Anny-Body, none against normal_depth: PSNR -1.50 dB") and "one subject: no interval" in lines[0]
    assert lines[1].startswith("- **No clear difference**: FS-Anny-Body, depth against normal_depth: PSNR -0.50 dB")
    assert "within twice the seed sd of 0.30 dB" in lines[1]
    assert reading([small]) == [line.replace("No clear difference", "Loses") for line in reading([small])]  # no seeds: by sign


def test_publish_rewrites_the_generated_blocks_from_a_run(tmp_path):
    from havefun.tables import BEGIN, END, generated_block, publish, readme_block

    ins = []
    for i in range(3):
        ins.append(_run(tmp_path, f"h{i}h", "hand", "havefun", 4, "base", f"hand_eval_{i:03d}", 25.0 + i, chamfer_cm=0.8))
        ins.append(_run(tmp_path, f"h{i}t", "hand", "template", 4, "base", f"hand_eval_{i:03d}", 31.0 + i, chamfer_cm=0.3))
    seeds = [_run(tmp_path, f"s{k}", "hand", "havefun", 4, "base" if k == 0 else f"seed{k}", "hand_eval_000", 25.0 + 0.1 * k)
             for k in range(3)]
    res = tmp_path / "results"
    write_table(TablesConfig(table="comparison", inputs=ins, out_dir=str(res / "tables")))
    write_table(TablesConfig(table="seeds", inputs=seeds, out_dir=str(res / "tables")))
    write_table(TablesConfig(table="summary", inputs=[str(res / "tables" / f"{t}.md") for t in ("comparison", "seeds")],
                             out_dir=str(res), name="RESULTS"))
    root = tmp_path / "checkout"
    (root / "docs").mkdir(parents=True)
    (root / "README.md").write_text(f"# X\n\n## Results\n\n{BEGIN}\nstale\n{END}\n\n## Tests\n")
    (root / "docs" / "RESULTS.md").write_text(f"# Results\n\nintro\n\n{BEGIN}\n{END}\n\n## Older runs\n")
    publish(str(res), str(root))
    readme = (root / "README.md").read_text()
    assert "stale" not in readme and readme.endswith(f"{END}\n\n## Tests\n")
    block = generated_block(readme)
    assert block == readme_block(str(root / "docs" / "results"))  # what tests/test_docs_results.py checks
    assert "| FS-Anny-Hand | template | 4 | 3 | 32.00 ± 1.00 |" in block and "0.30" in block
    assert block.index("**Seed noise**") < block.index("**Loses**: FS-Anny-Hand, havefun 4-shot against template 4-shot: PSNR -6.00 dB")
    assert "Chamfer -0.50" not in block and "Chamfer +0.50 cm" in block  # havefun's surface is further off
    doc = (root / "docs" / "RESULTS.md").read_text()
    assert doc.startswith("# Results\n\nintro\n\n") and doc.endswith("## Older runs\n") and "### Comparison" in doc
    for name in ("comparison.csv", "comparison.pairs.csv", "seeds.csv", "run.txt"):
        assert (root / "docs" / "results" / name).is_file(), name
    with pytest.raises(ValueError, match="no generated block"):
        (root / "README.md").write_text("# X\n")
        publish(str(res), str(root))
