"""An app only replaces a folder it wrote: the check every app makes on its output folder.

:func:`check_out_dir` is called by every app before any work (preprocess, generate, fit,
reconstruct, evaluate, animate). It refuses, with one line naming the folder and the reason:

* an output folder that **is, contains or lies inside an input** (``photos=ALBUM out_dir=ALBUM``
  would otherwise replace the user's photos by the preprocessed album; ``out_dir`` = the folder
  above the album would delete the album and everything beside it);
* an existing folder that holds files this app did not write: a folder is the app's own when it
  carries the app's **marker** (``preprocess.json``, ``subject.json``, ``meta.json`` /
  ``checkpoint.pt``, ``metrics.json``, ``animate.json``) or holds nothing but names the app writes;
  an empty folder is free;
* a file (or a file above it) in the way.

It then removes the temporaries of killed writers in that folder
(:func:`havefun.io.atomic.remove_stale_temporaries`).
"""

from __future__ import annotations

import fnmatch
import os
from pathlib import Path
from typing import Mapping, Optional, Sequence

from havefun.io.atomic import _TEMPORARY, remove_stale_temporaries
from havefun.io.errors import OutputError

__all__ = ["OutDirError", "check_out_dir"]


class OutDirError(ValueError):
    """The output folder cannot be used (it is an input, or holds someone else's files)."""


def _resolve(p) -> Path:
    return Path(os.path.abspath(os.path.expanduser(str(p)))).resolve()


def _is_temporary(name: str) -> bool:
    return _TEMPORARY.match(name) is not None


def check_out_dir(
    out_dir,
    *,
    app: str,
    markers: Sequence[str],
    own: Sequence[str] = (),
    inputs: Optional[Mapping[str, object]] = None,
    parents_ok: Optional[Mapping[str, object]] = None,
    key: str = "out_dir",
    clean: bool = True,
) -> Path:
    """Check that ``app`` may write (and replace) the folder ``out_dir``; returns it as a Path.

    Args:
        out_dir: the output folder (need not exist).
        app: the app's name, for the messages.
        markers: file names whose presence makes an existing folder the app's own.
        own: other names (glob patterns) the app writes there; a folder holding only these (and
            temporaries of its writers, Hydra's ``hydra/`` and ``*.log``) is the app's own too.
        inputs: ``{argument: path}`` of the inputs (files or folders; None entries are skipped):
            ``out_dir`` must not be one, contain one or lie inside one.
        parents_ok: inputs that ``out_dir`` may lie inside (e.g. evaluate's ``RUN/eval`` inside
            ``run_dir``) but must not be or contain.
        key: the argument name of ``out_dir``, for the messages.
        clean: remove stale temporaries (dead writers) in ``out_dir`` and, for the folder itself,
            beside it.

    Raises:
        OutDirError: ``out_dir`` is an input, contains one or lies inside one; or it holds files
            this app did not write.
        OutputError: a file is in the way of ``out_dir``.
    """
    if out_dir is None or str(out_dir) == "":
        raise OutDirError(f"{key} is empty; pass {key}=FOLDER")
    out = Path(out_dir)
    res = _resolve(out)
    for table, inside_ok in ((inputs or {}, False), (parents_ok or {}, True)):
        for name, p in table.items():
            if p is None or str(p) == "":
                continue
            q = _resolve(p)
            if res == q:
                raise OutDirError(f"{key}={out} is the input {name}={p}; write the output to another folder")
            if q.is_relative_to(res):
                raise OutDirError(f"{key}={out} contains the input {name}={p} (replacing it would delete that input); "
                                  "write the output to another folder")
            if not inside_ok and res.is_relative_to(q):
                raise OutDirError(f"{key}={out} lies inside the input {name}={p}; write the output outside it")
    # a file in the way of the folder or of one above it
    for anc in (res, *res.parents):
        if anc.exists():
            if not anc.is_dir():
                raise OutputError(out, f"{anc} is a file, not a folder" if anc != res else "it is a file, not a folder")
            break
    if res.is_dir():
        try:
            names = [p.name for p in res.iterdir()]
        except OSError as e:
            raise OutputError(out, e.strerror or str(e), e.errno) from None
        if not any(m in names for m in markers):
            allowed = tuple(own) + ("hydra", "*.log")
            foreign = sorted(n for n in names if not _is_temporary(n) and not any(fnmatch.fnmatch(n, pat) for pat in allowed))
            if foreign:
                shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
                raise OutDirError(
                    f"{key}={out} holds files {app} did not write ({shown}; no {' or '.join(markers)}); "
                    "pass an empty or new folder (or delete that one yourself)"
                )
        if clean:
            remove_stale_temporaries(res)
    if clean and res.parent.is_dir():
        remove_stale_temporaries(res.parent, name=res.name)
    return out
