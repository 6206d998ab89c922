"""The FS-Anny benchmarks: :mod:`~havefun.data.benchmark.generator` renders subjects of the dataset
format from identities (:mod:`~havefun.data.benchmark.appearance`) and poses
(:mod:`~havefun.data.benchmark.poses`). ``python -m havefun.data.benchmark`` generates whole splits.
"""

from havefun.data.benchmark import generator
from havefun.data.benchmark.generator import *  # noqa: F401,F403 (its __all__)

# the public names are the submodules' own lists, not a copy of them
__all__ = [*generator.__all__]
