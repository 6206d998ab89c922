"""SIGTERM (what SLURM sends on scancel or a time limit) while an artifact is being written: the
destination is never half-written, and with exit_on_sigterm the temporary is removed too."""

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent("""
    import sys, time
    from havefun.io import atomic_dir, atomic_path, exit_on_sigterm
    if sys.argv[3] == "handler":
        assert exit_on_sigterm()
    dst = sys.argv[1]
    if sys.argv[2] == "file":
        with atomic_path(dst) as tmp:
            tmp.write_text("half")
            print("writing", flush=True)
            time.sleep(60)
    else:
        with atomic_dir(dst) as tmp:
            (tmp / "part.txt").write_text("half")
            print("writing", flush=True)
            time.sleep(60)
""")


def _terminate_mid_write(dst: Path, kind: str, mode: str) -> int:
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(dst), kind, mode], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert p.stdout.readline().strip() == "writing"
        p.send_signal(signal.SIGTERM)
        return p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.parametrize("kind", ["file", "dir"])
def test_sigterm_mid_write_leaves_neither_artifact_nor_temporary(tmp_path, kind):
    dst = tmp_path / ("out.json" if kind == "file" else "subject")
    rc = _terminate_mid_write(dst, kind, "handler")
    assert rc == 128 + signal.SIGTERM  # SystemExit(143): the exit status of a SIGTERM'd shell job
    assert not dst.exists()
    assert list(tmp_path.iterdir()) == []  # the temporary is gone too


def test_without_the_handler_the_temporary_stays_but_the_artifact_is_never_half_written(tmp_path):
    # why the apps install exit_on_sigterm: Python's default SIGTERM action skips `finally`
    dst = tmp_path / "out.json"
    rc = _terminate_mid_write(dst, "file", "default")
    assert rc == -signal.SIGTERM
    assert not dst.exists()
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".out.") and ".tmp" in left[0]


def test_exit_on_sigterm_keeps_a_handler_someone_else_installed():
    from havefun.io import exit_on_sigterm

    def mine(signum, frame):
        pass

    old = signal.signal(signal.SIGTERM, mine)
    try:
        assert exit_on_sigterm() is False
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, old)
