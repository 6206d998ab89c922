# python -m havefun.tables table=comparison 'inputs=[RUN/eval/metrics.json,...]' out_dir=results/tables
defaults:
  - tables_schema
  - override hydra/job_logging: stdout
  - _self_

out_dir: ???

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
