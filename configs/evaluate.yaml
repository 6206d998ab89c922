# python -m havefun.evaluate run_dir=RUN [subject_dir=DIR] [out_dir=DIR] [model_dir=DIR: the SMPL-X / MANO file, if it moved]
defaults:
  - evaluate_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_

run_dir: ???
