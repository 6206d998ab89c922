# @package _global_
# Body (paper Eq. 10): texture + normal + depth + mask, head and hand crops.
kind: body
loss:
  rgb: 1.0
  perceptual: 0.1
  normal: 0.5
  depth: 0.5
  mask: 2.0
  lap: 0.0
  crops: true
