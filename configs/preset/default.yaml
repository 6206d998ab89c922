# @package _global_
# The embedded CPU default: small images, a small grid and texture table; about a minute a subject on 2 cores.
data:
  resolution: 128
model:
  grid: "48"
  grid_shape: box
  texture:
    log2_hashmap_size: 16
loss:
  crop_resolution: 64
optim:
  checkpoint_every: 100
