# @package _global_
# A Zero123 / Zero123-XL checkpoint in the diffusers layout (docs/GUIDANCE.md), from a local path.
guidance:
  backend: zero123
  checkpoint: ???
  resolution: 256
