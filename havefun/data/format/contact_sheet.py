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
from havefun.io import atomic_path
from havefun.io.signals import exit_on_sigterm

__all__ = ["contact_sheet", "main"]


def _fit(img: np.ndarray, tile: int) -> np.ndarray:
    import cv2

    if img.ndim == 2:
        img = img[..., None]
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, -1)
    return cv2.resize(img.astype(np.float32), (tile, tile), interpolation=cv2.INTER_AREA)


def _depth_vis(d: np.ndarray) -> np.ndarray:
    d = d[..., 0]
    inside = d > 0
    out = np.ones_like(d)
    if inside.any():
        lo, hi = np.percentile(d[inside], [1, 99])
        out[inside] = 1.0 - 0.85 * np.clip((d[inside] - lo) / max(hi - lo, 1e-6), 0, 1)
    return out


def contact_sheet(subject_dir, out_path, tile: int = 128, eval_per_row: int = 8) -> Path:
    """Write the contact sheet PNG of ``subject_dir`` to ``out_path`` (atomically)."""
    import imageio.v3 as iio


    subj = load_subject(subject_dir)
    rows = []
    train = subj.train
    rows.append([_fit(f.rgb, tile) for f in train])
    rows.append([_fit(f.mask, tile) for f in train])
    if all(f.normal is not None for f in train):
        rows.append([_fit((f.normal + 1) / 2 * (np.abs(f.normal).sum(-1, keepdims=True) > 0) + (np.abs(f.normal).sum(-1, keepdims=True) == 0), tile) for f in train])
    if all(f.depth is not None for f in train):
        rows.append([_fit(_depth_vis(f.depth), tile) for f in train])
    width = max(len(train), eval_per_row)
    ev = subj.splits.get("eval", [])
    for i in range(0, len(ev), eval_per_row):
        rows.append([_fit(f.rgb, tile) for f in ev[i:i + eval_per_row]])
    blank = np.ones((tile, tile, 3), np.float32)
    sheet = np.concatenate([np.concatenate(r + [blank] * (width - len(r)), 1) for r in rows], 0)
    out_path = Path(out_path)
    with atomic_path(out_path) as tmp:
        iio.imwrite(tmp, (np.clip(sheet, 0, 1) * 255).round().astype(np.uint8))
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
