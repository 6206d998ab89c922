"""Test-session settings and shared fixtures.

Torch runs on one intra-op thread: the tested ops are small and Warp's CPU kernels are
single-threaded; on a shared 2-core machine a second torch thread stalls at OpenMP barriers and made
the suite several times slower.

``hand_subject``: the tiny hand the reconstruction tests run on (with tests/reconstruct_helpers.py).
``synthetic_model_dir``: synthetic SMPL-X / MANO files in the real formats.
``tiny_workflow``: the Snakemake workflow on the tiny test config (``.test/config.yaml``), run
locally once per session; tests/test_workflow.py checks it and tests/cluster/ compares the SLURM
runs against it. ``snakemake_tiny`` runs more invocations of that workflow.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]


class TinyWorkflow:
    """Snakemake invocations of this checkout's workflow on the tiny test config."""

    root = ROOT

    def env(self) -> dict:
        """This interpreter's bin on PATH, the checkout on PYTHONPATH (SLURM jobs inherit both
        through sbatch --export=ALL)."""
        env = dict(os.environ)
        env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        return env

    def cmd(self, workdir, *args) -> list:
        """``snakemake`` on the tiny config in ``workdir`` with 2 cores: every stage a user gets,
        the animation and its viewer included (three.js ships with the package)."""
        return [sys.executable, "-m", "snakemake", "-s", str(ROOT / "workflow" / "Snakefile"), "-d", str(workdir),
                "--configfile", str(ROOT / ".test" / "config.yaml"), "--cores", "2", *args]

    def run(self, workdir, *args, timeout=1800) -> subprocess.CompletedProcess:
        return subprocess.run(self.cmd(workdir, *args), capture_output=True, text=True, env=self.env(), cwd=ROOT,
                              timeout=timeout)


@pytest.fixture(scope="session")
def snakemake_tiny() -> TinyWorkflow:
    return TinyWorkflow()


@pytest.fixture(scope="session")
def tiny_workflow(snakemake_tiny, tmp_path_factory) -> Path:
    """The working directory of one local run of the tiny workflow (results/ inside)."""
    wd = tmp_path_factory.mktemp("tiny_workflow")
    r = snakemake_tiny.run(wd)
    if r.returncode != 0:
        pytest.fail(f"the tiny workflow failed locally:\n{r.stderr[-4000:]}")
    return wd


@pytest.fixture(scope="module")
def hand_subject(tmp_path_factory):
    """A noise-free 48² hand (seed 21, 2 training and 3 evaluation views): the subject of
    tests/test_reconstruct.py and tests/test_reliability.py (tests/data has hand subjects of its own)."""
    from havefun.body import load_model
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject

    cfg = BenchmarkConfig(kind="hand", resolution=48, supersample=1, n_train=2, n_eval=3, texture_resolution=64, noise=NoiseConfig(level=0.0))
    return generate_subject(load_model("hand"), "hand", 21, tmp_path_factory.mktemp("subj") / "hand", cfg)


@pytest.fixture(scope="session")
def synthetic_model_dir(tmp_path_factory):
    """A folder of synthetic licensed-model files in the real formats (havefun.body._synthetic_smpl):
    ``SMPLX_NEUTRAL.npz`` (2020 layout: 300 + 100 components), ``SMPLX_MALE.pkl`` (v1 layout: 10 + 10,
    ``posedirs [486, 3V]``, sparse ``J_regressor``), ``MANO_RIGHT.pkl`` and ``MANO_LEFT.pkl`` (chumpy
    arrays, sparse ``J_regressor``)."""
    from havefun.body._synthetic_smpl import write_synthetic_mano, write_synthetic_smplx

    root = tmp_path_factory.mktemp("models")
    write_synthetic_smplx(root / "SMPLX_NEUTRAL.npz", layout="2020", seed=0)
    write_synthetic_smplx(root / "SMPLX_MALE.pkl", layout="v1", seed=1)
    write_synthetic_mano(root / "MANO_RIGHT.pkl", seed=2, side="right")
    write_synthetic_mano(root / "MANO_LEFT.pkl", seed=3, side="left")
    return root

# --------------------------------------------------------------------------- real-photo fixtures
# (tests/data/test_photos.py, tests/fitting/test_fit.py): the MediaPipe environment is created once
# (python -m havefun.data.photos.mediapipe_env; cached under HAVEFUN_CACHE_DIR, ~15 s from scratch), and a
# few FS-Anny training renders at 320² are the project's own "photos" with known truth.
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def mediapipe_python():
    from havefun.data.photos.mediapipe_env import ensure_env

    return ensure_env()


def _render_subject(kind, root):
    from havefun.body import load_model
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject

    cfg = BenchmarkConfig(kind=kind, resolution=320, supersample=1, n_train=3, n_eval=1, texture_resolution=128,
                          noise=NoiseConfig(level=0.0))
    return generate_subject(load_model(kind), kind, 1000, root / f"{kind}_subject", cfg), cfg


@pytest.fixture(scope="session")
def rendered_body(tmp_path_factory):
    """(benchmark subject dir, its config): 3 noise-free training renders of a body at 320²."""
    return _render_subject("body", tmp_path_factory.mktemp("photos_body"))


@pytest.fixture(scope="session")
def rendered_hand(tmp_path_factory):
    return _render_subject("hand", tmp_path_factory.mktemp("photos_hand"))
