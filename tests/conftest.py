"""Test-session settings: torch on one intra-op thread.

The tested ops are small and Warp's CPU kernels are single-threaded; on a shared 2-core machine a
second torch thread stalls at OpenMP barriers and made the suite several times slower.
"""

import torch

torch.set_num_threads(1)


# --------------------------------------------------------------------------- real-photo fixtures
# (tests/data/test_photos.py, tests/fitting/test_fit.py): the MediaPipe environment is created once
# (python -m havefun.data.mediapipe_env; cached under HAVEFUN_CACHE_DIR, ~15 s from scratch), and a
# few FS-Anny training renders at 320² are the project's own "photos" with known truth.
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def mediapipe_python():
    from havefun.data.mediapipe_env import ensure_env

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
