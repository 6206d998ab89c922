# python -m havefun.fit preprocessed=OUT subject_dir=SUBJECT kind=body|hand (docs/PHOTOS.md)
defaults:
  - fit_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_
