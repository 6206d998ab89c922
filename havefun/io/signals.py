"""Termination by a scheduler: let the atomic writers clean up.

SLURM ends a job (``scancel``, a time limit, preemption) with SIGTERM to every process of the job,
then SIGKILL ``KillWait`` seconds later (30 by default). Python's default SIGTERM action ends the
process at once, without running ``finally`` blocks, so a temporary of :func:`havefun.io.atomic_path`
or :func:`havefun.io.atomic_dir` that was being written would stay behind (the destination itself is
never half-written: it is only ever replaced by a rename). :func:`exit_on_sigterm` turns SIGTERM into
``SystemExit(143)`` so that the temporaries are removed and the process ends with the status a
shell reports for SIGTERM. The apps (``python -m havefun.<app>``) call it first thing.
"""

from __future__ import annotations

import signal
import threading

__all__ = ["exit_on_sigterm"]


def _raise_exit(signum, frame):  # noqa: ARG001
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> bool:
    """Make SIGTERM raise ``SystemExit(143)`` in the main thread; returns whether it was installed.

    Leaves a handler someone else installed alone (e.g. submitit's in a job it runs), and does
    nothing outside the main thread (where signal handlers cannot be set).
    """
    if threading.current_thread() is not threading.main_thread():
        return False
    if signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, None):
        return False
    signal.signal(signal.SIGTERM, _raise_exit)
    return True
