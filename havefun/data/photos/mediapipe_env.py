"""The MediaPipe environment: a separate virtual environment for ``mediapipe==0.10.21``.

``mediapipe==0.10.21`` is the last release whose wheel bundles the legacy "solutions" models this
project uses (BlazePose detector + full landmark model with its segmentation head, the palm detector
and hand landmark model, the selfie-segmentation and face-detection models; DESIGN.md). It pins
``numpy<2`` and ``protobuf<5``, which the main environment (numpy 2) cannot take. So HaveFun creates
a small virtual environment of its own and runs :mod:`havefun.data.photos._mediapipe_worker` in it as a
subprocess; the two sides exchange plain files (PNG in, JSON + NPZ out).

``python -m havefun.data.photos.mediapipe_env`` creates it ahead of time (the preprocessing does it on first
use); ``--print-python`` prints its interpreter, ``--force`` rebuilds it.

What is installed (pip only, from PyPI): ``mediapipe==0.10.21`` **without its declared
dependencies** (they include jax, jaxlib, sounddevice, sentencepiece and the non-headless OpenCV,
none of which the solutions need, ~250 MB), then only what the solutions import:
:data:`REQUIREMENTS`. Measured on the 2-core development machine with a warm pip cache: ~15 s; with
an empty pip cache (PIP_NO_CACHE_DIR=1, ~110 MB of downloads): ~15 s as well. The environment takes
~430 MB on disk.

Location: ``$HAVEFUN_MEDIAPIPE_VENV`` if set, else ``<HAVEFUN_CACHE_DIR or ~/.cache/havefun>/
mediapipe-venv-0.10.21-py3XY``. It is built in a temporary sibling folder and renamed into place,
under a file lock, so a crashed or concurrent build never leaves a half-made environment in use; a
``havefun-env.json`` inside records what was installed, and a change of :data:`REQUIREMENTS`
rebuilds it.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Optional

from havefun.body.anny_model import default_cache_dir
from havefun.io.atomic import atomic_dir

__all__ = [
    "MEDIAPIPE_VERSION",
    "REQUIREMENTS",
    "SUPPORTED_PYTHONS",
    "MediapipeEnvError",
    "env_dir",
    "env_python",
    "ensure_env",
    "env_is_ready",
    "main",
]

MEDIAPIPE_VERSION = "0.10.21"
REQUIREMENTS = (
    "numpy>=1.24,<2",
    "protobuf>=4.25.3,<5",
    "absl-py>=1.0",
    "attrs>=19.1.0",
    "flatbuffers>=2.0",
    "opencv-contrib-python-headless>=4.8,<4.12",  # 4.12 needs numpy 2
    "matplotlib>=3.5",  # imported by mediapipe.python.solutions.drawing_utils
)
"""What the mediapipe solutions import, installed next to ``mediapipe`` (which goes in ``--no-deps``)."""
SUPPORTED_PYTHONS = ((3, 9), (3, 10), (3, 11), (3, 12))
"""Python versions with a ``mediapipe==0.10.21`` wheel on PyPI."""
_MARKER = "havefun-env.json"


class MediapipeEnvError(RuntimeError):
    """The MediaPipe environment cannot be created or used; the message says why and what to do."""


def _spec() -> dict:
    return {"mediapipe": MEDIAPIPE_VERSION, "requirements": list(REQUIREMENTS), "python": list(sys.version_info[:2])}


def _spec_hash() -> str:
    return hashlib.sha256(json.dumps(_spec(), sort_keys=True).encode()).hexdigest()[:16]


def env_dir() -> Path:
    """Where the environment lives (see the module docstring)."""
    env = os.environ.get("HAVEFUN_MEDIAPIPE_VENV")
    if env:
        return Path(env).expanduser()
    py = f"py{sys.version_info[0]}{sys.version_info[1]}"
    return default_cache_dir() / f"mediapipe-venv-{MEDIAPIPE_VERSION}-{py}"


def env_python(root: Optional[Path] = None) -> Path:
    """The environment's interpreter (whether or not it exists yet)."""
    root = Path(root) if root is not None else env_dir()
    return root / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def env_is_ready(root: Optional[Path] = None) -> bool:
    """True when the environment exists, was built for the current :data:`REQUIREMENTS` and runs."""
    root = Path(root) if root is not None else env_dir()
    try:
        marker = json.loads((root / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return marker.get("spec_hash") == _spec_hash() and env_python(root).exists()


def _run(cmd: list[str], what: str, timeout: float) -> None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise MediapipeEnvError(f"MediaPipe environment: {what} timed out after {timeout:.0f} s: {' '.join(cmd)}") from e
    if r.returncode != 0:
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
        raise MediapipeEnvError(f"MediaPipe environment: {what} failed (exit {r.returncode}): {' '.join(cmd)}\n{tail}")


def _check_python() -> None:
    if tuple(sys.version_info[:2]) not in SUPPORTED_PYTHONS:
        have = ", ".join(f"{a}.{b}" for a, b in SUPPORTED_PYTHONS)
        raise MediapipeEnvError(
            f"MediaPipe environment: mediapipe=={MEDIAPIPE_VERSION} has wheels for Python {have} only, this is "
            f"Python {sys.version_info[0]}.{sys.version_info[1]}; run the preprocessing from a Python {have} "
            "environment, or point HAVEFUN_MEDIAPIPE_VENV at a ready-made environment with mediapipe 0.10.21"
        )


def ensure_env(force: bool = False, quiet: bool = True, timeout: float = 900.0) -> Path:
    """Create the environment if it is missing or stale; return its interpreter.

    Raises:
        MediapipeEnvError: unsupported Python version, pip failure (its last lines are included),
            or the installed mediapipe does not import.
    """
    root = env_dir()
    if not force and env_is_ready(root):
        return env_python(root)
    if os.environ.get("HAVEFUN_MEDIAPIPE_VENV") and not force and env_python(root).exists() and not (root / _MARKER).exists():
        return env_python(root)  # a user-provided environment: trust it
    _check_python()
    root.parent.mkdir(parents=True, exist_ok=True)
    lock_path = root.with_name(root.name + ".lock")
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder at a time; the others wait, then find it ready
        if not force and env_is_ready(root):
            return env_python(root)
        t0 = time.time()
        if not quiet:
            print(f"[mediapipe-env] creating {root} (mediapipe {MEDIAPIPE_VERSION})", file=sys.stderr)
        base = getattr(sys, "_base_executable", None) or sys.executable
        # built in a temporary folder beside it, then swapped in (a failed build leaves the old one)
        with atomic_dir(root) as tmp:
            _run([base, "-m", "venv", str(tmp)], "python -m venv", 300)
            py = str(env_python(tmp))
            pip = [py, "-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-q"]
            _run(pip + ["--no-deps", f"mediapipe=={MEDIAPIPE_VERSION}"], f"pip install mediapipe=={MEDIAPIPE_VERSION}", timeout)
            _run(pip + list(REQUIREMENTS), "pip install of mediapipe's runtime dependencies", timeout)
            _run([py, "-I", "-c", "import mediapipe.python.solutions.pose, mediapipe.python.solutions.hands, "
                  "mediapipe.python.solutions.selfie_segmentation, numpy; assert numpy.__version__ < '2'"],
                 "importing mediapipe in the new environment", 300)
            (tmp / _MARKER).write_text(json.dumps({**_spec(), "spec_hash": _spec_hash(), "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                                   "seconds": round(time.time() - t0, 1)}, indent=2) + "\n")
        if not quiet:
            print(f"[mediapipe-env] ready in {time.time() - t0:.1f} s: {env_python(root)}", file=sys.stderr)
    return env_python(root)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m havefun.data.photos.mediapipe_env", description=__doc__.split("\n\n")[0])
    p.add_argument("--force", action="store_true", help="rebuild the environment")
    p.add_argument("--print-python", action="store_true", help="print the environment's interpreter and exit")
    a = p.parse_args(argv)
    try:
        t0 = time.time()
        py = ensure_env(force=a.force, quiet=a.print_python)
    except MediapipeEnvError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if a.print_python:
        print(py)
    else:
        print(f"MediaPipe environment ready: {py} ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
