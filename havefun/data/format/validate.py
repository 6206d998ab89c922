"""Check subject folders from the shell.

    python -m havefun.data.format.validate SUBJECT_DIR [SUBJECT_DIR ...] [--shots N] [--splits train eval] [--headers-only]

Prints ``OK <dir>: <summary>`` for each valid subject, or ``INVALID <dir>`` and one ``file: problem``
line per problem (on stderr). Exit code 0 when all are valid, 1 when any is not, 2 on bad usage.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from typing import Sequence

from havefun.data.format.loader import load_subject
from havefun.data.format.schema import DatasetError, Subject

__all__ = ["main", "summarize"]


def summarize(subject: Subject) -> str:
    """A one-line description of a loaded subject."""
    m = subject.meta
    parts = [f"{m.kind} ({m.model}, J={m.num_joints}, S={m.num_shape}, K={m.num_expr}), source {m.source}"]
    for split, frames in subject.splits.items():
        sizes = Counter(f"{f.width}x{f.height}" for f in frames)
        size_txt = ", ".join(f"{s}" + (f" x{c}" if len(sizes) > 1 else "") for s, c in sizes.items())
        maps = []
        n_normal = sum("normal" in f.files for f in frames)
        n_depth = sum(f.depth_kind is not None for f in frames)
        if n_normal:
            maps.append(f"normal {n_normal}/{len(frames)}")
        if n_depth:
            kinds = "/".join(sorted({f.depth_kind for f in frames if f.depth_kind}))
            maps.append(f"depth {n_depth}/{len(frames)} {kinds}")
        avail = subject.num_available.get(split, len(frames))
        count = f"{len(frames)} of {avail}" if avail != len(frames) else f"{len(frames)}"
        parts.append(f"{split}: {count} frames {size_txt}" + (f" [{', '.join(maps)}]" if maps else ""))
    return "; ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m havefun.data.format.validate", description=__doc__.split("\n\n")[0])
    ap.add_argument("subjects", nargs="+", metavar="SUBJECT_DIR", help="subject folder(s) holding subject.json")
    ap.add_argument("--shots", type=int, default=None, help="require (and check only) the first N training frames")
    ap.add_argument("--splits", nargs="+", default=None, metavar="SPLIT",
                    help="splits that must exist (default: train, and eval if present)")
    ap.add_argument("--headers-only", action="store_true",
                    help="check image headers (sizes, channels, PNG completeness) without decoding pixels")
    args = ap.parse_args(argv)
    if args.shots is not None and args.shots < 1:
        ap.error(f"--shots must be a positive integer, got {args.shots}")
    bad = 0
    for path in args.subjects:
        try:
            subject = load_subject(path, shots=args.shots, splits=args.splits, load_images=not args.headers_only)
        except DatasetError as e:
            bad += 1
            print(f"INVALID {path}", file=sys.stderr)
            print(str(e), file=sys.stderr)
            continue
        except (ValueError, TypeError) as e:  # bad arguments (e.g. a split name)
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(f"OK {path}: {summarize(subject)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
