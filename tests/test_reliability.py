"""Issue 16, "nothing lost, nothing stale": each probe of the issue is a test here (docs/RELIABILITY.md).

Output folders (an app only replaces a folder it wrote, never an input), checkpoints bound to
their config, one-line errors naming the path and the cause, stale temporaries of killed writers.
All on the ``test`` preset and tiny subjects (seconds each).
"""

import builtins
import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from havefun.body import load_model
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
from havefun.reconstruct import ReconstructionError, reconstruct
from reconstruct_helpers import reconstruct_config as _cfg

ROOT = Path(__file__).resolve().parents[1]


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


def test_relative_subject_dir_runs_and_resumes_as_the_absolute_one(hand_subject, tmp_path, monkeypatch, capsys):
    """The workflow passes data.subject_dir=results/benchmark/SUBJECT: the fingerprint opened
    ROOT/ROOT/subject.json and every reconstruction of the workflow failed."""
    run = tmp_path / "run"
    reconstruct(_cfg(hand_subject, run, "stop_after=3"))
    monkeypatch.chdir(hand_subject.parent)
    capsys.readouterr()
    reconstruct(_cfg(hand_subject.name, run, "stop_after=4"))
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


_MODULES = {"train_prior": "guidance.train_prior"}  # apps whose module is not havefun.<app>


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


@pytest.mark.parametrize("app, given, missing", [
    ("reconstruct", ["data.subject_dir=S"], "out_dir"),
    ("reconstruct", ["data.subject_dir=S", "out_dir="], "out_dir"),
    ("reconstruct", ["data.subject_dir=S", "out_dir=null"], "out_dir"),
    ("preprocess", ["photos=ALBUM"], "out_dir"),
    ("generate", ["kind=hand", "out_dir="], "out_dir"),
    ("fit", ["preprocessed=PRE"], "subject_dir"),
    ("evaluate", ["run_dir="], "run_dir"),
    ("animate", [], "run_dir"),
    ("tables", ["table=comparison"], "out_dir"),
    ("train_prior", ["out=P.pt"], "kind"),
])
def test_missing_mandatory_argument_is_one_line_before_hydra(app, given, missing, tmp_path, monkeypatch, capsys):
    """The issue's probe: out_dir omitted gave Hydra's "error during exception formatting: AssertionError"
    and 38 lines; an empty out_dir (or null) made Hydra write its run folder into the current folder."""
    monkeypatch.chdir(tmp_path)
    code, lines = _app(_MODULES.get(app, app), *given, capsys=capsys)
    assert code == 1 and _one_error(lines, app).startswith(f"{app}: error: {missing} is required: pass {missing}=...")
    assert list(tmp_path.iterdir()) == []  # no hydra/, no log, no folder named null


@pytest.mark.parametrize("app, args, needle", [
    ("reconstruct", ["data.subject_dir=S", "out_dir=OUT", "loss.lamda_sds=0.1"],
     "reconstruct: error: Could not override 'loss.lamda_sds'. (Key 'lamda_sds' not in 'LossConfig')"),
    ("reconstruct", ["data.subject_dir=S", "out_dir=OUT", "preset=nope"],
     "reconstruct: error: In 'reconstruct': Could not find 'preset/nope' (available: default, paper, test)"),
    ("evaluate", ["run_dir=R", "chunk=abc"],
     "evaluate: error: Error merging override chunk=abc (Value 'abc' of type 'str' could not be converted to Integer)"),
    ("animate", ["run_dir=R", "resolution=[1"], "animate: error: cannot parse the override 'resolution=[1': no viable alternative"),
    ("generate", ["kind=hand", "out_dir=OUT", "idnex=3"], "generate: error: Could not override 'idnex'. (Key 'idnex' not in 'GenerateConfig')"),
    ("preprocess", ["photos=P", "out_dir=OUT", "kindd=body"], "preprocess: error: Could not override 'kindd'."),
    ("fit", ["preprocessed=P", "subject_dir=OUT", "kindd=body"], "fit: error: Could not override 'kindd'."),
    ("tables", ["table=comparison", "out_dir=OUT", "tabel=x"], "tables: error: Could not override 'tabel'."),
    ("train_prior", ["kind=hand", "out=P.pt", "stesp=3"], "train_prior: error: Could not override 'stesp'. (Key 'stesp' not in 'TrainPriorAppConfig')"),
])
def test_config_typos_are_one_line_before_any_work(app, args, needle, tmp_path, monkeypatch, capsys):
    """A key not in the schema, a value of the wrong type, an unknown preset, a bad override: Hydra printed
    them in 5 to 8 lines; now one line, before the output folder is made."""
    monkeypatch.chdir(tmp_path)
    code, lines = _app(_MODULES.get(app, app), *args, capsys=capsys)
    assert code == 1 and _one_error(lines, app).startswith(needle)
    assert list(tmp_path.iterdir()) == []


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


def test_workflow_config_strings_of_the_command_line_get_the_schema_types():
    """Snakemake reads --config 'benchmark={resolution: 64}' with YAML's BaseLoader (every nested scalar a
    string): the schema said "'64' is not of type 'integer'" for a good value, and a bad one was not
    judged by its value."""
    ns = {}
    exec((ROOT / "rules" / "validate.smk").read_text(), ns)
    schema = str(ROOT / "workflow" / "schemas" / "config.schema.yaml")
    cfg = {"preset": "test", "benchmark": {"body_subjects": "1", "hand_subjects": "0", "resolution": "64", "noise_level": "0.5"},
           "shots": ["2", "4"], "guidance": {"backend": "zero123", "checkpoint": "null"}, "tables": {}}
    ns["validate_config_schema"](cfg, schema)
    assert cfg["benchmark"] == {"body_subjects": 1, "hand_subjects": 0, "resolution": 64, "noise_level": 0.5}
    assert cfg["shots"] == [2, 4] and cfg["guidance"]["checkpoint"] is None
    cfg["benchmark"]["resolution"] = "sixty"
    with pytest.raises(ValueError, match=r"^invalid workflow config at benchmark.resolution: 'sixty' is not of type 'integer'"):
        ns["validate_config_schema"](cfg, schema)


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


_PAUSE = """\
import os
if os.environ.get("HAVEFUN_TEST_PAUSE_AFTER_CHECKPOINT"):  # this test's only: pause a job after its first checkpoint
    import time
    from pathlib import Path

    import havefun.io as io

    real = io.save_torch

    def save_torch(obj, dst):
        out = real(obj, dst)
        if Path(dst).name == "checkpoint.pt":
            Path(os.environ["HAVEFUN_TEST_PAUSE_AFTER_CHECKPOINT"]).write_text(str(os.getpid()))
            time.sleep(300)
        return out

    io.save_torch = save_torch
"""


def test_workflow_kill_9_of_snakemake_and_its_job_then_rerun(tiny_workflow, snakemake_tiny, tmp_path):
    """kill -9 of Snakemake and of the reconstruction it runs (their process group: a lost session, an OOM
    kill), once the job has written its first checkpoint: the next invocation says the folder is locked;
    after --unlock it re-runs the job, which resumes from its checkpoint, and the avatar and losses equal
    the unbroken run's bit for bit."""
    import shutil
    import signal
    import time

    wd = tmp_path / "wd"
    shutil.copytree(tiny_workflow, wd, symlinks=True)
    rel = "results/reconstruct/hand_eval_000/havefun/2shot/base"
    run = wd / rel
    good = _state(run / "avatar.pt")["state_dict"]
    good_losses = (run / "losses.csv").read_text()
    for name in ("avatar.pt", "checkpoint.pt", "meta.json"):  # the job runs again from its start
        (run / name).unlink()
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(_PAUSE)
    ready = tmp_path / "paused"
    env = snakemake_tiny.env()
    env["PYTHONPATH"] = str(hook) + os.pathsep + env["PYTHONPATH"]
    env["HAVEFUN_TEST_PAUSE_AFTER_CHECKPOINT"] = str(ready)
    p = subprocess.Popen(snakemake_tiny.cmd(wd, f"{rel}/avatar.pt"), env=env, cwd=ROOT, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 600
        while not ready.exists() and p.poll() is None and time.time() < deadline:
            time.sleep(0.2)
        assert ready.exists(), f"the job never reached its first checkpoint (snakemake exited {p.poll()})"
        os.killpg(p.pid, signal.SIGKILL)  # Snakemake, its shell and the job
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    job = int(ready.read_text())
    for _ in range(100):  # the job is gone too (a zombie until its parent, killed too, is reaped by init)
        try:
            os.kill(job, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    assert _state(run / "checkpoint.pt")["step"] == 3 and not (run / "avatar.pt").exists()
    r = snakemake_tiny.run(wd, f"{rel}/avatar.pt")
    out = r.stdout + r.stderr
    assert r.returncode != 0 and "--unlock" in out, out[-3000:]  # the killed Snakemake's lock
    r = snakemake_tiny.run(wd, "--unlock")
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    r = snakemake_tiny.run(wd, f"{rel}/avatar.pt")  # no output of the killed job exists: nothing incomplete to trust
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    log = (wd / "results/logs/reconstruct/hand_eval_000/havefun_2shot_base.log").read_text()
    assert "resuming" in log and "from step 3" in log, log[-2000:]
    new = _state(run / "avatar.pt")["state_dict"]
    for k in good:
        torch.testing.assert_close(new[k], good[k], rtol=0, atol=0, msg=k)
    assert (run / "losses.csv").read_text() == good_losses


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


# The four file-system failures of the issue in each of the three apps that write results. Each is
# made as the kernel makes it where that can be done without root or a mount:
#   ENOSPC  the artifact's temporary is opened on /dev/full (every write to it fails with ENOSPC, as
#           on a full disk; ffmpeg gets a link to it) and statvfs reports no free block there;
#   EROFS   the rename that commits the artifact fails with EROFS (a disk remounted read-only mid-run);
#   EACCES  the output folder is not writable: chmod 0555 where that binds (not root), else creating
#           or opening a file for writing there fails with EACCES (os.open, open);
#   EEXIST  a file is in the way of the output folder (real).
# The message is one line naming the path and the cause, and the earlier result in the folder stays,
# all of it: evaluate and animate replace their folder as a whole (the earlier files are given
# distinct contents first, so that a file rewritten before the failure would show).
_ANIMATE = ["motions=[]", "turntable=true", "turntable_frames=4", "export=false", "resolution=32"]
_FULL = {"reconstruct": "checkpoint.pt", "evaluate": "metrics.json", "animate": "turntable.mp4"}  # torch, json, ffmpeg
_ROFS = {"reconstruct": "config.yaml", "evaluate": "metrics.json", "animate": "animate.json"}  # the first, the last, the last


@pytest.fixture(scope="module")
def earlier(hand_subject, hand_run, tmp_path_factory):
    """A good earlier result per app: a reconstruction stopped at its step-3 checkpoint, an evaluation, an animation."""
    root = tmp_path_factory.mktemp("earlier")
    reconstruct(_cfg(hand_subject, root / "reconstruct", "stop_after=3"))
    for app, extra in (("evaluate", []), ("animate", _ANIMATE)):
        code, _ = _app(app, f"run_dir={hand_run}", f"out_dir={root / app}", *extra)
        assert code == 0, app
    return root


def _under(p, root) -> bool:
    return Path(os.path.abspath(os.fsdecode(p))).is_relative_to(root)


def _is_temp_of(p, target: Path) -> bool:
    """``p`` is the atomic writer's temporary of ``target``'s name (in the folder or in its temporary twin)."""
    return Path(os.fsdecode(p)).name == f".{target.stem}.{os.getpid()}.tmp{target.suffix}"


def _inject(fault, app, out, monkeypatch):
    """Make the fault happen under ``out`` (or its temporary twin beside it); returns (the path the
    message must name, the cause)."""
    import imageio.v2

    import havefun.io.atomic as A

    where = out.parent  # out and the temporary folder that replaces it
    if fault == "ENOSPC":
        target = out / _FULL[app]
        real_open, real_writer, real_statvfs = builtins.open, imageio.v2.get_writer, os.statvfs

        def open_(file, mode="r", *a, **k):
            if isinstance(file, (str, os.PathLike)) and set(mode) & set("wax+") and _under(file, where) and _is_temp_of(file, target):
                return real_open("/dev/full", mode.replace("x", "w"), *a, **k)
            return real_open(file, mode, *a, **k)

        def get_writer(uri, *a, **k):  # ffmpeg opens the file itself
            if _under(uri, where) and _is_temp_of(uri, target):
                Path(uri).symlink_to("/dev/full")
            return real_writer(uri, *a, **k)

        def statvfs(p):
            st = real_statvfs(p)
            if not _under(p, where):
                return st
            v = list(st)
            v[3] = v[4] = 0  # f_bfree, f_bavail
            return os.statvfs_result(v)

        monkeypatch.setattr(builtins, "open", open_)
        monkeypatch.setattr(imageio.v2, "get_writer", get_writer)
        monkeypatch.setattr(os, "statvfs", statvfs)
        return target, os.strerror(errno.ENOSPC)
    if fault == "EROFS":
        target = out / _ROFS[app]
        real = os.replace

        def replace(src, dst, **kw):
            if _under(dst, where) and Path(os.fsdecode(dst)).name == target.name:
                raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(src))
            return real(src, dst, **kw)

        monkeypatch.setattr(A.os, "replace", replace)
        return target, os.strerror(errno.EROFS)
    if fault == "EACCES":
        if os.geteuid() != 0:
            out.chmod(0o555)
        else:
            real, real_builtin = os.open, builtins.open

            def os_open(p, flags, *a, **k):
                if flags & os.O_CREAT and _under(p, where):
                    raise OSError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(p))
                return real(p, flags, *a, **k)

            def open_(file, mode="r", *a, **k):  # Hydra's hydra/*.yaml and log, PIL, json...
                if isinstance(file, (str, bytes, os.PathLike)) and set(mode) & set("wax+") and _under(file, where):
                    raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(file))
                return real_builtin(file, mode, *a, **k)

            monkeypatch.setattr(A.os, "open", os_open)
            monkeypatch.setattr(builtins, "open", open_)
        return out, os.strerror(errno.EACCES)
    raise AssertionError(fault)


@pytest.mark.parametrize("fault", ["ENOSPC", "EROFS", "EACCES", "EEXIST"])
@pytest.mark.parametrize("app", ["reconstruct", "evaluate", "animate"])
def test_write_failure_is_one_line_and_keeps_the_earlier_result(app, fault, earlier, hand_subject, hand_run, tmp_path, monkeypatch, capsys):
    """Disk full, read-only, no permission, a file in the way, in reconstruct, evaluate and animate: one line
    naming the path and the cause (a full disk showed only "enforce fail at inline_container.cc:672
    unexpected pos"; ffmpeg's full disk passed as success with an empty video)."""
    import shutil

    args = {"reconstruct": [f"data.subject_dir={hand_subject}", "subject=hand", "preset=test", "data.shots=2", "progress=false"],
            "evaluate": [f"run_dir={hand_run}"], "animate": [f"run_dir={hand_run}", *_ANIMATE]}[app]
    if fault == "EEXIST":
        (tmp_path / "file").write_text("")
        out = tmp_path / "file" / app
        code, lines = _app(app, *args, f"out_dir={out}", capsys=capsys)
        assert code == 1 and _one_error(lines, app) == f"{app}: error: cannot write {out}: {tmp_path / 'file'} is a file, not a folder"
        assert (tmp_path / "file").read_text() == ""
        return
    out = tmp_path / "results" / app
    shutil.copytree(earlier / app, out)
    if app != "reconstruct":  # distinct earlier contents: a file the failed run rewrote would show
        for p in out.iterdir():
            if p.is_file():
                p.write_bytes(b"earlier " + p.read_bytes())

    def result():  # hydra/, the log and the new run's config.yaml (out_dir, stop_after) are not the result
        return {p: b for p, b in _tree(out) if not p.startswith("hydra") and not p.endswith(".log") and p != "config.yaml"}

    before = result()
    path, cause = _inject(fault, app, out, monkeypatch)
    try:
        code, lines = _app(app, *args, f"out_dir={out}", capsys=capsys)
    finally:
        out.chmod(0o755)
    assert code == 1 and _one_error(lines, app) == f"{app}: error: cannot write {path}: {cause}"
    assert result() == before  # the earlier result as it was
    assert sorted(p.name for p in out.parent.iterdir()) == [app]  # no temporary left beside it
    if app == "reconstruct":
        assert _state(out / "checkpoint.pt")["step"] == 3


def test_device_cuda_without_cuda_is_one_line(hand_run, capsys):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    for app in ("evaluate", "animate"):  # ReconstructionError was not caught: a traceback
        code, lines = _app(app, f"run_dir={hand_run}", "device=cuda", capsys=capsys)
        assert code == 1 and "device=cuda requested but CUDA is not available" in _one_error(lines, app)
    assert not (hand_run / "eval").exists() and not (hand_run / "animate").exists()


def test_stale_temporaries_of_a_killed_animation_are_removed_when_the_job_starts(hand_run, tmp_path, capsys):
    """The issue's probe: a killed animation left `.<name>.<pid>.tmp.mp4` behind after the successful re-run."""
    out = tmp_path / "animate"
    out.mkdir()
    dead = _dead_pid()
    stale = [out / f".turntable.{dead}.tmp.mp4", out / f".animate.{dead}.tmp.json", out / f".write_check.{dead}.tmp"]
    for p in stale:
        p.write_bytes(b"half")
    (out / f".avatar.{dead}.tmp").mkdir()  # a folder temporary (atomic_dir)
    code, lines = _app("animate", f"run_dir={hand_run}", f"out_dir={out}", *_ANIMATE, capsys=capsys)
    assert code == 0, lines
    assert sorted(p.name for p in out.iterdir()) == ["animate.json", "turntable.mp4"]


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


def test_missing_prior_hint_names_the_body_for_a_body(body_subject, tmp_path, capsys):
    """The issue's probe: the hint said "hand" even for a body."""
    missing = tmp_path / "none.pt"
    code, lines = _app("reconstruct", f"data.subject_dir={body_subject}", "subject=body", "preset=test", "data.shots=1", "progress=false",
                       "guidance=own", f"guidance.checkpoint={missing}", f"out_dir={tmp_path / 'run'}", capsys=capsys)
    msg = _one_error(lines, "reconstruct")
    assert code == 1 and msg.endswith(f"(train one: python -m havefun.guidance.train_prior kind=body out={missing})"), msg


# ------------------------------------------------------------------ kill -9 and determinism
def test_kill_9_mid_run_then_rerun_equals_an_unbroken_run(hand_subject, hand_run, tmp_path):
    """SIGKILL (no handler runs) of a reconstruction once its first checkpoint is written: the re-run
    resumes from it and ends bit for bit equal to the unbroken run (same settings, same machine)."""
    import signal

    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    # the same settings as hand_run, as `python -m havefun.reconstruct`, with a pause after each
    # checkpoint write so that the kill lands mid-run, between two checkpoints
    wrapper = tmp_path / "slow.py"
    wrapper.write_text(
        "import runpy, sys, time\n"
        "import havefun.io as io\n"
        "real = io.save_torch\n"
        "def slow(obj, dst):\n"
        "    out = real(obj, dst)\n"
        "    if str(dst).endswith('checkpoint.pt'):\n"
        "        print('checkpoint', flush=True)\n"
        "        time.sleep(120)\n"
        "    return out\n"
        "io.save_torch = slow\n"
        "sys.argv = ['havefun.reconstruct', *sys.argv[1:]]\n"
        "runpy.run_module('havefun.reconstruct', run_name='__main__', alter_sys=True)\n"
    )
    args = [f"data.subject_dir={hand_subject}", f"out_dir={run}", "subject=hand", "preset=test", "data.shots=2", "progress=false"]
    log = tmp_path / "stderr.log"
    with open(log, "w") as err:
        p = subprocess.Popen([sys.executable, str(wrapper), *args], stdout=subprocess.PIPE, stderr=err, text=True, env=env, cwd=ROOT)
    try:
        line = None
        while line != "":  # "" at EOF: the child ended before its first checkpoint
            line = p.stdout.readline()
            if line.strip() == "checkpoint":
                break
        assert line.strip() == "checkpoint", log.read_text()[-3000:]
        p.send_signal(signal.SIGKILL)
        assert p.wait(timeout=60) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stdout.close()
    assert _state(run / "checkpoint.pt")["step"] == 3 and not (run / "avatar.pt").exists()
    reconstruct(_cfg(hand_subject, run))
    a, b = _state(hand_run / "avatar.pt")["state_dict"], _state(run / "avatar.pt")["state_dict"]
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=0, msg=k)
    assert (run / "losses.csv").read_text() == (hand_run / "losses.csv").read_text()
