"""Shared helpers of the benchmark scripts: timing, the machine line, and docs/PERFORMANCE.md blocks.

Every script in ``benchmarks/`` times with :func:`median_ms` (device synchronised around each run,
warm-up runs untimed), describes the machine with :func:`machine_line`, and with ``--write``
(:func:`add_write_args`) updates its own section of ``docs/PERFORMANCE.md`` (or of ``--perf-file``)
with :func:`write_section_blocks`: the section's intro block and the block of the device type it
ran on, each replaced by :func:`write_block`, so re-running one benchmark on one device never
touches another device's (or another benchmark's) figures.

Layout of a section (``NAME`` is the script's name, ``TYPE`` ``cpu`` or ``cuda``)::

    ## Title (`benchmarks/NAME.py`)

    <!-- NAME:intro:begin -->
    what is measured, how
    <!-- NAME:intro:end -->

    <!-- NAME:TYPE:begin -->
    ### CPU
    machine line, table
    <!-- NAME:TYPE:end -->
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

import torch

ROOT = Path(__file__).resolve().parents[1]
PERF_MD = ROOT / "docs" / "PERFORMANCE.md"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from havefun.io.atomic import atomic_path  # noqa: E402

__all__ = [
    "ROOT", "PERF_MD", "sync", "median_ms", "cpu_name", "git_commit", "load_average", "machine_line",
    "write_block", "write_section_blocks", "add_write_args",
]


def sync(device) -> None:
    """Wait for the device (a no-op on the CPU)."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(fn: Callable, device, warmup: int, iters: int, setup: Optional[Callable[[], object]] = None) -> tuple[float, float]:
    """``(median, fastest)`` wall time of ``fn()`` in ms over ``iters`` runs after ``warmup`` untimed runs.

    The device is synchronised before and after each timed run, so host overhead is included.
    With ``setup``, each run (warm-up runs too) first calls ``setup()`` untimed and times
    ``fn(setup())``: e.g. a backward pass on a fresh forward output.
    """
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"median_ms: iters must be an int >= 1, got {iters!r}")
    if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
        raise ValueError(f"median_ms: warmup must be an int >= 0, got {warmup!r}")
    times = []
    for k in range(warmup + iters):
        args = (setup(),) if setup is not None else ()
        sync(device)
        t0 = time.perf_counter()
        fn(*args)
        sync(device)
        if k >= warmup:
            times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def cpu_name() -> str:
    """The CPU model and core count, e.g. ``Intel(R) Xeon(R) Processor (2 cores)``."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name} ({os.cpu_count()} cores)"


def git_commit() -> str:
    """Short commit of the checkout, with ``+ uncommitted changes`` when the tracked tree is dirty.

    ``$HAVEFUN_COMMIT`` overrides it: a copy of a worktree sent to the GPU machine is no git checkout,
    so the command that sends it names the commit it holds."""
    if os.environ.get("HAVEFUN_COMMIT"):
        return os.environ["HAVEFUN_COMMIT"]
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"{sha} + uncommitted changes" if dirty else sha


def load_average() -> Optional[float]:
    """The host's 1-minute load average, or None where the OS has none (a busy host slows CPU figures)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def _version(module: str) -> str:
    try:
        return importlib.import_module(module).__version__
    except ImportError:
        return "not installed"


def machine_line(device, packages: Iterable[str] = ("warp",), load: bool = False) -> str:
    """One line naming the machine, the library versions, the commit and the date.

    ``packages``: modules whose versions follow torch's (default Warp). ``load``: end with the
    host's load average (call it when the timing is done: it describes the run).
    """
    device = torch.device(device)
    if device.type == "cuda":
        where = f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda}); host {cpu_name()}"
    else:
        where = f"{cpu_name()}, torch intra-op threads {torch.get_num_threads()}"
    versions = "".join(f", {m} {_version(m)}" for m in packages)
    line = (f"Machine: {where}. Python {platform.python_version()}, torch {torch.__version__}{versions}; "
            f"commit {git_commit()}; {_dt.date.today().isoformat()}.")
    if load:
        avg = load_average()
        line += f" Host load average {avg:.1f} at the end of the run." if avg is not None else " Host load average unknown."
    return line


def write_block(key: str, text: str, path: Path = PERF_MD, section: Optional[str] = None, first: bool = False) -> None:
    """Replace the block ``<!-- KEY:begin --> ... <!-- KEY:end -->`` of ``path`` with ``text``, atomically.

    A missing block is added to the ``## section`` heading's section (the heading is appended
    to the file when missing): at its end, or right under the heading with ``first=True``; with
    ``section=None`` it is appended to the file. A missing ``path`` starts as ``# Performance``.
    Everything outside the block is kept byte for byte.
    """
    path = Path(path)
    begin, end = f"<!-- {key}:begin -->", f"<!-- {key}:end -->"
    block = f"{begin}\n{text.strip()}\n{end}"
    doc = path.read_text() if path.exists() else "# Performance\n"
    n_begin, n_end = doc.count(begin), doc.count(end)
    if (n_begin, n_end) not in ((0, 0), (1, 1)) or (n_begin and doc.index(end) < doc.index(begin)):
        raise ValueError(f"write_block: {path} has {n_begin} '{begin}' and {n_end} '{end}' markers (out of order "
                         "or unpaired); fix the file by hand so the block appears once, begin before end")
    if n_begin:
        i, j = doc.index(begin), doc.index(end) + len(end)
        new = doc[:i] + block + doc[j:]
    elif section is None:
        new = doc.rstrip("\n") + "\n\n" + block + "\n"
    else:
        head = f"## {section}"
        lines = doc.splitlines(keepends=True)
        start = next((k for k, ln in enumerate(lines) if ln.rstrip("\n") == head), None)
        if start is None:
            new = doc.rstrip("\n") + f"\n\n{head}\n\n{block}\n"
        else:
            stop = start + 1 if first else next((k for k in range(start + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
            before = "".join(lines[:stop]).rstrip("\n")
            after = "".join(lines[stop:]).lstrip("\n")
            new = before + "\n\n" + block + "\n" + ("\n" + after if after else "")
    with atomic_path(path) as tmp:
        tmp.write_text(new)


def write_section_blocks(name: str, title: str, intro: str, device, text: str, path: Path = PERF_MD) -> None:
    """Write benchmark ``name``'s section ``## title (`benchmarks/name.py`)`` of ``path``: its intro
    block ``name:intro`` and the block ``name:<device type>`` (``text`` under a ``### CPU`` /
    ``### CUDA`` heading). Other blocks, the other device's included, are left as they are."""
    device = torch.device(device)
    section = f"{title} (`benchmarks/{name}.py`)"
    write_block(f"{name}:intro", intro, path, section=section, first=True)
    write_block(f"{name}:{device.type}", f"### {device.type.upper()}\n\n{text.strip()}", path, section=section)


def add_write_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--write`` (update this benchmark's blocks of the performance file) and ``--perf-file PATH``."""
    parser.add_argument("--write", action="store_true", help="update this benchmark's section of --perf-file (its intro and this device's block)")
    parser.add_argument("--perf-file", type=Path, default=PERF_MD, help=f"the file --write updates (default {PERF_MD.relative_to(ROOT)})")
