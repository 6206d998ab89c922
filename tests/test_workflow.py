"""The Snakemake workflow on the tiny test config: runs end to end, caches, re-runs only what changed."""

import json

import pytest


@pytest.mark.slow
def test_workflow_runs_caches_and_reruns_only_what_changed(tiny_workflow, snakemake_tiny, tmp_path):
    wd = tiny_workflow  # run once per session (tests/conftest.py); tests/cluster/ compares against it
    _snakemake = snakemake_tiny.run
    tables = wd / "results" / "tables"
    for t in ("comparison", "ablation_normal_depth", "ablation_inputs", "seeds"):
        for ext in (".md", ".csv", ".subjects.csv", ".pairs.csv"):
            assert (tables / f"{t}{ext}").is_file(), t + ext
    assert (tables / "stage_costs.md").is_file()
    text = (tables / "comparison.md").read_text()
    assert "FS-Anny-Hand | havefun | 2 | 2 |" in text and "FS-Anny-Body | template | 2 | 1 |" in text  # subject counts
    assert " ± " in text and "eval split" in text  # mean ± sd over the two hand subjects
    # the method-vs-baseline pair over the two hand subjects: a mean difference with its interval, wins/losses
    pairs = (tables / "comparison.pairs.csv").read_text().splitlines()
    hand_psnr = [line for line in pairs if line.startswith("comparison,havefun − template,FS-Anny-Hand,") and ",psnr," in line]
    assert len(hand_psnr) == 1 and ",2," in hand_psnr[0], pairs
    assert len((tables / "comparison.subjects.csv").read_text().splitlines()) == 1 + 6  # header + 6 runs
    # estimator noise on by default; the oracle row reconstructs the same identity from exact inputs
    bench = wd / "results" / "benchmark"
    assert '"depth_kind": "relative"' in (bench / "hand_eval_000" / "train" / "0000" / "frame.json").read_text()
    assert '"depth_kind": "metric"' in (wd / "results" / "benchmark_oracle" / "hand_eval_000" / "train" / "0000" / "frame.json").read_text()
    inputs = (tables / "ablation_inputs.md").read_text()
    assert "oracle inputs" in inputs and "estimated inputs (default)" in inputs
    assert "| FS-Anny-Hand | 2 | hand_eval_000 | 2 |" in (tables / "seeds.md").read_text()  # two seeds of one subject
    assert "| reconstruct |" in (tables / "stage_costs.md").read_text()
    page = (wd / "results" / "RESULTS.md").read_text()
    assert page.startswith("# Results") and "## Reading: what loses and what wins" in page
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
    # more subjects (config.quality.yaml's way) reuse every subject and run already made: only the new
    # subject's jobs run (a subject's generation settings exclude the subject counts)
    more = tmp_path / "more.yaml"
    more.write_text("benchmark:\n  hand_subjects: 3\n")
    r = _snakemake(wd, "-n", "--quiet", "rules", "--configfile", str(snakemake_tiny.root / ".test" / "config.yaml"), str(more))
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    gen = [line for line in out.splitlines() if line.strip().startswith("generate_subject")]
    assert gen and gen[0].split()[-1] == "1", out  # hand_eval_002 only


def test_iterations_per_kind_reach_each_reconstruction(snakemake_tiny, tmp_path):
    """``iterations`` takes one value or one per kind ({body: N, hand: N}, the embedded default's form); a
    kind it does not know is a config error naming the key."""
    import re

    r = snakemake_tiny.run(tmp_path, "-n", "-p", "--config", "iterations={body: 7, hand: 9}", timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    runs = [line for line in r.stdout.splitlines() if "havefun.reconstruct" in line]
    assert runs
    for line in runs:
        kind = re.search(r"'subject=(body|hand)'", line).group(1)
        assert f"'optim.iterations={ {'body': 7, 'hand': 9}[kind] }'" in line, line
    assert {re.search(r"'subject=(body|hand)'", line).group(1) for line in runs} == {"body", "hand"}
    one = snakemake_tiny.run(tmp_path, "-n", "-p", "--config", "iterations=5", timeout=600)
    assert one.returncode == 0 and all("'optim.iterations=5'" in line for line in one.stdout.splitlines() if "havefun.reconstruct" in line)
    bad = snakemake_tiny.run(tmp_path, "-n", "--config", "iterations={feet: 3}", timeout=600)
    assert bad.returncode != 0 and "invalid workflow config at iterations" in bad.stdout + bad.stderr
