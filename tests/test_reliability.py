"""Issue 16, "nothing lost, nothing stale": each probe of the issue is a test here (docs/RELIABILITY.md).

Output folders (an app only replaces a folder it wrote, never an input), checkpoints bound to
their config, one-line errors naming the path and the cause, stale temporaries of killed writers.
All on the ``test`` preset and tiny subjects (seconds each).
"""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from havefun.body import load_model
from havefun.config import register_configs
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
from havefun.reconstruct import ReconstructionError, reconstruct

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = str(ROOT / "configs")
register_configs()


@pytest.fixture(scope="module")
def hand_subject(tmp_path_factory):
    cfg = BenchmarkConfig(kind="hand", resolution=48, supersample=1, n_train=2, n_eval=3, texture_resolution=64, noise=NoiseConfig(level=0.0))
    return generate_subject(load_model("hand"), "hand", 21, tmp_path_factory.mktemp("subj") / "hand", cfg)


def _cfg(subject_dir, out_dir, *overrides, kind="hand"):
    with initialize_config_dir(version_base="1.3", config_dir=CONFIGS):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subject_dir}", f"out_dir={out_dir}", f"subject={kind}",
                                                "preset=test", "data.shots=2", "progress=false", *overrides])
    return OmegaConf.to_object(cfg)


def _state(path):
    return torch.load(path, weights_only=False)


# ------------------------------------------------------------------ checkpoints bound to their config
def test_changed_settings_never_resume_a_stale_checkpoint(hand_subject, tmp_path, capsys):
    """The issue's probe: stop after 3 steps, re-run with loss.mask=0: the run starts over (says so)
    and ends equal to an unbroken run with loss.mask=0, not to a resumed one."""
    run = tmp_path / "run"
    reconstruct(_cfg(hand_subject, run, "stop_after=3"))
    assert _state(run / "checkpoint.pt")["step"] == 3
    capsys.readouterr()
    reconstruct(_cfg(hand_subject, run, "loss.mask=0"))
    err = capsys.readouterr().err
    assert "starting over" in err and "loss.mask 2.0 -> 0.0" in err and "resuming" not in err
    fresh = reconstruct(_cfg(hand_subject, tmp_path / "fresh", "loss.mask=0"))
    a, b = _state(run / "avatar.pt")["state_dict"], _state(fresh / "avatar.pt")["state_dict"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows = (run / "losses.csv").read_text().splitlines()
    assert len(rows) == 1 + 6 and "mask" not in rows[0].split(",")  # no stale rows of the first run


def test_finished_run_with_other_settings_is_not_kept(hand_subject, tmp_path, capsys):
    """The issue's probe: a finished out_dir re-run with data.shots=1 loss.mask=0 loss.rgb=5 used to log
    "resuming from step 6" and keep the old avatar under the new config.yaml and meta.json."""
    run = reconstruct(_cfg(hand_subject, tmp_path / "run"))
    old = _state(run / "avatar.pt")["state_dict"]
    old_meta = json.loads((run / "meta.json").read_text())
    capsys.readouterr()
    reconstruct(_cfg(hand_subject, run, "data.shots=1", "loss.mask=0", "loss.rgb=5"))
    err = capsys.readouterr().err
    assert "resuming" not in err and "starting over" in err and "removed the earlier run's checkpoint.pt, avatar.pt, meta.json" in err
    new = _state(run / "avatar.pt")["state_dict"]
    assert any(not torch.equal(old[k], new[k]) for k in old)
    meta = json.loads((run / "meta.json").read_text())
    assert meta["shots"] == 1 and meta["fingerprint"] != old_meta["fingerprint"]
    assert _state(run / "checkpoint.pt")["fingerprint"]["items"]["loss.rgb"] == 5.0


def test_same_settings_resume_and_cosmetic_keys_are_not_hashed(hand_subject, tmp_path, capsys):
    run = tmp_path / "run"
    reconstruct(_cfg(hand_subject, run, "stop_after=3"))
    capsys.readouterr()
    # device, logging, progress, tag and checkpoint cadence do not change the result: still a resume
    reconstruct(_cfg(hand_subject, run, "device=cpu", "tag=relabelled", "optim.log_every=2", "optim.checkpoint_every=2"))
    assert "resuming" in capsys.readouterr().err


def test_resume_strict_refuses_and_never_starts_over(hand_subject, tmp_path, capsys):
    run = tmp_path / "run"
    reconstruct(_cfg(hand_subject, run, "stop_after=3"))
    with pytest.raises(ReconstructionError, match=r"was made with other settings \(settings loss.rgb 1.0 -> 3.0\); resume=strict"):
        reconstruct(_cfg(hand_subject, run, "loss.rgb=3", "resume=strict"))
    assert _state(run / "checkpoint.pt")["step"] == 3  # refused: untouched
    reconstruct(_cfg(hand_subject, run, "resume=strict", "stop_after=4"))  # same settings: strict resumes
    assert _state(run / "checkpoint.pt")["step"] == 3 and "resuming" in capsys.readouterr().err
    reconstruct(_cfg(hand_subject, run, "resume=false", "stop_after=2"))  # never: starts over
    assert not (run / "checkpoint.pt").exists()  # removed, and 2 steps < checkpoint_every: none written yet
    with pytest.raises(ValueError, match="resume must be auto, strict or never"):
        reconstruct(_cfg(hand_subject, tmp_path / "x", "resume=maybe"))


def test_changed_subject_data_starts_over(hand_subject, tmp_path, capsys):
    import shutil

    subj = tmp_path / "subject"
    shutil.copytree(hand_subject, subj)
    run = tmp_path / "run"
    reconstruct(_cfg(subj, run, "stop_after=3"))
    f = subj / "train" / "0001" / "mask.png"
    f.write_bytes(f.read_bytes())  # same bytes: still the same subject
    capsys.readouterr()
    reconstruct(_cfg(subj, run, "stop_after=4"))
    assert "resuming" in capsys.readouterr().err
    shutil.copy(hand_subject / "train" / "0000" / "mask.png", f)  # another training mask
    reconstruct(_cfg(subj, run, "stop_after=4"))
    assert "the subject's data" in capsys.readouterr().err
