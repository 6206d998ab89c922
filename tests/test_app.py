"""The apps' runner (havefun/app.py) as every app uses it: SIGTERM mid-work ends with status 143 and no
temporary, a user error is one line and status 1, Hydra's job keeps the app's name, and ``device=``."""

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

# module, the function its main() calls with the config object, a command line that passes the checks before Hydra
APPS = [
    ("havefun.reconstruct", "reconstruct", ["data.subject_dir=S", "out_dir={tmp}/run", "subject=hand"]),
    ("havefun.evaluate", "evaluate", ["run_dir=R"]),
    ("havefun.animate", "animate", ["run_dir=R"]),
    ("havefun.fit", "run", ["preprocessed=P", "subject_dir=S", "kind=body"]),
    ("havefun.preprocess", "run", ["photos=P", "out_dir=O", "kind=body"]),
    ("havefun.generate", "generate", ["kind=hand", "out_dir=O"]),
    ("havefun.tables", "write_table", ["table=comparison", "out_dir=O"]),
    ("havefun.guidance.train_prior", "run_app", ["kind=hand", "out=P.pt"]),
]

# the app's real main(), with its work replaced by a writer that is stopped mid-write (or fails)
DRIVER = textwrap.dedent("""
    import importlib, sys, time
    from havefun.io import atomic_path

    module, work, mode, dst, *args = sys.argv[1:]
    app = importlib.import_module(module)

    def stand_in(cfg, *a, **k):
        from hydra.core.hydra_config import HydraConfig

        print("job", HydraConfig.get().job.name, type(cfg).__name__, flush=True)
        if mode == "raise":
            raise ValueError("the stand-in refuses\\nin two lines")
        with atomic_path(dst) as tmp:
            tmp.write_text("half")
            print("writing", flush=True)
            time.sleep(60)

    setattr(app, work, stand_in)
    sys.argv = [module, *args]
    app.main()
""")


def _start(tmp_path, module, work, mode, args):
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "HOME": str(Path.home())}
    out = tmp_path / "out"
    out.mkdir()
    argv = [a.format(tmp=tmp_path) for a in args]
    return subprocess.Popen([sys.executable, "-c", DRIVER, module, work, mode, str(out / "artifact.json"), *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path), out


@pytest.mark.parametrize("module, work, args", APPS, ids=[a[0].rsplit(".", 1)[1] for a in APPS])
def test_sigterm_mid_work_exits_143_and_leaves_no_temporary(tmp_path, module, work, args):
    """Every app installs the SIGTERM handler (fit and preprocess did not): scancel mid-write removes the temporary."""
    p, out = _start(tmp_path, module, work, "write", args)
    try:
        job = p.stdout.readline().split()
        line = p.stdout.readline().strip()
        assert line == "writing", p.stderr.read()[-2000:] if p.poll() is not None else line
        p.send_signal(signal.SIGTERM)
        rc = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 128 + signal.SIGTERM
    assert list(out.iterdir()) == []  # neither the artifact nor its temporary
    app = module.rsplit(".", 1)[1]
    schema = {"reconstruct": "ReconstructConfig", "evaluate": "EvaluateConfig", "animate": "AnimateConfig", "fit": "FitAppConfig",
              "preprocess": "PreprocessAppConfig", "generate": "GenerateConfig", "tables": "TablesConfig",
              "train_prior": "TrainPriorAppConfig"}[app]
    assert job == ["job", app, schema]  # Hydra's job (its log file, reconstruct.log) keeps the app's name


@pytest.mark.parametrize("module, work, args", [APPS[3], APPS[6]], ids=["fit", "tables"])
def test_user_error_is_one_line_and_status_1(tmp_path, module, work, args):
    p, _ = _start(tmp_path, module, work, "raise", args)
    stdout, stderr = p.communicate(timeout=120)
    app = module.rsplit(".", 1)[1]
    assert p.returncode == 1, stderr[-2000:]
    assert stderr.startswith(f"{app}: error: the stand-in refuses\n") and "Traceback" not in stderr


def test_resolve_device():
    from havefun.app import DeviceError, resolve_device

    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(DeviceError, match=r"^device=cuda:1 requested but CUDA is not available$"):
            resolve_device("cuda:1")


def test_schemas_are_registered_on_import():
    """hydra.compose works after importing an app (the decorator registers its schema)."""
    from hydra import compose, initialize_config_dir

    import havefun.guidance.train_prior  # noqa: F401 - registered train_prior_schema only inside main() before
    from havefun.app import CONFIGS

    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIGS)):
        assert compose("train_prior", overrides=["kind=hand", "out=p.pt"]).steps is None


@pytest.mark.parametrize("kind, preset, mask, lap, residual, lr_deform", [
    ("hand", "default", 0.25, 1.0, 100.0, 0.0), ("body", "default", 0.5, 1.0, 10.0, 0.002),  # the CPU default's (preset_kind/default_*)
    ("hand", "paper", 2.0, 1.0, 10.0, 0.002), ("body", "paper", 2.0, 0.0, 0.0, 0.002),        # the paper preset keeps the subject's
])
def test_per_kind_loss_weights_of_the_presets(kind, preset, mask, lap, residual, lr_deform):
    """The CPU default's loss weights chosen on val live in configs/preset_kind/default_<kind>.yaml and
    reach a composed reconstruction config; the paper preset composes the paper's (configs/subject/)."""
    from hydra import compose, initialize_config_dir

    from havefun.app import CONFIGS
    from havefun.config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONFIGS)):
        cfg = compose("reconstruct", overrides=["data.subject_dir=S", "out_dir=O", f"subject={kind}", f"preset={preset}"])
    assert (cfg.loss.mask, cfg.loss.lap, cfg.loss.sdf_residual, cfg.optim.lr_deform) == (mask, lap, residual, lr_deform)
