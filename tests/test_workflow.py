"""The Snakemake workflow on the tiny test config: runs end to end, caches, re-runs only what changed."""

import json

import pytest


@pytest.mark.slow
def test_workflow_runs_caches_and_reruns_only_what_changed(tiny_workflow, snakemake_tiny, tmp_path):
    wd = tiny_workflow  # run once per session (tests/conftest.py); tests/cluster/ compares against it
    _snakemake = snakemake_tiny.run
    tables = wd / "results" / "tables"
    for name in ("comparison.md", "comparison.csv", "ablation_normal_depth.md", "stage_costs.md"):
        assert (tables / name).is_file(), name
    text = (tables / "comparison.md").read_text()
    assert "FS-Anny-Hand | havefun | 2" in text and "FS-Anny-Body | template | 2" in text
    assert "| reconstruct |" in (tables / "stage_costs.md").read_text()
    assert (wd / "results" / "RESULTS.md").read_text().startswith("# Results")
    anim = wd / "results" / "animate" / "hand_eval_000" / "havefun" / "2shot" / "base"
    for name in ("contact_sheet.png", "avatar.glb", "avatar.html", "animate.json", "turntable.mp4"):
        assert (anim / name).is_file(), name
    assert json.loads((anim / "animate.json").read_text())["export"]["viewer"]["written"] is True
    # the HTML report: tables, grids, training views, stage costs
    r = _snakemake(wd, "--report", str(wd / "report.html"))
    assert r.returncode == 0 and (wd / "report.html").stat().st_size > 10_000, r.stderr[-2000:]
    # a second invocation has nothing to do
    r = _snakemake(wd, "-n")
    assert r.returncode == 0 and "Nothing to be done" in (r.stdout + r.stderr)
    # deleting one stage's output re-runs only that stage and what follows it
    run = wd / "results" / "reconstruct" / "hand_eval_000" / "template" / "2shot" / "base"
    avatar = run / "avatar.pt"
    aside = avatar.with_name("avatar.pt.aside")
    avatar.rename(aside)
    try:
        r = _snakemake(wd, "-n", "--quiet", "rules")
    finally:
        aside.rename(avatar)  # the session's run stays complete for the other tests
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "reconstruct" in out and "evaluate" in out and "table" in out
    assert "generate_subject" not in out
    # a config typo is rejected by the schema before any work
    bad = tmp_path / "bad.yaml"
    bad.write_text("preset: fast\n")
    r = _snakemake(wd, "-n", "--configfile", str(bad))
    assert r.returncode != 0 and "preset" in (r.stdout + r.stderr)
