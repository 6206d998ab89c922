# @package _global_
# Body: 17,000 iterations, lr 0.05 ×0.1 at 7,500 and 15,000.
optim:
  iterations: 17000
  lr: 0.05
  milestones: [7500, 15000]
  gamma: 0.1
