"""Test-session settings: torch on one intra-op thread; shared fixtures.

The tested ops are small and Warp's CPU kernels are single-threaded; on a shared 2-core machine a
second torch thread stalls at OpenMP barriers and made the suite several times slower.
"""

import pytest
import torch

torch.set_num_threads(1)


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
