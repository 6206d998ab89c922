"""Fit the Anny body / hand to a preprocessed album and write a subject: a Hydra app over
:mod:`havefun.fitting`.

``python -m havefun.fit preprocessed=OUT subject_dir=SUBJECT kind=body [height_m=1.75] [eval_from=BENCH_SUBJECT]``

The subject (docs/DATA.md) is what ``havefun.reconstruct data.subject_dir=SUBJECT`` reads. See
docs/PHOTOS.md. ``SUBJECT`` must be new, empty or a subject folder (``subject.json``), and not
``preprocessed`` / ``eval_from`` nor inside or above them; it is replaced atomically, so a failed fit
leaves an earlier subject as it was (docs/RELIABILITY.md).
"""

from __future__ import annotations

from havefun.app import hydra_app
from havefun.config import FitAppConfig, library_config, register_configs
from havefun.data import DatasetError
from havefun.fitting.fit import FitConfig

__all__ = ["FitAppConfig", "main"]


def run(cfg: FitAppConfig):
    import torch

    from havefun.fitting.fit import fit_album
    from havefun.io import check_out_dir

    check_out_dir(cfg.subject_dir, app="fit", key="subject_dir", markers=("subject.json",),
                  inputs={"preprocessed": cfg.preprocessed, "eval_from": cfg.eval_from})
    if cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    lib = library_config(cfg, FitConfig)
    out = fit_album(cfg.preprocessed, cfg.subject_dir, lib, eval_from=cfg.eval_from, name=cfg.name)
    print(f"fit: subject written to {out}")
    return out


@hydra_app("fit", register=register_configs, required=("preprocessed", "subject_dir"),
           example="preprocessed=OUT subject_dir=SUBJECT kind=body", errors=(DatasetError,))
def main(cfg: FitAppConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
