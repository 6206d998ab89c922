# @package _global_
optim:
  iterations: 400
