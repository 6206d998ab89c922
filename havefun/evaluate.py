"""Evaluate a reconstructed avatar on its subject's evaluation views: a Hydra app.

``python -m havefun.evaluate run_dir=RUN [subject_dir=DIR] [out_dir=DIR]``

Renders the avatar in the canonical pose from every evaluation camera (24 sphere-distributed
views for the benchmarks) and compares with the truth: PSNR (full image and masked), SSIM (white
background) and LPIPS-VGG when its real weights are available locally (otherwise reported as
unavailable, never as a number from a random backbone), plus mask IoU. Writes ``metrics.json``
(per view and mean) and ``eval_grid.png`` (prediction | truth | error) into ``out_dir``
(default ``RUN/eval``). Also reports the metrics over the views the training shots do not cover
(``unseen``: views whose azimuth is more than 30° from every training view's), and over one fixed set
for every shot count (``unseen_by_2``: the views unseen by the first two training images, which every
run trains on), so runs with 2, 4 and 8 shots are compared on the same views.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from havefun.config import EvaluateConfig, register_configs

__all__ = ["evaluate", "unseen_views", "REF_SHOTS", "main"]

#: the shot count whose unseen views form the fixed comparison set ``unseen_by_2`` of every run
REF_SHOTS = 2


def unseen_views(eval_frames, train_frames, min_gap_deg: float = 30.0) -> list[int]:
    """Indices of evaluation views whose viewing direction is more than ``min_gap_deg`` away (in
    azimuth) from every training view's."""
    train_az = [f.view.azimuth for f in train_frames if f.view is not None]
    out = []
    for i, f in enumerate(eval_frames):
        if f.view is None or not train_az:
            continue
        gap = min(abs((f.view.azimuth - a + 180.0) % 360.0 - 180.0) for a in train_az)
        if gap > min_gap_deg:
            out.append(i)
    return out


def evaluate(cfg: EvaluateConfig) -> dict:
    """Evaluate one run; returns the metrics dict written to ``metrics.json``."""
    import imageio.v3 as iio

    from havefun.avatar import Avatar
    from havefun.data.loader import load_subject
    from havefun.io import atomic_path
    from havefun.metrics import evaluate_views, image_grid, write_metrics_json
    from havefun.reconstruct import resolve_device

    from havefun.io import check_out_dir, ensure_dir

    if cfg.chunk < 1:
        raise ValueError(f"chunk (views rendered per call) must be >= 1, got {cfg.chunk}")
    run = Path(cfg.run_dir)
    meta_path = run / "meta.json"
    if not (run / "avatar.pt").is_file():
        raise FileNotFoundError(f"evaluate: no avatar.pt in {run} (did the reconstruction finish?)")
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    subject_dir = cfg.subject_dir or meta.get("subject")
    if not subject_dir:
        raise ValueError("evaluate: subject_dir is not given and the run's meta.json does not name it")
    out_dir = check_out_dir(cfg.out_dir if cfg.out_dir else run / "eval", app="evaluate", markers=("metrics.json",),
                            own=("eval_grid.png",), inputs={"subject_dir": subject_dir}, parents_ok={"run_dir": run})
    device = resolve_device(cfg.device)
    subject = load_subject(subject_dir, splits=("train", "eval"))
    avatar = Avatar.load(run / "avatar.pt", device=device, model_dir=cfg.model_dir)
    if avatar.model.kind != subject.meta.kind or avatar.model.model_id != subject.meta.model:
        made = f" (it was reconstructed from {meta['subject']})" if meta.get("subject") else ""
        raise ValueError(f"the avatar in {run} is a {avatar.model.kind} avatar of the {avatar.model.model_id!r} model, but the subject at "
                         f"{subject_dir} is a {subject.meta.kind} of the {subject.meta.model!r} model{made}; pass its own subject_dir")
    ev = subject.batch("eval", device=device)
    cams = ev["cameras"]
    with torch.no_grad():
        mesh = avatar.extract()
        preds, masks = [], []
        for i in range(0, len(cams), cfg.chunk):
            sl = slice(i, i + cfg.chunk)
            out = avatar.render(cams[sl], ev["pose"][sl], ev["expression"][sl], ev["transl"][sl], mesh=mesh)
            preds.append(out.rgb.clamp(0, 1))
            masks.append(out.mask.clamp(0, 1))
    pred = torch.cat(preds)
    pmask = torch.cat(masks)
    metrics = evaluate_views(pred, ev["rgb"], ev["mask"], pred_mask=pmask)
    shots = int(meta.get("shots", len(subject.train)))
    # ``unseen``: the views this run's shots miss; ``unseen_by_2``: one fixed set for every shot count,
    # the views the first REF_SHOTS training images miss (a run with N shots trains on the first N)
    for key, train in (("unseen", subject.train[:shots]), ("unseen_by_2", subject.train[:REF_SHOTS])):
        views = unseen_views(subject.eval, train)
        if views:
            u = torch.tensor(views, device=device)
            metrics[key] = evaluate_views(pred[u], ev["rgb"][u], ev["mask"][u], pred_mask=pmask[u])
            metrics[key]["views"] = views
    ensure_dir(out_dir)
    grid = image_grid(pred.cpu(), ev["rgb"].cpu())
    with atomic_path(out_dir / "eval_grid.png") as tmp:
        iio.imwrite(tmp, grid)
    info = {"run_dir": str(run), "subject": str(subject_dir), "method": meta.get("method"), "variant": meta.get("variant", ""), "shots": shots,
            "kind": subject.meta.kind, "model": subject.meta.model, "n_views": len(cams)}
    write_metrics_json(out_dir / "metrics.json", metrics, info)
    return metrics


register_configs()


def main() -> None:
    from havefun.io import one_line_errors, require_arguments
    from havefun.io.signals import exit_on_sigterm

    exit_on_sigterm()  # a scheduler's SIGTERM (scancel, time limit) still cleans up temporaries
    require_arguments("evaluate", ["run_dir"], example="run_dir=results/reconstruct/RUN")
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path="../configs", config_name="evaluate")
    def _app(cfg) -> None:
        from havefun.reconstruct import ReconstructionError

        with one_line_errors("evaluate", (ReconstructionError,)):
            m = evaluate(OmegaConf.to_object(cfg))
        print(json.dumps({k: v for k, v in m.items() if not isinstance(v, (list, dict))}, indent=1, default=str))

    _app()


if __name__ == "__main__":
    main()
