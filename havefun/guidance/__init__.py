"""Few-shot guidance: score distillation (paper Eq. 12) from a view-conditioned diffusion prior.

Backends behind :class:`ViewConditionedPrior`: :class:`~havefun.guidance.zero123.Zero123Prior` (a local
Zero123 / Zero123-XL checkpoint in the diffusers layout, docs/GUIDANCE.md) and
:class:`~havefun.guidance.own_prior.OwnPrior` (the project's own prior, trained by
``python -m havefun.guidance.train_prior``), loaded by :func:`~havefun.guidance.priors.make_prior`;
``diffusers`` is only imported when a Zero123 checkpoint loads.
"""

from havefun.guidance.base import (
    BACKENDS,
    PAPER_LAMBDA_SDS,
    WEIGHTINGS,
    GraphedForward,
    GuidanceConfig,
    ViewConditionedPrior,
    default_lambda_sds,
    relative_view,
    sample_novel_views,
    sample_timesteps,
    score_distillation,
    sds_weight,
)
from havefun.guidance.priors import make_prior

__all__ = [
    "ViewConditionedPrior",
    "GuidanceConfig",
    "PAPER_LAMBDA_SDS",
    "BACKENDS",
    "WEIGHTINGS",
    "default_lambda_sds",
    "relative_view",
    "sample_novel_views",
    "sample_timesteps",
    "sds_weight",
    "score_distillation",
    "GraphedForward",
    "make_prior",
]
