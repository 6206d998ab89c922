"""The `photos` Snakemake target: a user's album (here: two of the project's hand renders) through
preprocess -> fit -> reconstruct, from the config, on the tiny test preset; a bad `photos` entry is
rejected by the schema."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _snakemake(workdir, configfile, *args):
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "workflow" / "Snakefile"), "-d", str(workdir),
           "--configfile", str(configfile), "--cores", "1", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)


@pytest.mark.slow
def test_photos_target_runs_the_chain(mediapipe_python, rendered_hand, tmp_path):
    subject, bcfg = rendered_hand
    album = tmp_path / "my_hand"
    album.mkdir()
    for i in range(2):
        shutil.copy(subject / "train" / f"{i:04d}" / "rgb.png", album / f"{i:04d}.png")
    (album / "broken.jpg").write_bytes(b"junk")  # reported, the others go on
    wd = tmp_path / "wf"
    wd.mkdir()
    base = (ROOT / ".test" / "config.yaml").read_text()
    cfg = tmp_path / "config.yaml"
    cfg.write_text(base + f"photos: {{dir: '{album}', kind: hand, shots: 2, resolution: 128, fov_deg: {bcfg.fov_y_deg}, animate: false}}\n")
    r = _snakemake(wd, cfg, "photos")
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    out = wd / "results" / "photos" / "my_hand"
    assert (out / "subject" / "subject.json").is_file() and (out / "reconstruct" / "avatar.pt").is_file()
    assert "broken.jpg: unreadable photo" in (wd / "results" / "logs" / "preprocess_photos" / "my_hand.log").read_text()
    r = _snakemake(wd, cfg, "photos", "-n")
    assert r.returncode == 0 and "Nothing to be done" in (r.stdout + r.stderr)
    # a typo in the photos entry is rejected by the schema before any work
    bad = tmp_path / "bad.yaml"
    bad.write_text(base + f"photos: {{dir: '{album}', kind: person}}\n")
    r = _snakemake(wd, bad, "photos", "-n")
    assert r.returncode != 0 and "person" in (r.stdout + r.stderr)
    r = _snakemake(wd, ROOT / ".test" / "config.yaml", "photos", "-n")
    assert r.returncode != 0 and "needs a `photos:" in (r.stdout + r.stderr)
