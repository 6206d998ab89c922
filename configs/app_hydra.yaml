# @package _global_
# The apps' Hydra settings (every app's defaults list names this; reconstruct overrides the run folder):
# no run folder of Hydra's own, no .hydra/ copy of the config, the working directory unchanged.
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
