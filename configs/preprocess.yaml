# python -m havefun.preprocess photos=DIR out_dir=OUT kind=body|hand (docs/PHOTOS.md)
defaults:
  - preprocess_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_
