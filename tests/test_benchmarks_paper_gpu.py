"""benchmarks/paper_gpu/run.sh, the paper-resolution driver for the GPU machine (docs/RESULTS_GPU.md), run on the CPU at
a tiny size (PRESET=test DEV=cpu RES=32) on one hand subject: the subject is generated, both methods reconstruct and
evaluate, the summary and $OUT/g18 are written, and a second call skips what is finished."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "benchmarks" / "paper_gpu" / "run.sh"


def _call(work: Path, out: Path, jobs: Path, limit: int = 600) -> subprocess.CompletedProcess:
    from havefun.body.anny_model import default_cache_dir

    env = dict(os.environ, PRESET="test", DEV="cpu", RES="32", PY=sys.executable, W=str(work), OUT=str(out),
               CACHE=str(default_cache_dir()), LIMIT=str(limit), PAR="2", OMP_NUM_THREADS="1")
    return subprocess.run(["bash", str(RUN), str(jobs)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("bash") is None or shutil.which("timeout") is None, reason="needs bash and timeout")
def test_paper_gpu_driver_on_the_cpu(tmp_path):
    work, out = tmp_path / "g18", tmp_path / "out"
    work.mkdir()
    (work / ".unpacked").touch()  # no bundle to unpack: this interpreter has the packages, CACHE the assets
    jobs = tmp_path / "jobs.txt"
    jobs.write_text("hand_eval_000 havefun 2 optim.iterations=10\nhand_eval_000 template 2 method=template optim.iterations=10\n")
    r = _call(work, out, jobs)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    for name in ("havefun", "template"):
        assert f"done hand_eval_000 {name} 2" in r.stdout, r.stdout[-3000:]
        run = work / "runs" / f"hand_eval_000.{name}.2"
        m = json.loads((run / "eval" / "metrics.json").read_text())["metrics"]
        assert m["n_views"] == 24 and m["psnr_masked"]["mean"] > 5.0
        assert json.loads((run / "meta.json").read_text())["iterations"] == 10
        assert (out / "g18" / f"hand_eval_000.{name}.2.png").is_file()
        assert f"hand_eval_000.{name}.2 psnr" in r.stdout  # the summary line
    subj = json.loads((work / "subj" / "hand_eval_000" / "subject.json").read_text())
    assert subj["kind"] == "hand"
    with tarfile.open(out / "g18" / "results.tar.xz") as t:
        names = set(t.getnames())
    assert {"runs/hand_eval_000.havefun.2/eval/metrics.json", "runs/hand_eval_000.template.2/meta.json"} <= names
    # a second call: both finished, nothing runs again
    r2 = _call(work, out, jobs)
    assert r2.returncode == 0 and "done hand_eval_000" not in r2.stdout and "stopped" not in r2.stdout, r2.stdout[-2000:]
