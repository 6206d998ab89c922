"""Atomic artifact writes: a reader never sees a half-written file.

Write to a temporary sibling (same directory, so ``os.replace`` is an atomic rename on POSIX),
then rename over the destination. The temporary keeps the destination's suffix so writers that
pick the format from the extension (``imageio``, ``torch.save``, ``np.savez``) still work.

A write that fails (disk full, read-only file system, a file in the way of the folder, no
permission) raises :class:`havefun.io.errors.OutputError`, ``cannot write PATH: CAUSE``, and leaves
``dst`` as it was. The temporaries are named ``.<stem>.<pid>.tmp<suffix>`` (files) and
``.<name>.<pid>.tmp`` / ``.<name>.<pid>.old`` (folders); one whose writer was killed (``kill -9``)
is removed by :func:`remove_stale_temporaries` when the next job starts.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Optional

from havefun.io.errors import OutputError, diagnose

__all__ = ["atomic_path", "atomic_dir", "write_json_atomic", "save_torch", "ensure_dir", "remove_stale_temporaries"]


def ensure_dir(path: str | os.PathLike, writable: bool = False) -> Path:
    """``mkdir -p path``; a failure (a file in the way, read-only, no permission) is an :class:`OutputError`.

    ``writable``: also check that a file can be written there (a one-byte temporary, created and
    removed), so that a read-only file system or a folder without write permission that already
    exists fails when a job starts, not after its work (nor inside Hydra, which writes its run
    folder's ``hydra/*.yaml`` and log before the app runs).
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        err = diagnose(path, e)
        blocker = next((a for a in (path, *path.parents) if a.exists() and not a.is_dir()), None)
        if blocker is not None:
            err = OutputError(path, f"{blocker} is a file, not a folder", e.errno)
        raise err from None
    if not path.is_dir():  # mkdir(exist_ok=True) passes over a file of that name on some systems
        raise OutputError(path, f"{path} is a file, not a folder", errno.ENOTDIR)
    if writable:
        probe = path / f".write_check.{os.getpid()}.tmp"
        try:
            fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, b"\0")
            finally:
                os.close(fd)
        except OSError as e:
            raise diagnose(path, e) from None
        finally:
            try:
                os.unlink(probe)
            except OSError:
                pass
    return path


def _ensure_parent(dst: Path) -> None:
    try:
        ensure_dir(dst.parent)
    except OutputError as e:
        raise OutputError(dst, e.cause, e.errno) from None


_TORCH_WRITE = ("inline_container", "PytorchStreamWriter", "unexpected pos", "file write failed")


def _write_failure(e: BaseException, tmp: Path, dst: Path) -> Optional[Path]:
    """The destination path a failure inside an atomic writer is about, or None when it is not a
    failed write (an error of the code inside the ``with`` block, e.g. reading a missing input)."""
    if isinstance(e, OutputError):
        return None
    if isinstance(e, RuntimeError):
        return dst if any(k in str(e) for k in _TORCH_WRITE) else None
    name = getattr(e, "filename", None)
    if name is None:
        return dst
    name = Path(os.fsdecode(name))
    for root, to in ((tmp, dst), (dst, dst)):
        try:
            return to / name.relative_to(root)
        except ValueError:
            continue
    if name in (tmp.parent, dst.parent) or dst.is_relative_to(name):
        return dst
    return None


@contextmanager
def atomic_path(dst: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``dst``; on success rename it onto ``dst``.

    On an exception the temporary is removed and ``dst`` is left untouched.
    """
    dst = Path(dst)
    _ensure_parent(dst)
    tmp = dst.with_name(f".{dst.stem}.{os.getpid()}.tmp{dst.suffix}")
    try:
        yield tmp
        os.replace(tmp, dst)
    except (OSError, RuntimeError) as e:
        where = _write_failure(e, tmp, dst)
        if where is None:
            raise
        raise diagnose(where, e) from e
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_dir(dst: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary directory; on success it replaces ``dst`` (an existing ``dst`` is removed).

    On an exception ``dst`` is left as it was: a failed run never replaces an earlier result, not even
    in part. A failed write inside the block is reported for its place in ``dst`` (``cannot write
    DST/metrics.json: ...``), not in the temporary."""
    dst = Path(dst)
    _ensure_parent(dst)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except OSError as e:
        raise diagnose(dst, e) from e
    try:
        yield tmp
        if dst.exists():
            old = dst.with_name(f".{dst.name}.{os.getpid()}.old")
            os.replace(dst, old)
            try:
                os.replace(tmp, dst)
            except OSError:
                os.replace(old, dst)  # put the previous result back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dst)
    except OutputError as e:  # a nested atomic writer's: name the file where it was meant to end up
        p = Path(e.path)
        if p.is_relative_to(tmp):
            raise OutputError(dst / p.relative_to(tmp), e.cause, e.errno) from e
        raise
    except (OSError, RuntimeError) as e:
        where = _write_failure(e, tmp, dst)
        if where is None:
            raise
        raise diagnose(where, e) from e
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def save_torch(obj: Any, dst: str | os.PathLike) -> Path:
    """``torch.save(obj, dst)`` atomically, through an unbuffered file so that a failed write keeps its
    cause (``torch.save`` to a path reports a full disk only as "unexpected pos")."""
    import torch

    dst = Path(dst)
    with atomic_path(dst) as tmp:
        with open(tmp, "wb", buffering=0) as f:
            torch.save(obj, f)
    return dst


_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.(?:tmp|old)(?P<suffix>\.[^.]*)?$")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # a live process of another user
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike, name: Optional[str] = None) -> list[Path]:
    """Remove the temporaries of :func:`atomic_path` / :func:`atomic_dir` in ``folder`` whose writer
    process is dead (killed with SIGKILL, or its machine lost power); returns what was removed.

    ``name``: only those of this destination (a folder's name, or a file's stem). The writer's pid
    is checked on this machine: a job's output folder is written by that job alone, so a temporary
    there whose pid is not running here is a leftover (keep one folder per job on shared storage).
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TEMPORARY.match(p.name)
        if m is None or (name is not None and m["name"] != name) or _pid_alive(int(m["pid"])):
            continue
        try:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


def write_json_atomic(dst: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """Write ``obj`` as JSON to ``dst`` atomically."""
    with atomic_path(dst) as tmp:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=indent, sort_keys=False)
            f.write("\n")
