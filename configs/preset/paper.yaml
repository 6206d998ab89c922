# @package _global_
# The paper's setting (supplement "Implementation Details"): 512² images, the 128-class tet grid
# (~277k vertices / 1.5M tets), hash grid 16 levels up to 2048 with 2^19 entries, 256² crops. GPU.
data:
  resolution: 512
model:
  grid: paper
  grid_shape: cube
  texture:
    log2_hashmap_size: 19
loss:
  crop_resolution: 256
optim:
  checkpoint_every: 1000
  log_every: 50
