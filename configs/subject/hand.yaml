# @package _global_
# Hand (paper Eq. 11): texture + mask + λ_lap · Laplacian normal loss; no normal/depth supervision.
kind: hand
loss:
  rgb: 1.0
  perceptual: 0.1
  normal: 0.0
  depth: 0.0
  mask: 2.0
  lap: 1.0
  crops: false
