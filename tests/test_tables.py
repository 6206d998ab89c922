"""Tables from evaluation artifacts: grouping, averaging, the paper's figures, stage costs."""

import json

import pytest

from havefun.tables import PAPER, TablesConfig, make_table, stage_costs, write_table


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
    assert by["evaluate"]["mean_s"] == 2.0 and "| reconstruct | 2 | 40.0 |" in md
