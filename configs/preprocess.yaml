# python -m havefun.preprocess photos=DIR out_dir=OUT kind=body|hand (docs/PHOTOS.md)
defaults:
  - preprocess_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
