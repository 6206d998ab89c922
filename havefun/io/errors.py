"""One line per failure: the apps' error reporting.

Every app (``python -m havefun.<app>``) ends a user error or a file-system failure with one line on
stderr, ``APP: error: MESSAGE``, and exit status 1, never a traceback:

* :class:`OutputError` is what the atomic writers (:mod:`havefun.io.atomic`) raise when an artifact
  cannot be written: ``cannot write PATH: No space left on device`` (ENOSPC), ``Read-only file
  system`` (EROFS), ``File exists`` / ``Not a directory`` (a file in the way), ``Permission denied``;
  its message names the path and the cause. ``torch.save`` hides the cause of a failed write behind
  ``enforce fail at inline_container.cc``: the writers find it again (:func:`diagnose`).
* :func:`one_line_errors` is the ``try``/``except`` of every app's ``main``.
* :func:`require_arguments` checks the mandatory ``key=value`` arguments on the command line before
  Hydra starts (a missing ``out_dir`` otherwise fails inside Hydra's run-folder resolution with
  "error during exception formatting" and a long traceback).
"""

from __future__ import annotations

import errno
import itertools
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

__all__ = ["OutputError", "ReconstructionError", "check_overrides", "describe", "diagnose", "one_line_errors", "require_arguments"]


class ReconstructionError(RuntimeError):
    """A reconstruction cannot go on (NaN loss, empty surface, bad input, a checkpoint that cannot be
    resumed); the message says why (:mod:`havefun.reconstruct`, :mod:`havefun.objective`,
    :mod:`havefun.checkpoint`; the reconstruct app prints it as one line)."""


class OutputError(OSError):
    """An artifact could not be written; ``str()`` is ``cannot write PATH: CAUSE``."""

    def __init__(self, path, cause: str, err: int | None = None):
        super().__init__(err if err is not None else errno.EIO, cause)
        self.path = str(path)
        self.cause = cause

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.cause}"


def _filesystem_state(path: Path) -> tuple[int, str] | None:
    """(errno, cause) of the file system that holds ``path`` when it is full or read-only, else None."""
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        st = os.statvfs(p)
    except OSError:
        return None
    if st.f_flag & os.ST_RDONLY:
        return errno.EROFS, os.strerror(errno.EROFS)
    if st.f_bavail == 0 or st.f_favail == 0:
        return errno.ENOSPC, os.strerror(errno.ENOSPC)
    return None


def diagnose(path, exc: BaseException) -> OutputError:
    """The :class:`OutputError` of a failed write of ``path`` (``exc``: what the writer raised).

    An ``OSError`` gives its own cause (``No space left on device``...); another exception (torch's
    ``RuntimeError`` "unexpected pos" of a short write) is explained by the state of the file system
    (full, read-only) when that shows the cause, else by the writer's own message.
    """
    if isinstance(exc, OutputError):
        return exc
    if isinstance(exc, OSError) and exc.errno in _OWN_CAUSE:
        cause = exc.strerror or os.strerror(exc.errno)
        if exc.filename and str(exc.filename) != str(path) and exc.errno in (errno.ENOTDIR, errno.EEXIST):
            cause += f" ({exc.filename} is in the way)"
        return OutputError(path, cause, exc.errno)
    state = _filesystem_state(Path(path).parent)
    if state is not None:
        return OutputError(path, state[1], state[0])
    if isinstance(exc, OSError) and exc.strerror:
        return OutputError(path, exc.strerror, exc.errno)
    lines = str(exc).strip().splitlines()
    msg = " ".join(lines[0].split()) if lines else type(exc).__name__
    return OutputError(path, f"the write failed ({type(exc).__name__}: {msg[:200]})")


#: errnos whose own text is the cause (others, e.g. a broken pipe to ffmpeg, are explained by the
#: state of the file system when it is full or read-only)
_OWN_CAUSE = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EEXIST, errno.ENOTDIR, errno.EISDIR,
              errno.EDQUOT, errno.ENAMETOOLONG, errno.ENOENT, errno.EFBIG}


def describe(exc: BaseException) -> str:
    """The one-line message of a user error or a file-system failure."""
    if isinstance(exc, OutputError):
        return str(exc)
    if isinstance(exc, OSError) and exc.strerror:
        where = f"{exc.filename}: " if exc.filename else ""
        return f"{where}{exc.strerror}"
    msg = str(exc)
    if isinstance(exc, KeyError) and exc.args:
        msg = str(exc.args[0])
    if type(exc).__module__.startswith("omegaconf"):  # "Missing mandatory value: run_dir" + full_key lines
        msg = msg.splitlines()[0] if msg else msg
    return msg or type(exc).__name__


@contextmanager
def one_line_errors(app: str, errors: Sequence[type] = ()) -> Iterator[None]:
    """Turn the user errors of an app (``ValueError``, ``OSError`` and its subclasses,
    ``FileNotFoundError``, ``OutputError``, plus ``errors``) into ``APP: error: MESSAGE`` on stderr
    and exit status 1."""
    from omegaconf.errors import MissingMandatoryValue

    try:
        yield
    except (ValueError, OSError, MissingMandatoryValue, *errors) as e:
        print(f"{app}: error: {describe(e)}", file=sys.stderr)
        raise SystemExit(1) from None


def _first_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def check_overrides(app: str, config: str, overrides: Sequence[str]) -> None:
    """Compose the Hydra config ``config`` (``configs/<config>.yaml``) with ``overrides`` and exit with
    ``APP: error: ...`` in one line when that fails (a key that is not in the schema, a value of the
    wrong type, a bad override syntax); Hydra itself prints such an error in 5 to 8 lines. Overrides
    of Hydra's own settings (``hydra/...``, ``hydra....``) are left to Hydra."""
    from hydra import compose, initialize_config_dir

    configs = Path(__file__).resolve().parents[2] / "configs"
    if not (configs / f"{config}.yaml").is_file():  # an install without the configs folder: Hydra will say
        return
    mine = [o for o in overrides if not o.lstrip("+~").startswith(("hydra/", "hydra."))]
    try:
        with initialize_config_dir(version_base="1.3", config_dir=str(configs)):
            compose(config, overrides=mine)
    except Exception as e:  # noqa: BLE001 - Hydra's ConfigCompositionException, OverrideParseException, omegaconf errors
        msg = _first_line(e)
        if getattr(e, "override", None):  # OverrideParseException: name the override it could not parse
            msg = f"cannot parse the override {e.override!r}: {msg}"
        lines = str(e).splitlines()
        for i, ln in enumerate(lines):  # MissingConfigException: "Available options in 'preset':" + tab-indented names
            if ln.startswith("Available options in"):
                options = [o.strip() for o in itertools.takewhile(lambda o: o.startswith("\t"), lines[i + 1:])]
                msg += f" (available: {', '.join(options)})"
                break
        if e.__cause__ is not None and _first_line(e.__cause__) not in msg:
            msg += f" ({_first_line(e.__cause__)})"
        print(f"{app}: error: {msg}", file=sys.stderr)
        raise SystemExit(1) from None


def require_arguments(app: str, keys: Sequence[str], argv: Sequence[str] | None = None, example: str = "",
                      run_dir: str | None = None, config: str | None = None) -> dict:
    """Exit with ``APP: error: KEY is required ...`` when a mandatory ``key=value`` argument is missing
    from the command line (checked before Hydra resolves its run folder from it). ``--help``,
    ``--cfg``, ``--info`` and shell completion are left to Hydra. Returns ``{key: value}`` of the
    command line's ``key=value`` arguments.

    ``config``: the app's Hydra config; the command line's overrides are composed with it first
    (:func:`check_overrides`), unless it asks for a multirun (``-m``) or another config.

    ``run_dir``: the key Hydra makes its run folder of (``out_dir``): it is created here and a file
    written there, so that a file in the way, a read-only disk or a folder without write permission
    is one line rather than a traceback out of Hydra (its run folder's log and ``hydra/*.yaml``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    given = {}
    for a in argv:
        if "=" in a and not a.startswith("-"):
            k, v = a.split("=", 1)
            given[k.lstrip("+~")] = v
    if any(a.startswith(("--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "--shell-completion", "-sc")) for a in argv):
        return given
    # an empty value (`out_dir=`) or Hydra's null is no value: Hydra would make its run folder in the
    # current folder (or one named "null") before the app could refuse it
    missing = [k for k in keys if given.get(k, "").strip() in ("", "null", "None")]
    if missing:
        eg = f" (e.g. {example})" if example else ""
        print(f"{app}: error: {', '.join(missing)} {'is' if len(missing) == 1 else 'are'} required: pass "
              f"{' '.join(k + '=...' for k in missing)}{eg}", file=sys.stderr)
        raise SystemExit(1)
    flags = [a for a in argv if a.startswith("-")]
    if config is not None and not any(f.split("=")[0] in ("-m", "--multirun", "-cn", "--config-name", "-cp", "--config-path", "-cd",
                                                          "--config-dir") for f in flags):
        check_overrides(app, config, [a for a in argv if not a.startswith("-")])
    if run_dir is not None and given.get(run_dir) and "${" not in given[run_dir]:
        from havefun.io.atomic import ensure_dir  # at call time: io.atomic imports this module

        with one_line_errors(app):
            ensure_dir(given[run_dir].strip("'\""), writable=True)
    return given
