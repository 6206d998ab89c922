"""The workflow and a Hydra sweep on a real (one-node) SLURM cluster.

* The tiny workflow through Snakemake's SLURM executor with the project's profile
  (workflow/profiles/slurm), a reconstruction job cancelled with ``scancel`` while it runs: Snakemake
  reports the failure, the job's outputs are gone and nothing half-written is left; the next
  invocation re-runs that job and what depends on it only, and the results equal a local run's.
* A Hydra multirun of ``havefun.reconstruct`` through the submitit SLURM launcher
  (``hydra/launcher=slurm``): each job of the sweep is a SLURM job, the runs equal the workflow's.

The cluster: tests/cluster/conftest.py. What is compared: every artifact that is bitwise
deterministic on the CPU (the benchmark subjects, losses.csv, the training-view and evaluation
renders, metrics.json, the tables, the animation's videos, GLB/OBJ and viewer) by hash, and the
avatars (avatar.pt) tensor by tensor (torch's pickles differ in bytes from run to run); not
checkpoint.pt (the same avatar plus optimiser state), meta.json and animate.json (wall times, frame
rates), Hydra's hydra.yaml (paths, job ids), the timing records, stage_costs and RESULTS.md (wall
times), the logs.
"""

import hashlib
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "workflow" / "profiles" / "slurm"

DETERMINISTIC = [
    "benchmark/*.sheet.png",
    "benchmark/*/subject.json",
    "benchmark/*/*/*/*",
    "reconstruct/**/losses.csv",
    "reconstruct/**/config.yaml",
    "reconstruct/**/renders/train_views.png",
    "evaluate/**/metrics.json",
    "evaluate/**/eval_grid.png",
    "tables/comparison.*",
    "tables/ablation_normal_depth.*",
    # (when three.js is installed) everything the animation stage writes but animate.json (frame rates)
    "animate/**/*.glb",
    "animate/**/*.html",
    "animate/**/*.obj",
    "animate/**/*.mtl",
    "animate/**/*.png",
    "animate/**/*.mp4",
]

# the job cancelled mid-stage: the 2-shot HaveFun hand reconstruction
KILLED = ("hand_eval_000", "havefun", "2", "base")
KILLED_DIR = "results/reconstruct/hand_eval_000/havefun/2shot/base"
KILLED_LOG = "results/logs/reconstruct/hand_eval_000/havefun_2shot_base.log"
KILLED_OUTPUTS = ("avatar.pt", "losses.csv", "renders/train_views.png")


def _digests(results: Path) -> dict:
    out = {}
    for pattern in DETERMINISTIC:
        for p in results.glob(pattern):
            if p.is_file():
                out[str(p.relative_to(results))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _flatten(obj, prefix=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _flatten(v, f"{prefix}/{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _flatten(v, f"{prefix}/{i}")
    else:
        yield prefix, obj


def _checkpoint_differences(a: Path, b: Path) -> list:
    """Entries of two torch checkpoints that differ (tensors compared exactly)."""
    import torch

    fa = dict(_flatten(torch.load(a, map_location="cpu", weights_only=False)))
    fb = dict(_flatten(torch.load(b, map_location="cpu", weights_only=False)))
    if fa.keys() != fb.keys():
        return sorted(fa.keys() ^ fb.keys())
    return [k for k in fa if not (torch.equal(fa[k], fb[k]) if torch.is_tensor(fa[k]) else fa[k] == fb[k])]


def _temporaries(results: Path) -> list:
    """Leftovers of havefun.io's atomic writers (``.<stem>.<pid>.tmp<suffix>``, ``.<name>.<pid>.tmp``)."""
    return sorted(str(p.relative_to(results)) for p in results.rglob(".*") if ".tmp" in p.name or p.name.endswith(".old"))


def _job_counts(text: str) -> dict:
    """The 'Job stats' table of a Snakemake dry run: rule -> number of jobs."""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", text, re.M) if m.group(1) != "total"}


@pytest.fixture(scope="module")
def partitions(slurm_cluster, tmp_path_factory) -> Path:
    """The test cluster's partitions file, written from the live cluster by the executor plugin's own tool."""
    path = tmp_path_factory.mktemp("partitions") / "partitions.yaml"
    tool = Path(sys.executable).parent / "generate-slurm-partition-config"
    subprocess.run([str(tool), "-o", str(path)], check=True, env=slurm_cluster.env, capture_output=True, timeout=60)
    text = path.read_text()
    assert "debug" in text and "max_gpu" not in text, text  # one CPU partition, no GPUs
    return path


def _slurm_args(partitions: Path) -> list:
    # the project's profile as a user runs it; only what names this cluster is given on the command line
    return ["--workflow-profile", str(PROFILE),
            "--slurm-partition-config", str(partitions),
            "--slurm-no-account",                            # no accounting database here
            "--slurm-status-command", "squeue",              # (sacct needs slurmdbd)
            "--slurm-init-seconds-before-status-checks", "2",
            "--retries", "0"]                                # the killed job must fail this invocation


@pytest.mark.slow
def test_workflow_on_slurm_rerun_after_scancel_matches_local_run(slurm_cluster, partitions, snakemake_tiny,
                                                                  tiny_workflow, tmp_path):
    wd = tmp_path / "wf"
    wd.mkdir()
    args = _slurm_args(partitions)
    log1 = open(tmp_path / "first.log", "w+")
    proc = subprocess.Popen(snakemake_tiny.cmd(wd, *args), stdout=log1, stderr=subprocess.STDOUT, text=True,
                            env=snakemake_tiny.env(), cwd=ROOT)
    comment = "rule_reconstruct_wildcards_" + "_".join(KILLED)
    killed = None
    seen = set()  # the rules of the jobs the cluster ran, as seen while waiting (squeue forgets old ones)
    try:
        deadline = time.time() + 600
        while killed is None and proc.poll() is None and time.time() < deadline:
            for job in slurm_cluster.jobs():
                seen.add(job["comment"].split("_wildcards_")[0])
                # running, and its stage has started (the rule's shell command opened its log)
                if job["comment"] == comment and job["state"] == "RUNNING" and (wd / KILLED_LOG).exists():
                    slurm_cluster.cmd("scancel", job["id"])
                    killed = job["id"]
                    break
            time.sleep(0.2)
        rc = proc.wait(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    log1.seek(0)
    out1 = log1.read()
    assert killed is not None, f"never saw the {comment} job running:\n{out1[-3000:]}"

    # Snakemake reports the failure ...
    assert rc != 0, out1[-3000:]
    assert f"SLURM-job '{killed}' failed" in out1 and "CANCELLED" in out1, out1[-3000:]
    assert "Error in rule reconstruct" in out1, out1[-3000:]
    # ... and no half-written artifact is left: the cancelled job's outputs are removed, no temporaries
    for name in KILLED_OUTPUTS:
        assert not (wd / KILLED_DIR / name).exists(), name
    assert _temporaries(wd / "results") == []
    # keep-going (the profile) let every job that does not depend on it finish: only that
    # reconstruction and what follows it are left to do
    r = snakemake_tiny.run(wd, *args, "-n", "--quiet", "rules")
    plan = r.stdout + r.stderr
    assert r.returncode == 0, plan[-3000:]
    counts = _job_counts(plan)
    assert counts.get("reconstruct") == 1 and counts.get("evaluate") == 1, plan
    assert "generate_subject" not in counts and "contact_sheet" not in counts, plan

    # the next invocation re-runs it and completes
    r = snakemake_tiny.run(wd, *args, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    for name in KILLED_OUTPUTS:
        assert (wd / KILLED_DIR / name).is_file(), name
    assert _temporaries(wd / "results") == []
    # every job ran on the cluster, the heavy ones as SLURM jobs (the seconds-long ones are localrules)
    comments = seen | {j["comment"].split("_wildcards_")[0] for j in slurm_cluster.jobs()}
    assert {"rule_generate_subject", "rule_reconstruct", "rule_evaluate"} <= comments, comments
    # the SLURM log of the cancelled job is kept for the user
    assert list((wd / "results" / "logs" / "slurm" / "rule_reconstruct").rglob(f"{killed}.log"))

    # the same results as the local run
    local, slurm = _digests(tiny_workflow / "results"), _digests(wd / "results")
    assert len(local) > 50 and set(slurm) == set(local), sorted(set(slurm) ^ set(local))
    differ = sorted(k for k in local if local[k] != slurm[k])
    assert differ == [], differ
    # the avatars: the same tensors (the pickles' bytes differ from run to run)
    avatars = sorted((tiny_workflow / "results").glob("reconstruct/**/avatar.pt"))
    on_slurm = sorted((wd / "results").glob("reconstruct/**/avatar.pt"))
    assert len(avatars) >= 8 and [a.relative_to(tiny_workflow) for a in avatars] == [b.relative_to(wd) for b in on_slurm]
    for a in avatars:
        b = wd / a.relative_to(tiny_workflow)
        assert _checkpoint_differences(a, b) == [], a.relative_to(tiny_workflow)


@pytest.mark.slow
def test_hydra_sweep_on_slurm_via_submitit_matches_workflow_runs(slurm_cluster, snakemake_tiny, tiny_workflow,
                                                                 tmp_path):
    subject = tiny_workflow / "results" / "benchmark" / "hand_eval_000"
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "havefun.reconstruct", "-m", "hydra/launcher=slurm",
           # this cluster: its one CPU partition, no GPU, a small job
           "hydra.launcher.partition=debug", "hydra.launcher.gpus_per_node=0", "hydra.launcher.mem_gb=2",
           "hydra.launcher.timeout_min=10",
           # the workflow's overrides for these two runs (rules/common.smk: reconstruct_overrides)
           "subject=hand", "preset=test", "data.shots=2", "device=cpu", "progress=false", "tag=base",
           f"data.subject_dir={subject}", f"out_dir={out}", "method=havefun,template"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=snakemake_tiny.env(), cwd=ROOT, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    # each run was a task of one SLURM job array (submitit keeps each task's pickles and logs in
    # .submitit/<array id>_<task>); submitit's log of each, written inside the job, names the task
    tasks = sorted(p.name for p in (out / ".submitit").iterdir() if re.fullmatch(r"\d+_\d+", p.name))
    assert len(tasks) == 2 and len({t.split("_")[0] for t in tasks}) == 1, tasks
    assert tasks[0].split("_")[0] in {j["array"] for j in slurm_cluster.jobs()}
    for task in tasks:
        log = (out / ".submitit" / task / f"{task}_0_log.out").read_text()
        assert f"JobEnvironment(job_id={task}," in log and "Job completed successfully" in log, log
    for method in ("havefun", "template"):
        (run,) = [p for p in out.iterdir() if p.is_dir() and f"method={method}" in p.name]
        ref = tiny_workflow / "results" / "reconstruct" / "hand_eval_000" / method / "2shot" / "base"
        for name in ("losses.csv", "renders/train_views.png"):
            assert (run / name).read_bytes() == (ref / name).read_bytes(), (method, name)
        assert (run / "avatar.pt").is_file()
