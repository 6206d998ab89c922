"""Fit the Anny body / hand to a preprocessed album and write a subject: a Hydra app over
:mod:`havefun.fitting`.

``python -m havefun.fit preprocessed=OUT subject_dir=SUBJECT kind=body [height_m=1.75] [eval_from=BENCH_SUBJECT]``

The subject (docs/DATA.md) is what ``havefun.reconstruct data.subject_dir=SUBJECT`` reads. See
docs/PHOTOS.md. ``SUBJECT`` must be new, empty or a subject folder (``subject.json``), and not
``preprocessed`` / ``eval_from`` nor inside or above them; it is replaced atomically, so a failed fit
leaves an earlier subject as it was (docs/RELIABILITY.md).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields
from typing import Optional

from omegaconf import MISSING

from havefun.fitting.fit import FitConfig

__all__ = ["FitAppConfig", "main"]


@dataclass
class FitAppConfig(FitConfig):
    preprocessed: str = MISSING  # the preprocess stage's output folder
    subject_dir: str = MISSING  # the subject to write
    name: Optional[str] = None  # subject name (default: the folder name)
    eval_from: Optional[str] = None  # copy this subject's eval split in (benchmarks)
    threads: Optional[int] = 1  # torch intra-op threads (None = torch's default)


def run(cfg: FitAppConfig):
    import torch

    from havefun.fitting.fit import fit_album
    from havefun.io import check_out_dir

    check_out_dir(cfg.subject_dir, app="fit", key="subject_dir", markers=("subject.json",),
                  inputs={"preprocessed": cfg.preprocessed, "eval_from": cfg.eval_from})
    if cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    lib = FitConfig(**{f.name: getattr(cfg, f.name) for f in fields(FitConfig)})
    out = fit_album(cfg.preprocessed, cfg.subject_dir, lib, eval_from=cfg.eval_from, name=cfg.name)
    print(f"fit: subject written to {out}")
    return out


def _register():
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="fit_schema", node=FitAppConfig)


_register()


def main() -> None:
    from havefun.io import one_line_errors, require_arguments
    from havefun.io.signals import exit_on_sigterm

    exit_on_sigterm()  # a scheduler's SIGTERM (scancel, time limit) still cleans up temporaries
    require_arguments("fit", ["preprocessed", "subject_dir"], example="preprocessed=OUT subject_dir=SUBJECT kind=body", config="fit")
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path="../configs", config_name="fit")
    def _app(cfg) -> None:
        from havefun.data import DatasetError

        with one_line_errors("fit", (DatasetError,)):
            run(OmegaConf.to_object(cfg))

    _app()


if __name__ == "__main__":
    main()
