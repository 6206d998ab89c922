# @package _global_
optim:
  iterations: 300
