# @package _global_
# A Zero123 / Zero123-XL checkpoint in the diffusers layout from a local path (docs/GUIDANCE.md).
guidance:
  backend: zero123
  checkpoint: ???
  resolution: 256
