"""What the reconstruction tests (tests/test_reconstruct.py, tests/test_reliability.py) share: the app's
config composed from configs/ like the command line does (the ``hand_subject`` fixture they run on is
in tests/conftest.py)."""

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from havefun.config import register_configs

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")
register_configs()


def reconstruct_config(subject_dir, out_dir, *overrides, kind="hand"):
    """``python -m havefun.reconstruct data.subject_dir=... out_dir=... subject=KIND preset=test data.shots=2
    progress=false OVERRIDES...`` as the app's config object."""
    with initialize_config_dir(version_base="1.3", config_dir=CONFIGS):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subject_dir}", f"out_dir={out_dir}", f"subject={kind}",
                                                "preset=test", "data.shots=2", "progress=false", *overrides])
    return OmegaConf.to_object(cfg)
