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


# ------------------------------------------------------------------ an app only replaces a folder it wrote
def _app(module, *args, capsys=None):
    """``python -m havefun.<module> ARGS`` in this process (Hydra parses sys.argv): (exit code, stderr lines)."""
    import runpy
    import warnings

    from hydra.core.global_hydra import GlobalHydra

    old = sys.argv
    sys.argv = [f"havefun.{module}", *map(str, args)]
    code = 0
    try:
        GlobalHydra.instance().clear()
        warnings.filterwarnings("ignore", message=".*found in sys.modules after import of package", category=RuntimeWarning)
        runpy.run_module(f"havefun.{module}", run_name="__main__", alter_sys=True)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = old
        GlobalHydra.instance().clear()
    err = capsys.readouterr().err if capsys is not None else ""
    return code, [ln for ln in err.splitlines() if ln.strip()]


def _one_error(lines, app):
    errs = [ln for ln in lines if ln.startswith(f"{app}: error:")]
    assert len(errs) == 1 and not any("Traceback" in ln for ln in lines), lines
    return errs[0]


@pytest.fixture()
def album(tmp_path):
    """A folder of photos and an unrelated file beside it."""
    import numpy as np
    import PIL.Image

    a = tmp_path / "photos" / "album"
    a.mkdir(parents=True)
    PIL.Image.fromarray(np.full((32, 32, 3), 200, np.uint8)).save(a / "me.jpg")
    (tmp_path / "photos" / "notes.txt").write_text("unrelated")
    return a


def _tree(root):
    return sorted((str(p.relative_to(root)), p.read_bytes() if p.is_file() else None) for p in root.rglob("*"))


@pytest.mark.parametrize("where", ["album", "parent", "inside"])
def test_preprocess_never_writes_over_its_photos(album, where, capsys):
    """The issue's probes: out_dir=ALBUM deleted the photos; out_dir = the folder above the album
    deleted the album and the file beside it; both exited 0."""
    before = _tree(album.parent)
    out = {"album": album, "parent": album.parent, "inside": album / "pre"}[where]
    code, lines = _app("preprocess", f"photos={album}", f"out_dir={out}", "kind=body", capsys=capsys)
    assert code == 1
    msg = _one_error(lines, "preprocess")
    assert {"album": "is the input photos=", "parent": "contains the input photos=", "inside": "lies inside the input photos="}[where] in msg
    assert _tree(album.parent) == before


def test_failing_album_keeps_the_earlier_good_result(tmp_path):
    """The issue's probe: a re-run of a failing album replaced a good result with an empty one."""
    from havefun.data.photos import AlbumError, PreprocessConfig, preprocess_album

    out = tmp_path / "pre"
    (out / "images" / "me").mkdir(parents=True)
    (out / "images" / "me" / "rgb.png").write_bytes(b"good")
    good = {"kind": "body", "ok": ["me"], "failed": {}, "config": {"min_images": 1}, "images": []}
    (out / "preprocess.json").write_text(json.dumps(good))
    before = _tree(out)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.jpg").write_bytes(b"junk")
    with pytest.raises(AlbumError, match=r"(?s)only 0 of 1 photos are usable.*the earlier preprocessed album in .*pre is kept"):
        preprocess_album(bad, out, PreprocessConfig(kind="body"), progress=False)
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "pre"]  # no temporary left


def test_generate_replaces_only_a_subject(tmp_path, capsys):
    """The issue's probe: generate out_dir=SOME_FOLDER deleted the folder's contents (overwrite=true by default)."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("years of work")
    code, lines = _app("generate", "kind=hand", f"out_dir={folder}", capsys=capsys)
    assert code == 1
    assert "holds files generate did not write (thesis.tex; no subject.json)" in _one_error(lines, "generate")
    assert (folder / "thesis.tex").read_text() == "years of work"


def test_fit_refuses_its_input_as_output(tmp_path, capsys):
    pre = tmp_path / "pre"
    pre.mkdir()
    (pre / "preprocess.json").write_text("{}")
    code, lines = _app("fit", f"preprocessed={pre}", f"subject_dir={pre}", "kind=body", capsys=capsys)
    assert code == 1 and "subject_dir=" in _one_error(lines, "fit") and "is the input preprocessed=" in lines[-1]
    code, lines = _app("fit", f"preprocessed={pre}", f"subject_dir={pre}/subject", "kind=body", capsys=capsys)
    assert code == 1 and "lies inside the input preprocessed=" in _one_error(lines, "fit")
    assert sorted(p.name for p in pre.iterdir()) == ["preprocess.json"]


def test_reconstruct_out_dir_checks(hand_subject, tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "config.yaml").write_text("mine: true\n")
    (foreign / "data.csv").write_text("1,2\n")
    code, lines = _app("reconstruct", f"data.subject_dir={hand_subject}", f"out_dir={foreign}", "subject=hand", "preset=test",
                       "data.shots=2", "progress=false", capsys=capsys)
    assert code == 1 and "holds files reconstruct did not write (data.csv" in _one_error(lines, "reconstruct")
    assert (foreign / "config.yaml").read_text() == "mine: true\n"
    with pytest.raises(ValueError, match="lies inside the input data.subject_dir="):
        reconstruct(_cfg(hand_subject, hand_subject / "run"))
    # out_dir omitted: one line before Hydra (was "error during exception formatting" and 38 lines)
    code, lines = _app("reconstruct", f"data.subject_dir={hand_subject}", capsys=capsys)
    assert code == 1 and _one_error(lines, "reconstruct").startswith("reconstruct: error: out_dir is required")
    # a file in the way of out_dir (EEXIST / ENOTDIR), before Hydra makes its run folder there
    (tmp_path / "file").write_text("")
    code, lines = _app("reconstruct", f"data.subject_dir={hand_subject}", f"out_dir={tmp_path / 'file' / 'run'}", capsys=capsys)
    assert code == 1 and _one_error(lines, "reconstruct") == \
        f"reconstruct: error: cannot write {tmp_path / 'file' / 'run'}: {tmp_path / 'file'} is a file, not a folder"


# ------------------------------------------------------------------ the workflow
def test_workflow_config_errors_are_one_line_at_dag_time(snakemake_tiny, tmp_path):
    """Typos inside the *_overrides lists fail `snakemake -n` (they used to pass it and fail in the job's
    log); a schema error names its key in one line instead of ~200 lines of schema."""
    cases = [
        ('reconstruct_overrides=["loss.lamda_sds=0.1"]',
         "config reconstruct_overrides: the override 'loss.lamda_sds=0.1' does not fit python -m havefun.reconstruct: "
         "Could not override 'loss.lamda_sds'. (Key 'lamda_sds' not in 'LossConfig')"),
        ('animate_overrides=["resolution=32", "frame_stepp=8"]', "config animate_overrides: the override 'frame_stepp=8' does not fit"),
        ("benchmark={body_subjects: 1, hand_subjects: 1, resolution: 8}",
         "invalid workflow config at benchmark.resolution: 8 is less than the minimum of 16"),
    ]
    for arg, needle in cases:
        r = snakemake_tiny.run(tmp_path, "-n", "--config", arg, timeout=600)
        out = r.stdout + r.stderr
        assert r.returncode != 0 and needle in out, out[-3000:]
        assert len(out.splitlines()) < 15, out  # no schema dump, no long traceback


def test_workflow_rerun_on_changed_params_starts_over(tiny_workflow, snakemake_tiny, tmp_path):
    """The issue's probe: --config 'reconstruct_overrides=["loss.mask=0"]' re-ran the job ("Params have
    changed"), the job resumed from the old checkpoint and the old avatar went into the tables under mask: 0."""
    import shutil

    wd = tmp_path / "wd"
    shutil.copytree(tiny_workflow, wd, symlinks=True)
    run = "results/reconstruct/hand_eval_000/havefun/2shot/base"
    before = _state(wd / run / "checkpoint.pt")
    assert before["step"] == before["fingerprint"]["items"]["optim.iterations"]  # a finished run
    r = snakemake_tiny.run(wd, f"{run}/avatar.pt", "--config", 'reconstruct_overrides=["loss.mask=0"]', "--rerun-triggers", "params")
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    log = (wd / "results/logs/reconstruct/hand_eval_000/havefun_2shot_base.log").read_text()
    assert "starting over" in log and "loss.mask" in log and "resuming" not in log
    after = _state(wd / run / "checkpoint.pt")
    assert after["fingerprint"]["items"]["loss.mask"] == 0.0 and after["fingerprint"]["config"] != before["fingerprint"]["config"]
    meta = json.loads((wd / run / "meta.json").read_text())
    assert meta["fingerprint"]["config"] == after["fingerprint"]["config"]


# ------------------------------------------------------------------ one line naming the path and the cause
@pytest.fixture(scope="module")
def hand_run(hand_subject, tmp_path_factory):
    return reconstruct(_cfg(hand_subject, tmp_path_factory.mktemp("run") / "run"))


@pytest.fixture(scope="module")
def body_subject(tmp_path_factory):
    cfg = BenchmarkConfig(kind="body", resolution=48, supersample=1, n_train=1, n_eval=1, texture_resolution=64, noise=NoiseConfig(level=0.0))
    return generate_subject(load_model("body"), "body", 23, tmp_path_factory.mktemp("subj") / "body", cfg)


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_evaluate_user_errors_are_one_line(hand_run, body_subject, tmp_path, capsys):
    cases = [
        (["chunk=0"], "evaluate: error: chunk (views rendered per call) must be >= 1, got 0"),  # was "range() arg 3 must not be zero"
        ([f"subject_dir={body_subject}"], f"evaluate: error: the avatar in {hand_run} is a hand avatar of the 'anny-hand' model, "
                                          f"but the subject at {body_subject} is a body"),  # was a shape error about J=21
        ([f"out_dir={hand_run}"], f"evaluate: error: out_dir={hand_run} is the input run_dir={hand_run}"),
        ([f"subject_dir={body_subject}", f"out_dir={body_subject}/eval"], "lies inside the input subject_dir="),
    ]
    if not torch.cuda.is_available():  # ReconstructionError was not caught: a traceback
        cases.append((["device=cuda"], "evaluate: error: device=cuda requested but CUDA is not available"))
    for args, needle in cases:
        code, lines = _app("evaluate", f"run_dir={hand_run}", f"out_dir={tmp_path / 'eval'}", *args, capsys=capsys)
        assert code == 1 and needle in _one_error(lines, "evaluate"), lines
    code, lines = _app("evaluate", capsys=capsys)
    assert code == 1 and _one_error(lines, "evaluate").startswith("evaluate: error: run_dir is required")


def test_write_failures_in_reconstruct_evaluate_animate(hand_subject, hand_run, tmp_path, monkeypatch, capsys):
    """Disk full, read-only, file in the way: one line naming the path (a full disk showed only
    "enforce fail at inline_container.cc:672 unexpected pos"); the earlier result stays."""
    import havefun.io.atomic as A

    real_save = torch.save

    def full(obj, f, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", full)
    run = tmp_path / "run"
    code, lines = _app("reconstruct", f"data.subject_dir={hand_subject}", f"out_dir={run}", "subject=hand", "preset=test", "data.shots=2",
                       "progress=false", capsys=capsys)
    assert code == 1 and _one_error(lines, "reconstruct") == f"reconstruct: error: cannot write {run / 'checkpoint.pt'}: No space left on device"
    assert not list(run.glob(".*tmp*"))
    monkeypatch.setattr(torch, "save", real_save)

    real_replace = os.replace

    def read_only(src, dst):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(src))

    monkeypatch.setattr(A.os, "replace", read_only)
    code, lines = _app("evaluate", f"run_dir={hand_run}", f"out_dir={tmp_path / 'eval'}", capsys=capsys)
    assert code == 1 and _one_error(lines, "evaluate") == f"evaluate: error: cannot write {tmp_path / 'eval' / 'eval_grid.png'}: Read-only file system"
    out = tmp_path / "animate"
    out.mkdir()
    stale = out / f".walk.{_dead_pid()}.tmp.mp4"  # left by a killed animation
    stale.write_bytes(b"half")
    code, lines = _app("animate", f"run_dir={hand_run}", f"out_dir={out}", "motions=[]", "turntable=false", "export=false", "resolution=32",
                       capsys=capsys)
    assert code == 1 and _one_error(lines, "animate") == f"animate: error: cannot write {out / 'animate.json'}: Read-only file system"
    assert not stale.exists()  # removed when the job started
    monkeypatch.setattr(A.os, "replace", real_replace)
    (tmp_path / "file").write_text("")
    code, lines = _app("animate", f"run_dir={hand_run}", f"out_dir={tmp_path / 'file' / 'animate'}", "motions=[]", "turntable=false",
                       "export=false", capsys=capsys)
    assert code == 1 and "file is a file, not a folder" in _one_error(lines, "animate")
    if not torch.cuda.is_available():
        code, lines = _app("animate", f"run_dir={hand_run}", "device=cuda", capsys=capsys)
        assert code == 1 and "device=cuda requested but CUDA is not available" in _one_error(lines, "animate")


def test_bad_prior_checkpoint_is_one_line_with_the_right_hint(hand_subject, tmp_path, capsys):
    garbage = tmp_path / "prior.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    base = [f"data.subject_dir={hand_subject}", "subject=hand", "preset=test", "data.shots=2", "progress=false", "guidance=own"]
    code, lines = _app("reconstruct", *base, f"out_dir={tmp_path / 'a'}", f"guidance.checkpoint={garbage}", capsys=capsys)
    msg = _one_error(lines, "reconstruct")  # was an UnpicklingError traceback
    assert code == 1 and f"'{garbage}' is not a readable checkpoint" in msg
    assert f"train one: python -m havefun.guidance.train_prior kind=hand out={garbage}" in msg
    missing = tmp_path / "none.pt"
    code, lines = _app("reconstruct", *base, f"out_dir={tmp_path / 'b'}", f"guidance.checkpoint={missing}", capsys=capsys)
    msg = _one_error(lines, "reconstruct")  # was "train_prior --kind hand --out PATH", wrong syntax and kind
    assert code == 1 and f"python -m havefun.guidance.train_prior kind=hand out={missing}" in msg
