# @package _global_
# The project's own view-conditioned prior (trained on the benchmark's prior split).
guidance:
  backend: own
  checkpoint: ???
