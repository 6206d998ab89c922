"""Figures: loss curves of a reconstruction as a standalone SVG (no plotting library needed), and
contact sheets (:func:`contact_sheet`, a grid PNG of frames: the animate app's motions, a subject's
maps).

``python -m havefun.plots LOSSES.csv OUT.svg [--title TEXT]``

Reads the ``losses.csv`` a reconstruction writes (``step`` then one column per loss term, plus
non-loss columns such as ``verts``) and draws every loss term against the step on a log-scale
y axis, one colour per term with a legend; the total is drawn thicker. Non-positive or
non-finite values are skipped (they have no place on a log axis). Used by the workflow's report
(rules/reconstruct.smk: ``loss_curve``).
"""

from __future__ import annotations

import argparse
import csv
import html
import math
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from havefun.io import atomic_path

__all__ = ["read_losses", "loss_curve_svg", "contact_sheet", "main"]

#: columns of losses.csv that are not loss terms
NON_LOSS = ("step", "verts", "lr", "seconds")

_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173")


def read_losses(path) -> tuple[list[float], dict[str, list[float]]]:
    """``(steps, {term: values})`` from a losses.csv; a clear error for a missing or malformed file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"plots: no loss log at {path}")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "step" not in rows[0]:
        raise ValueError(f"plots: {path} has no 'step' column or no rows (is it a reconstruction's losses.csv?)")
    terms = [k for k in rows[0] if k not in NON_LOSS]

    def num(x: str) -> float:
        try:
            return float(x)
        except (TypeError, ValueError):
            return float("nan")

    steps = [num(r["step"]) for r in rows]
    return steps, {t: [num(r.get(t)) for r in rows] for t in terms}


def loss_curve_svg(steps: Sequence[float], series: dict[str, Sequence[float]], title: str = "",
                   width: int = 720, height: int = 420) -> str:
    """An SVG line chart of ``series`` against ``steps`` with a log-scale y axis."""
    left, right, top, bottom = 64, 170, 30 if title else 12, 40
    pw, ph = width - left - right, height - top - bottom
    pts = [(s, v) for ys in series.values() for s, v in zip(steps, ys) if math.isfinite(s) and math.isfinite(v) and v > 0]
    if not pts:
        raise ValueError("plots: no positive finite loss values to draw")
    x0, x1 = min(p[0] for p in pts), max(p[0] for p in pts)
    if x1 <= x0:
        x1 = x0 + 1
    lo, hi = math.floor(math.log10(min(p[1] for p in pts))), math.ceil(math.log10(max(p[1] for p in pts)))
    if hi <= lo:
        hi = lo + 1

    def X(s: float) -> float:
        return left + (s - x0) / (x1 - x0) * pw

    def Y(v: float) -> float:
        return top + (hi - math.log10(v)) / (hi - lo) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
           'font-family="sans-serif" font-size="11">', f'<rect width="{width}" height="{height}" fill="white"/>']
    if title:
        out.append(f'<text x="{left}" y="18" font-size="13">{html.escape(title)}</text>')
    for e in range(lo, hi + 1):  # decades
        y = Y(10.0 ** e)
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{left + pw}" y2="{y:.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">1e{e}</text>')
    raw = (x1 - x0) / 5  # step ticks at a "nice" spacing (1, 2 or 5 times a power of ten)
    mag = 10.0 ** math.floor(math.log10(raw))
    spacing = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    s = math.ceil(x0 / spacing) * spacing
    while s <= x1 + 1e-9:
        out.append(f'<text x="{X(s):.1f}" y="{top + ph + 16}" text-anchor="middle">{s:g}</text>')
        s += spacing
    out.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
    out.append(f'<text x="{left + pw / 2}" y="{height - 6}" text-anchor="middle">iteration</text>')
    for i, (name, ys) in enumerate(series.items()):
        seg = [(X(s), Y(v)) for s, v in zip(steps, ys) if math.isfinite(s) and math.isfinite(v) and v > 0]
        if not seg:
            continue
        colour = _COLOURS[i % len(_COLOURS)]
        wide = 2.4 if name == "total" else 1.2
        out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="{wide}" points="'
                   + " ".join(f"{x:.1f},{y:.1f}" for x, y in seg) + '"/>')
        ly = top + 12 + 15 * i
        out.append(f'<line x1="{left + pw + 10}" y1="{ly - 4}" x2="{left + pw + 30}" y2="{ly - 4}" stroke="{colour}" stroke-width="{wide}"/>')
        out.append(f'<text x="{left + pw + 36}" y="{ly}">{html.escape(name)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = np.ascontiguousarray(img.copy())
    scale = max(img.shape[0] / 320.0, 0.35)
    cv2.putText(img, text, (4, int(14 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, (20, 20, 20), 1, cv2.LINE_AA)
    return img


def contact_sheet(
    rows: Union[dict, Sequence[np.ndarray]],
    path=None,
    *,
    columns: int = 8,
    tile: int = 160,
    labels: bool = True,
) -> np.ndarray:
    """A grid PNG of frames: one row per entry of ``rows`` (the animate app's motions, a subject's
    maps in ``python -m havefun.data.format.contact_sheet``).

    Args:
        rows: ``{label: frames [T, H, W, 3] uint8}`` (e.g. one motion each) or a sequence of
            frame arrays; each row shows ``columns`` frames evenly spaced over its clip.
        path: where to write the PNG (atomically); None to only return the image.
        tile: tile size in pixels; labels: write the row label and frame index on each tile.
    Returns:
        uint8 ``[rows·tile, columns·tile, 3]``.
    """
    import cv2

    items = list(rows.items()) if isinstance(rows, dict) else [(str(i), r) for i, r in enumerate(rows)]
    if not items:
        raise ValueError("contact_sheet(): no rows given")
    lines = []
    for label, frames in items:
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"contact_sheet(): row {label!r} must be frames [T, H, W, 3], got {frames.shape}")
        idx = np.linspace(0, len(frames) - 1, min(columns, len(frames))).round().astype(int)
        tiles = []
        for i in idx:
            t = cv2.resize(frames[i], (tile, tile), interpolation=cv2.INTER_AREA)
            if t.dtype != np.uint8:
                t = (np.clip(t, 0, 1) * 255).round().astype(np.uint8)
            tiles.append(_label(t, f"{label} {i}") if labels else t)
        tiles += [np.full((tile, tile, 3), 255, np.uint8)] * (columns - len(tiles))
        lines.append(np.concatenate(tiles, 1))
    sheet = np.concatenate(lines, 0)
    if path is not None:
        import imageio.v3 as iio

        with atomic_path(Path(path)) as tmp:
            iio.imwrite(tmp, sheet)
    return sheet


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m havefun.plots", description=__doc__.split("\n\n")[0])
    p.add_argument("losses", help="a reconstruction's losses.csv")
    p.add_argument("out", help="the SVG to write")
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    try:
        steps, series = read_losses(a.losses)
        svg = loss_curve_svg(steps, series, title=a.title)
    except (FileNotFoundError, ValueError) as e:
        print(f"plots: error: {e}")
        return 1
    with atomic_path(Path(a.out)) as tmp:
        Path(tmp).write_text(svg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
