"""The FS-Anny benchmarks: :mod:`~havefun.data.benchmark.generator` renders subjects of the dataset
format from identities (:mod:`~havefun.data.benchmark.appearance`) and poses
(:mod:`~havefun.data.benchmark.poses`). ``python -m havefun.data.benchmark`` generates whole splits.
"""

from havefun.data.benchmark.generator import (
    EVAL_SEED_BASE,
    PRIOR_SEED_BASE,
    SPLITS,
    TRAIN_AZIMUTHS,
    VAL_SEED_BASE,
    BenchmarkConfig,
    Identity,
    NoiseConfig,
    fit_view_cameras,
    generate_split,
    generate_subject,
    make_identity,
    posed_vertices,
    render_truth,
    subject_name,
    subject_seed,
)

__all__ = [
    "NoiseConfig",
    "BenchmarkConfig",
    "TRAIN_AZIMUTHS",
    "EVAL_SEED_BASE",
    "VAL_SEED_BASE",
    "PRIOR_SEED_BASE",
    "SPLITS",
    "subject_seed",
    "subject_name",
    "generate_subject",
    "generate_split",
    "Identity",
    "make_identity",
    "render_truth",
    "posed_vertices",
    "fit_view_cameras",
]
