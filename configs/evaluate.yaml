# python -m havefun.evaluate run_dir=RUN [subject_dir=DIR] [out_dir=DIR] [model_dir=DIR: the SMPL-X / MANO file, if it moved]
defaults:
  - evaluate_schema
  - override hydra/job_logging: stdout
  - _self_

run_dir: ???

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
