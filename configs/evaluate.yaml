# python -m havefun.evaluate run_dir=RUN [subject_dir=DIR] [out_dir=DIR]
defaults:
  - evaluate_schema
  - _self_

run_dir: ???

hydra:
  run:
    dir: ${run_dir}/eval
  output_subdir: null
  job:
    chdir: false
