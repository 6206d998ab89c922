"""The Snakemake workflow on the tiny test config: runs end to end, caches, re-runs only what changed."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# the animation stage writes the three.js viewer, which needs `npm ci --prefix web` (CI does it)
HAVE_THREE = (ROOT / "web" / "node_modules" / "three").is_dir()
NO_ANIMATE = () if HAVE_THREE else ("--config", "animate_shots=[]")


def _snakemake(workdir, *args):
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "workflow" / "Snakefile"), "-d", str(workdir),
           "--configfile", str(ROOT / ".test" / "config.yaml"), "--cores", "2", *args, *NO_ANIMATE]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=1800)


@pytest.mark.slow
def test_workflow_runs_caches_and_reruns_only_what_changed(tmp_path):
    wd = tmp_path / "wf"
    wd.mkdir()
    r = _snakemake(wd)
    assert r.returncode == 0, r.stderr[-4000:]
    tables = wd / "results" / "tables"
    for name in ("comparison.md", "comparison.csv", "ablation_normal_depth.md", "stage_costs.md"):
        assert (tables / name).is_file(), name
    text = (tables / "comparison.md").read_text()
    assert "FS-Anny-Hand | havefun | 2" in text and "FS-Anny-Body | template | 2" in text
    assert "| reconstruct |" in (tables / "stage_costs.md").read_text()
    assert (wd / "results" / "RESULTS.md").read_text().startswith("# Results")
    if HAVE_THREE:
        anim = wd / "results" / "animate" / "hand_eval_000" / "havefun" / "2shot" / "base"
        for name in ("contact_sheet.png", "avatar.glb", "avatar.html", "animate.json", "turntable.mp4"):
            assert (anim / name).is_file(), name
    # the HTML report: tables, grids, training views, stage costs
    r = _snakemake(wd, "--report", str(wd / "report.html"))
    assert r.returncode == 0 and (wd / "report.html").stat().st_size > 10_000, r.stderr[-2000:]
    # a second invocation has nothing to do
    r = _snakemake(wd, "-n")
    assert r.returncode == 0 and "Nothing to be done" in (r.stdout + r.stderr)
    # deleting one stage's output re-runs only that stage and what follows it
    run = wd / "results" / "reconstruct" / "hand_eval_000" / "template" / "2shot" / "base"
    (run / "avatar.pt").unlink()
    r = _snakemake(wd, "-n", "--quiet", "rules")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "reconstruct" in out and "evaluate" in out and "table" in out
    assert "generate_subject" not in out
    # a config typo is rejected by the schema before any work
    bad = tmp_path / "bad.yaml"
    bad.write_text("preset: fast\n")
    r = _snakemake(wd, "-n", "--configfile", str(bad))
    assert r.returncode != 0 and "preset" in (r.stdout + r.stderr)
