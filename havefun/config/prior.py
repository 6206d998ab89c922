"""The schema of ``guidance.train_prior``: a preset (:func:`havefun.guidance.train_prior.preset`) and the few
settings a user changes. See :mod:`havefun.config`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from omegaconf import MISSING

__all__ = ["TrainPriorAppConfig"]


@dataclass
class TrainPriorAppConfig:
    """The Hydra app's schema (``configs/train_prior.yaml``): a preset (``prior_preset``: ``cpu`` | ``gpu`` | ``test``,
    see :func:`preset`) and the few settings a user changes; None keeps the preset's value."""

    kind: str = MISSING  # body | hand
    out: str = MISSING  # checkpoint path (.pt)
    prior_preset: str = "cpu"  # cpu | gpu | test (named so: `preset` is the reconstruction's config group)
    steps: Optional[int] = None
    batch_size: Optional[int] = None
    identities: Optional[int] = None  # training identities of the prior split
    device: Optional[str] = None
    threads: Optional[int] = None
    workers: Optional[int] = None  # processes rendering the data
    cache_dir: Optional[str] = None
    resume: bool = True
    progress: bool = True
    eval: bool = False  # then evaluate on held-out prior identities (<out>.eval.json / .png)
    eval_identities: int = 4
    eval_steps: int = 30
    eval_guidance: float = 2.0
    eval_samples: int = 2
