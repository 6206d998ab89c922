# @package _global_
guidance:
  backend: none
