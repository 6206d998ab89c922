# @package _global_
# Hand: 2,000 iterations, lr 0.05.
optim:
  iterations: 2000
  lr: 0.05
  milestones: []
