"""Few-shot guidance: score distillation (paper Eq. 12) from a view-conditioned diffusion prior.

Backends behind :class:`ViewConditionedPrior`: :class:`~havefun.guidance.zero123.Zero123Prior` (a local
Zero123 / Zero123-XL checkpoint in the diffusers layout, docs/GUIDANCE.md) and
:class:`~havefun.guidance.own_prior.OwnPrior` (the project's own prior, trained by
``python -m havefun.guidance.train_prior``). Backend modules load lazily (``diffusers`` is only
needed for Zero123).
"""

from havefun.guidance.base import (
    BACKENDS,
    PAPER_LAMBDA_SDS,
    WEIGHTINGS,
    GraphedForward,
    GuidanceConfig,
    ViewConditionedPrior,
    default_lambda_sds,
    make_prior,
    relative_view,
    sample_novel_views,
    sample_timesteps,
    score_distillation,
    sds_weight,
)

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
