"""One slow build at a time, and visible while it runs: the lock and the progress lines of the Anny
asset build (:func:`havefun.body.anny_model.ensure_asset`, ``python -m havefun.body.export``).

* :func:`exclusive`: an exclusive lock on a file (``filelock``; ``flock`` on POSIX, so the kernel
  releases it when its holder dies, however it dies). A second process waits, and says every
  ``report_every`` seconds whom it waits for (the holder writes its pid, host and task into
  ``<lock>.owner``); the caller then re-checks the cache, which the first process has filled.
* :class:`Progress`: numbered steps, and while a step runs a line every ``every`` seconds with the
  elapsed time and the time left against an estimate (``building the Anny body asset … 40 s, ~50 s
  left ([1/3] the Anny model)``), on stderr (a Snakemake job's log).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional, TextIO

__all__ = ["exclusive", "Progress"]


def _say(stream: Optional[TextIO], msg: str) -> None:
    print(msg, file=stream if stream is not None else sys.stderr, flush=True)


def _owner(lock_path: Path) -> str:
    try:
        o = json.loads(lock_path.with_name(lock_path.name + ".owner").read_text())
        return f"{o['task']} (pid {o['pid']} on {o['host']}, for {time.time() - o['since']:.0f} s)"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


@contextmanager
def exclusive(lock_path, task: str, *, report_every: float = 15.0, stream: Optional[TextIO] = None) -> Iterator[float]:
    """Hold the exclusive lock ``lock_path`` for ``task``; yields the seconds spent waiting for it.

    Args:
        lock_path: the lock file (its folder is created).
        task: what the holder does, for the waiting processes' messages (``"building the Anny body
            asset"``).
        report_every: seconds between the "waiting for ..." lines.
        stream: where the lines go (default stderr).
    """
    from filelock import FileLock, Timeout

    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(lock_path))
    t0 = time.monotonic()
    timeout = 0.0
    while True:
        try:
            lock.acquire(timeout=timeout)
            break
        except Timeout:
            _say(stream, f"havefun.body: waiting for {_owner(lock_path)} to finish ({time.monotonic() - t0:.0f} s so far; lock {lock_path})")
            timeout = report_every
    waited = time.monotonic() - t0
    owner = lock_path.with_name(lock_path.name + ".owner")
    try:
        owner.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "task": task, "since": time.time()}))
        yield waited
    finally:
        try:
            owner.unlink()
        except OSError:
            pass
        lock.release()


class Progress:
    """Numbered steps of a slow job, and a heartbeat line while each runs.

    >>> with Progress("building the Anny body asset", estimate_s=90, steps=3) as p:   # doctest: +SKIP
    ...     with p.step("Anny model (anny.Anny; fills ANNY_CACHE_DIR the first time)"):
    ...         ...

    Args:
        what: the job, in words.
        estimate_s: the expected total time (None: no estimate, elapsed time only).
        steps: the number of steps.
        every: seconds between heartbeat lines.
        basis: where the estimate comes from, said once at the start.
        stream: default stderr.
    """

    def __init__(self, what: str, estimate_s: Optional[float], steps: int, *, every: float = 15.0, basis: str = "",
                 stream: Optional[TextIO] = None) -> None:
        self.what, self.estimate_s, self.steps, self.every, self.basis = what, estimate_s, steps, every, basis
        self.stream = stream
        self.done = 0
        self.t0 = 0.0
        self.seconds: Optional[float] = None

    def _line(self, msg: str) -> None:
        _say(self.stream, f"havefun.body: {msg}")

    def left(self) -> str:
        el = time.monotonic() - self.t0
        if self.estimate_s is None:
            return f"{el:.0f} s"
        if el <= self.estimate_s:
            return f"{el:.0f} s, ~{self.estimate_s - el:.0f} s left"
        return f"{el:.0f} s, past the ~{self.estimate_s:.0f} s estimate"

    def __enter__(self) -> "Progress":
        self.t0 = time.monotonic()
        est = "" if self.estimate_s is None else f" (~{self.estimate_s:.0f} s{', ' + self.basis if self.basis else ''})"
        self._line(f"{self.what}{est} …")
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.seconds = time.monotonic() - self.t0
        if exc_type is None:
            self._line(f"{self.what}: done in {self.seconds:.1f} s")
        else:
            self._line(f"{self.what}: failed after {self.seconds:.1f} s ({exc_type.__name__})")

    @contextmanager
    def step(self, name: str, note: str = "") -> Iterator[None]:
        """One step (``note``: said once, when it starts); a heartbeat line every ``every`` seconds
        while it runs."""
        self.done += 1
        self._line(f"[{self.done}/{self.steps}] {name}{' (' + note + ')' if note else ''}: {self.left()}")
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(self.every):
                self._line(f"{self.what} … {self.left()} ([{self.done}/{self.steps}] {name})")

        t = threading.Thread(target=beat, name="havefun-progress", daemon=True)
        t.start()
        try:
            yield
        finally:
            stop.set()
            t.join()
