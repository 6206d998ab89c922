# @package _global_
# Hand (paper Eq. 11): texture + mask + λ_lap · Laplacian normal loss; no normal/depth supervision.
# The CPU default preset changes some weights for this kind (mask 0.25): configs/preset_kind/default_hand.yaml.
kind: hand
loss:
  rgb: 1.0
  perceptual: 0.1
  normal: 0.0
  depth: 0.0
  mask: 2.0
  lap: 1.0
  crops: false
  sdf_residual: 10.0
  sdf_unseen_weight: 10.0
# issue 18, chosen on val (docs/RESULTS.md, "Quality changes, measured on val"): the SDF residual prior,
# 10x where no training view sees the template (one watertight component instead of ~4). The learned
# canonical offset (model.offset) made up for the benchmark's un-aligned fitted translations; with them
# root-aligned it moves the hand off its photos (val masked PSNR 13.3 with it, 19.2 without): off.
# issue 18, round 2 (docs/RESULTS.md, "The initial fit, outline-free colours, texture smoothness"): the SDF residual
# prior 10 (was 1): the fitted template is nearly the true hand, and the four noisy photos pull it off (val: IoU
# 0.968 -> 0.973, Chamfer 0.06 -> 0.04 cm)
