# @package _global_
# The project's own view-conditioned prior, trained on the benchmark's prior split
# (python -m havefun.guidance.train_prior, or the workflow's train_prior rule). Schema: havefun/guidance/base.py GuidanceConfig.
guidance:
  backend: own
  checkpoint: ???
