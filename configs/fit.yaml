# python -m havefun.fit preprocessed=OUT subject_dir=SUBJECT kind=body|hand (docs/PHOTOS.md)
defaults:
  - fit_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
