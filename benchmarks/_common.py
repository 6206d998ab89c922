"""Shared helpers of the benchmark scripts: timing, the machine line, and docs/PERFORMANCE.md blocks.

Every script in ``benchmarks/`` times with :func:`median_ms` (device synchronised around each run,
warm-up runs untimed), describes the machine with :func:`machine_line`, and with ``--write``
replaces its own marked block of ``docs/PERFORMANCE.md`` with :func:`write_block`, so re-running
one benchmark on one device never touches another's figures.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import torch

ROOT = Path(__file__).resolve().parents[1]
PERF_MD = ROOT / "docs" / "PERFORMANCE.md"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

__all__ = ["ROOT", "PERF_MD", "sync", "median_ms", "cpu_name", "git_commit", "machine_line", "write_block"]


def sync(device) -> None:
    """Wait for the device (a no-op on the CPU)."""
    device = torch.device(device)
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(fn: Callable[[], object], device, warmup: int, iters: int, setup: Optional[Callable[[], object]] = None) -> tuple[float, float]:
    """``(median, fastest)`` wall time of ``fn()`` in ms over ``iters`` runs after ``warmup`` untimed runs.

    The device is synchronised before and after each timed run, so host overhead is included;
    ``setup()`` (untimed) runs before each call.
    """
    if iters < 1:
        raise ValueError(f"median_ms: iters must be >= 1, got {iters}")
    times = []
    for k in range(warmup + iters):
        if setup is not None:
            setup()
        sync(device)
        t0 = time.perf_counter()
        fn()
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
    """Short commit of the checkout, with ``+ uncommitted changes`` when the tracked tree is dirty."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"{sha} + uncommitted changes" if dirty else sha


def machine_line(device) -> str:
    """One line naming the machine, the library versions, the commit and the date."""
    device = torch.device(device)
    try:
        import warp

        warp_v = warp.__version__
    except ImportError:
        warp_v = "not installed"
    if device.type == "cuda":
        where = f"{torch.cuda.get_device_name(device)} (CUDA {torch.version.cuda}); host {cpu_name()}"
    else:
        where = f"{cpu_name()}, torch intra-op threads {torch.get_num_threads()}"
    return (f"Machine: {where}. Python {platform.python_version()}, torch {torch.__version__}, warp {warp_v}; "
            f"commit {git_commit()}; {_dt.date.today().isoformat()}.")


def write_block(key: str, text: str, path: Path = PERF_MD, section: Optional[str] = None) -> None:
    """Replace the block ``<!-- KEY:begin --> ... <!-- KEY:end -->`` of ``path`` with ``text``, atomically.

    A missing block is appended at the end of the ``## section`` heading's section (the heading
    is created when missing), or at the end of the file when ``section`` is None.
    """
    begin, end = f"<!-- {key}:begin -->", f"<!-- {key}:end -->"
    block = f"{begin}\n{text.strip()}\n{end}"
    doc = path.read_text() if path.exists() else "# Performance\n"
    if begin in doc and end in doc:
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
            stop = next((k for k in range(start + 1, len(lines)) if lines[k].startswith("## ")), len(lines))
            before = "".join(lines[:stop]).rstrip("\n")
            after = "".join(lines[stop:])
            new = before + "\n\n" + block + "\n" + ("\n" + after if after else "")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(new)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
