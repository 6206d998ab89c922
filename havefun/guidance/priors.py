"""The prior factory: :func:`make_prior` loads the backend a :class:`~havefun.guidance.base.GuidanceConfig`
names (:class:`~havefun.guidance.zero123.Zero123Prior`, :class:`~havefun.guidance.own_prior.OwnPrior`).

It lives apart from :mod:`havefun.guidance.base` because the backends import ``base``; importing a
backend is cheap (``diffusers`` / ``transformers`` load only when a Zero123 checkpoint does).
"""

from __future__ import annotations

from typing import Optional, Union

import torch

from havefun.guidance.base import GuidanceConfig, ViewConditionedPrior
from havefun.guidance.own_prior import OwnPrior
from havefun.guidance.zero123 import Zero123Prior

__all__ = ["make_prior"]


def make_prior(cfg: GuidanceConfig, device: Union[str, torch.device] = "cpu", kind: Optional[str] = None) -> Optional[ViewConditionedPrior]:
    """Load the prior ``cfg`` names on ``device`` (None for ``backend="none"``); ``kind`` (body | hand)
    makes the messages about a missing own prior name the right training command."""
    if cfg.backend == "none":
        return None
    if cfg.backend == "zero123":
        return Zero123Prior.from_pretrained(cfg.checkpoint, device=device, precision=cfg.precision,
                                            weighting=cfg.weighting, grad_clip=cfg.grad_clip, cuda_graph=cfg.cuda_graph)
    if cfg.backend == "own":
        return OwnPrior.from_checkpoint(cfg.checkpoint, device=device, kind=kind, precision=cfg.precision,
                                        weighting=cfg.weighting, grad_clip=cfg.grad_clip, cuda_graph=cfg.cuda_graph)
    raise ValueError(f"make_prior(): unknown backend {cfg.backend!r}")  # pragma: no cover (validated)
