# @package _global_
# Tiny: for tests and the CI workflow run (seconds).
data:
  resolution: 48
model:
  grid: "16"
  grid_shape: box
  texture:
    n_levels: 4
    max_res: 64
    log2_hashmap_size: 12
loss:
  crop_resolution: 24
  perceptual_kind: ssim   # seconds-long test runs (1 - SSIM: no network)
optim:
  iterations: 6
  checkpoint_every: 3
  log_every: 1
