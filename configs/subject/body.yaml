# @package _global_
# Body (paper Eq. 10): texture + normal + depth + mask, head and hand crops.
# The CPU default preset changes some weights for this kind (mask 0.5, sdf_residual 10, lap 1): configs/preset_kind/default_body.yaml.
kind: body
loss:
  rgb: 1.0
  perceptual: 0.1
  normal: 0.5
  depth: 0.5
  mask: 2.0
  lap: 0.0
  crops: true
optim:
  # issue 18, round 2 (docs/RESULTS.md, "The initial fit, outline-free colours, texture smoothness"): the body's SDF
  # moves 0.02 cells a step (the hand's 0.05 default): val IoU 0.81 -> 0.86, LPIPS 0.090 -> 0.071, loose faces 2 % -> 0.4 %
  lr_sdf: 0.02
