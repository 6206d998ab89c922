"""Where one run's evaluation error differs from another's, on the same subject (a script, not a test): the
split behind docs/RESULTS.md's "Where the hand's gap to `template` is now" (issue 18, round 6).

    python benchmarks/gap.py RUN_A RUN_B [RUN_A2 RUN_B2 ...] [--supersample 4] [--wrist-cm 2] [--band-px 3] [--swap]

Each pair is two finished runs (``avatar.pt`` and ``meta.json``, e.g. HaveFun and ``method=template``) of one
subject. Both are rendered in the subject's evaluation views as ``havefun.evaluate`` renders them (root-aligned,
antialiased, at the views' resolution), and each one's squared error to the truth (summed over the views'
pixels, mean over the colour channels) is split into four disjoint parts that add up to the whole:

* ``wrist``: pixels where either avatar's visible canonical surface lies within ``--wrist-cm`` of the plane of
  one of the template's openings (the Anny / MANO hand's open wrist; empty for a closed template such as the body);
* ``outline``: the other pixels within ``--band-px`` of the true silhouette's edge;
* ``inside``: the other pixels of the true silhouette;
* ``outside``: the rest (background the avatar covers by mistake).

Then each run's masked PSNR (as the evaluation computes it) rendered as above and supersampled
``--supersample``× and box-filtered, which tells how much of a difference at the outline is the
rasterizer's antialiasing rather than the surface.

``--swap`` instead renders each run's surface with each run's texture field (masked PSNR and LPIPS of the four):
whether a difference lies in the surface or in the colours (docs/RESULTS.md round 7).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("wrist", "outline", "inside", "outside")


def _load(run: Path):
    from havefun.avatar import Avatar
    from havefun.data import load_subject
    from havefun.evaluate import aligned_eval_batch

    meta_path = run / "meta.json"
    if not (run / "avatar.pt").is_file() or not meta_path.is_file():
        raise SystemExit(f"gap.py: {run} is not a finished run (it needs avatar.pt and meta.json)")
    meta = json.loads(meta_path.read_text())
    subject = load_subject(meta["subject"], splits=("train", "eval"))
    avatar = Avatar.load(run / "avatar.pt", device="cpu")
    return meta, aligned_eval_batch(subject, avatar), avatar


def _load_pair(run_a, run_b):
    """The two runs' ``_load`` results; they must be runs of one subject."""
    loaded = [_load(Path(r)) for r in (run_a, run_b)]
    if loaded[0][0]["subject"] != loaded[1][0]["subject"]:
        raise SystemExit(f"gap.py: {run_a} and {run_b} are runs of different subjects")
    return loaded


def _render(avatar, ev, supersample: int = 1, chunk: int = 4):
    """``(rgb [N, H, W, 3], mask [N, H, W], canonical surface point [N, H, W, 3] and covered [N, H, W] or None)``
    in the eval views; supersampled renders are box-filtered back to the views' resolution (no points then)."""
    import torch
    import torch.nn.functional as F

    from havefun.render import interpolate

    cams = ev["cameras"]
    W, H = cams.resolution
    rgbs, masks, points, covered = [], [], [], []
    with torch.no_grad():
        mesh = avatar.extract()
        for i in range(0, len(cams), chunk):
            sl = slice(i, i + chunk)
            c = cams[sl] if supersample == 1 else cams[sl].resize(W * supersample, H * supersample)
            out = avatar.render(c, ev["pose"][sl], ev["expression"][sl], ev["transl"][sl], mesh=mesh)
            rgb, mask = out.rgb.clamp(0, 1), out.mask.clamp(0, 1)
            if supersample > 1:
                rgb = F.avg_pool2d(rgb.permute(0, 3, 1, 2), supersample).permute(0, 2, 3, 1)
                mask = F.avg_pool2d(mask.permute(0, 3, 1, 2), supersample).permute(0, 2, 3, 1)
            else:
                points.append(interpolate(mesh.verts.detach().float().contiguous(), out.rast, mesh.faces))
                covered.append(out.rast[..., 3] > 0)
            rgbs.append(rgb)
            masks.append(mask[..., 0])
    return torch.cat(rgbs), torch.cat(masks), ((torch.cat(points), torch.cat(covered)) if points else None)


def _near_openings(avatar, points, covered, cm: float):
    """bool ``[N, H, W]``: ``covered`` pixels whose canonical point lies within ``cm`` of an opening's plane (and
    within 1.5 radii of its axis) of ``avatar``'s template."""
    from havefun.geometry.openings import template_openings

    op = template_openings(avatar.template_verts, avatar.model.faces)
    h, r = op.height_radius(points)  # [N, H, W, K]
    near = ((h.abs() < cm / 100.0) & (r < 1.5 * op.radii.to(points))).any(-1)
    return near & covered


def gap(run_a, run_b, *, supersample: int = 4, wrist_cm: float = 2.0, band_px: int = 3) -> dict:
    """The split of the two runs' squared errors (see the module's docstring). Returns ``{"subject", "a", "b"}``
    with, per run, ``total`` and the four parts (``wrist``, ``outline``, ``inside``, ``outside``, which add up to
    ``total``), ``psnr_masked`` and ``psnr_masked_ss`` (supersampled); ``pixels`` counts each part's pixels."""
    import torch
    import torch.nn.functional as F

    from havefun.metrics import psnr

    if supersample < 1 or band_px < 1 or wrist_cm < 0:
        raise ValueError(f"gap(): supersample and band_px must be >= 1 and wrist_cm >= 0, got {supersample}, {band_px}, {wrist_cm}")
    loaded = _load_pair(run_a, run_b)
    ev = loaded[0][1]
    gt_rgb, gt_mask = ev["rgb"], ev["mask"][..., 0]
    renders = [_render(av, e) for _, e, av in loaded]
    wrist = torch.zeros_like(gt_mask, dtype=torch.bool)
    if wrist_cm > 0:
        for (_, _, av), (_, _, (points, covered)) in zip(loaded, renders):
            wrist |= _near_openings(av, points, covered, wrist_cm)
    inside = gt_mask > 0.5
    k = 2 * band_px + 1
    m = inside.float()[:, None]
    edge = (F.max_pool2d(m, k, 1, band_px) - (-F.max_pool2d(-m, k, 1, band_px)))[:, 0] > 0
    parts = {"wrist": wrist, "outline": edge & ~wrist, "inside": inside & ~edge & ~wrist, "outside": ~inside & ~edge & ~wrist}
    out = {"subject": loaded[0][0]["subject"], "pixels": {p: int(v.sum()) for p, v in parts.items()}}
    for tag, (_, e, av), (rgb, _, _) in zip(("a", "b"), loaded, renders):
        err = (rgb - gt_rgb).square().mean(-1)
        row = {"run": str(run_a if tag == "a" else run_b), "total": float(err.sum())}
        row.update({p: float(err[v].sum()) for p, v in parts.items()})
        row["psnr_masked"] = float(psnr(rgb, gt_rgb, ev["mask"]).mean())
        if supersample > 1:
            ss_rgb, _, _ = _render(av, e, supersample)
            row["psnr_masked_ss"] = float(psnr(ss_rgb, gt_rgb, ev["mask"]).mean())
        out[tag] = row
    return out


def swap(run_a, run_b) -> dict:
    """Each run's surface rendered with each run's texture field (both are fields over the canonical space), in the
    eval views as :func:`gap` renders them. Returns ``{"subject", "cells": {"AA", "AB", "BA", "BB"}}``, the key's
    first letter the surface's run, its second the texture field's, each cell ``{"psnr_masked", "lpips"}`` (the
    evaluation's metrics; ``lpips`` None where LPIPS is unavailable): which of the two a difference lies in."""
    from havefun.metrics import evaluate_views

    loaded = dict(zip("AB", _load_pair(run_a, run_b)))
    cells = {}
    for g in "AB":
        _, ev, av = loaded[g]
        own = av.texture
        for t in "AB":
            av.texture = loaded[t][2].texture
            try:
                rgb, mask, _ = _render(av, ev)
            finally:
                av.texture = own
            m = evaluate_views(rgb, ev["rgb"], ev["mask"], mask[..., None])
            cells[g + t] = {"psnr_masked": m["psnr_masked"]["mean"], "lpips": m["lpips"]["mean"]}
    return {"subject": loaded["A"][0]["subject"], "cells": cells}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="pairs of run folders: RUN_A RUN_B [RUN_A2 RUN_B2 ...]")
    p.add_argument("--supersample", type=int, default=4)
    p.add_argument("--wrist-cm", type=float, default=2.0)
    p.add_argument("--band-px", type=int, default=3)
    p.add_argument("--json", help="also write the results (a list, one entry per pair) to this file")
    p.add_argument("--swap", action="store_true", help="instead: each surface with each texture field (swap())")
    a = p.parse_args(argv)
    if len(a.runs) % 2:
        p.error(f"runs come in pairs (A B), got {len(a.runs)}")
    pairs = list(zip(a.runs[::2], a.runs[1::2]))
    rows = []
    if a.swap:
        print("| subject | surface | texture field | mPSNR | LPIPS |")
        print("|---|---|---|---|---|")
    else:
        print("| subject | A | B | A − B | wrist | outline | inside | outside | mPSNR A / B | supersampled A / B |")
        print("|---|---|---|---|---|---|---|---|---|---|")
    for ra, rb in pairs:
        if a.swap:
            g = swap(ra, rb)
            for k, c in g["cells"].items():
                lp = "—" if c["lpips"] is None else f"{c['lpips']:.4f}"
                print(f"| {Path(g['subject']).name} | {k[0]} | {k[1]} | {c['psnr_masked']:.2f} | {lp} |", flush=True)
        else:
            g = gap(ra, rb, supersample=a.supersample, wrist_cm=a.wrist_cm, band_px=a.band_px)
            A, B = g["a"], g["b"]
            ss = f"{A['psnr_masked_ss']:.2f} / {B['psnr_masked_ss']:.2f}" if "psnr_masked_ss" in A else "—"
            print(f"| {Path(g['subject']).name} | {A['total']:.1f} | {B['total']:.1f} | {A['total'] - B['total']:+.1f} | "
                  + " | ".join(f"{A[q]:.1f} / {B[q]:.1f}" for q in PARTS)
                  + f" | {A['psnr_masked']:.2f} / {B['psnr_masked']:.2f} | {ss} |", flush=True)
        rows.append(g)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
