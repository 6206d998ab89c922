"""A real one-node SLURM cluster on this machine for the cluster tests (.ci/slurm-cluster.sh).

Started once per session (about a second: munged, slurmctld and slurmd on localhost, with all state
under a temporary folder), torn down at the end. Without root or without the SLURM packages the tests
that need it skip and say why; with ``HAVEFUN_REQUIRE_SLURM=1`` (CI sets it) they fail instead.
"""

import importlib.util
import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / ".ci" / "slurm-cluster.sh"


def _unavailable(reason: str):
    if os.environ.get("HAVEFUN_REQUIRE_SLURM") == "1":
        pytest.fail(f"HAVEFUN_REQUIRE_SLURM=1 but no SLURM cluster can be started: {reason}")
    pytest.skip(f"no SLURM cluster: {reason} (CI installs and starts one: .ci/slurm-cluster.sh)")


class SlurmCluster:
    def __init__(self, state: Path):
        self.state = state
        self.conf = state / "slurm.conf"
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}

    def cmd(self, *args, check=True) -> str:
        r = subprocess.run(list(args), capture_output=True, text=True, env=self.env, timeout=60)
        if check and r.returncode != 0:
            raise RuntimeError(f"{' '.join(args)} failed ({r.returncode}): {r.stderr}")
        return r.stdout

    def jobs(self) -> list[dict]:
        """The cluster's jobs (finished ones included while slurmctld keeps them): id, state, array
        (the job id of its array, or its own id), comment. A finished array shows as one line."""
        out = self.cmd("squeue", "--states=all", "-h", "-o", "%i|%T|%F|%k")
        return [dict(zip(("id", "state", "array", "comment"), line.split("|", 3))) for line in out.splitlines() if line]


@pytest.fixture(scope="session")
def slurm_cluster(tmp_path_factory):
    if os.geteuid() != 0:
        _unavailable("slurmd must run as root")
    missing = [exe for exe in ("munged", "slurmctld", "slurmd", "sbatch", "squeue") if shutil.which(exe) is None]
    if missing:
        _unavailable(f"{', '.join(missing)} not installed (apt-get install slurmctld slurmd slurm-client munge)")
    for module in ("snakemake_executor_plugin_slurm", "hydra_plugins.hydra_submitit_launcher"):
        if importlib.util.find_spec(module) is None:
            _unavailable(f"{module} is not installed (pip install -e '.[cluster]')")
    state = tmp_path_factory.mktemp("slurm")
    r = subprocess.run(["bash", str(SCRIPT), "up", str(state)], capture_output=True, text=True, timeout=120)
    if r.returncode != 0:
        _unavailable(f".ci/slurm-cluster.sh up failed: {r.stderr[-2000:]}")
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = str(state / "slurm.conf")  # for the Snakemake and Hydra runs of the tests
    try:
        yield SlurmCluster(state)
    finally:
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old
        subprocess.run(["bash", str(SCRIPT), "down", str(state)], capture_output=True, text=True, timeout=120)
