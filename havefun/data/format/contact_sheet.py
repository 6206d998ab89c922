"""Contact sheet of a subject: its training images with their maps, and its evaluation views.

``python -m havefun.data.format.contact_sheet SUBJECT_DIR OUT.png [--tile 128]``

Rows: training RGB, mask, normal (as (n+1)/2), depth (normalised per image), then the evaluation
views in rows of 8.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from havefun.data.format.loader import load_subject
from havefun.io.signals import exit_on_sigterm
from havefun.plots import contact_sheet as sheet_png

__all__ = ["contact_sheet", "main"]


def _rgb(img: np.ndarray) -> np.ndarray:
    """float32 ``[H, W, 3]`` of an image or a one-channel map."""
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, -1)
    return img.astype(np.float32)


def _depth_vis(d: np.ndarray) -> np.ndarray:
    d = d[..., 0]
    inside = d > 0
    out = np.ones_like(d)
    if inside.any():
        lo, hi = np.percentile(d[inside], [1, 99])
        out[inside] = 1.0 - 0.85 * np.clip((d[inside] - lo) / max(hi - lo, 1e-6), 0, 1)
    return out


def contact_sheet(subject_dir, out_path, tile: int = 128, eval_per_row: int = 8) -> Path:
    """Write the contact sheet PNG of ``subject_dir`` to ``out_path`` (atomically), laid out by
    :func:`havefun.plots.contact_sheet` (one row per map, no labels)."""
    subj = load_subject(subject_dir)
    rows = []
    train = subj.train
    rows.append([_rgb(f.rgb) for f in train])
    rows.append([_rgb(f.mask) for f in train])
    if all(f.normal is not None for f in train):
        rows.append([_rgb((f.normal + 1) / 2 * (np.abs(f.normal).sum(-1, keepdims=True) > 0) + (np.abs(f.normal).sum(-1, keepdims=True) == 0)) for f in train])
    if all(f.depth is not None for f in train):
        rows.append([_rgb(_depth_vis(f.depth)) for f in train])
    ev = subj.splits.get("eval", [])
    for i in range(0, len(ev), eval_per_row):
        rows.append([_rgb(f.rgb) for f in ev[i:i + eval_per_row]])
    out_path = Path(out_path)
    sheet_png(rows, out_path, columns=max(len(train), eval_per_row), tile=tile, labels=False)
    return out_path


def main(argv=None) -> int:

    exit_on_sigterm()  # a scheduler's SIGTERM (scancel, time limit) still cleans up temporaries
    p = argparse.ArgumentParser(prog="python -m havefun.data.format.contact_sheet", description=__doc__.split("\n\n")[0])
    p.add_argument("subject")
    p.add_argument("out")
    p.add_argument("--tile", type=int, default=128)
    a = p.parse_args(argv)
    print(contact_sheet(a.subject, a.out, a.tile))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
