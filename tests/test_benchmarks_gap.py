"""benchmarks/gap.py: the split of two runs' evaluation errors (docs/RESULTS.md, issue 18 round 6) on two tiny
runs (HaveFun and ``method=template``) of the test hand."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest

from havefun.reconstruct import reconstruct
from reconstruct_helpers import reconstruct_config as _cfg

GAP = Path(__file__).resolve().parents[1] / "benchmarks" / "gap.py"


@pytest.fixture(scope="module")
def gap_mod():
    spec = importlib.util.spec_from_file_location("bench_gap", GAP)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def two_runs(hand_subject, tmp_path_factory):
    root = tmp_path_factory.mktemp("gap")
    return (reconstruct(_cfg(hand_subject, root / "havefun")), reconstruct(_cfg(hand_subject, root / "template", "method=template")))


def test_parts_add_up_and_the_wrist_is_found(gap_mod, two_runs):
    import torch

    from havefun.data import load_subject

    a, b = two_runs
    g = gap_mod.gap(a, b, supersample=2)
    ev = load_subject(g["subject"], splits=("eval",)).batch("eval", device="cpu")
    N, H, W = ev["mask"].shape[:3]
    assert sum(g["pixels"].values()) == N * H * W  # the four parts are disjoint and cover every pixel
    assert g["pixels"]["wrist"] > 0  # the Anny hand's open wrist (the template has one opening)
    for tag in ("a", "b"):
        row = g[tag]
        assert row["total"] > 0
        assert sum(row[p] for p in gap_mod.PARTS) == pytest.approx(row["total"], rel=1e-5)
        assert math.isfinite(row["psnr_masked"]) and math.isfinite(row["psnr_masked_ss"])
    # the masked PSNR is the evaluation's own
    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate

    m = evaluate(EvaluateConfig(run_dir=str(b), out_dir=str(b.parent / "template_eval")))
    assert g["b"]["psnr_masked"] == pytest.approx(m["psnr_masked"]["mean"], abs=1e-4)
    # without the wrist part its pixels go to the other parts
    g0 = gap_mod.gap(a, b, supersample=1, wrist_cm=0)
    assert g0["pixels"]["wrist"] == 0 and "psnr_masked_ss" not in g0["a"]
    assert g0["a"]["total"] == pytest.approx(g["a"]["total"], rel=1e-6)


def test_a_run_against_itself_and_bad_input(gap_mod, two_runs, tmp_path):
    a, _ = two_runs
    g = gap_mod.gap(a, a, supersample=1)
    assert {k: v for k, v in g["a"].items() if k != "run"} == {k: v for k, v in g["b"].items() if k != "run"}
    with pytest.raises(SystemExit, match="not a finished run"):
        gap_mod.gap(a, tmp_path, supersample=1)
    with pytest.raises(ValueError, match="supersample"):
        gap_mod.gap(a, a, supersample=0)
    assert gap_mod.main([str(a), str(a), "--supersample", "1", "--json", str(tmp_path / "g.json")]) == 0
    assert (tmp_path / "g.json").is_file()


def test_swap_surfaces_and_texture_fields(gap_mod, two_runs, tmp_path):
    import json

    from havefun.config import EvaluateConfig
    from havefun.evaluate import evaluate

    a, b = two_runs
    cells = gap_mod.swap(a, b)["cells"]
    assert set(cells) == {"AA", "AB", "BA", "BB"}
    # a run's own surface with its own field is what the evaluation measures
    for key, run in (("AA", a), ("BB", b)):
        m = evaluate(EvaluateConfig(run_dir=str(run), out_dir=str(tmp_path / f"ev_{key}")))
        assert cells[key]["psnr_masked"] == pytest.approx(m["psnr_masked"]["mean"], abs=1e-4)
        if m["lpips"]["mean"] is not None:
            assert cells[key]["lpips"] == pytest.approx(m["lpips"]["mean"], abs=1e-4)
    # the swapped cells render other colours on the same surfaces (and the runs' own fields are given back)
    assert cells["AB"]["psnr_masked"] != cells["AA"]["psnr_masked"] and cells["BA"]["psnr_masked"] != cells["BB"]["psnr_masked"]
    assert gap_mod.swap(a, b)["cells"] == cells
    # a run against itself: the four cells are one
    same = gap_mod.swap(a, a)["cells"]
    assert all(c == same["AA"] for c in same.values())
    assert gap_mod.main([str(a), str(b), "--swap", "--json", str(tmp_path / "s.json")]) == 0
    assert set(json.loads((tmp_path / "s.json").read_text())[0]["cells"]) == {"AA", "AB", "BA", "BB"}
