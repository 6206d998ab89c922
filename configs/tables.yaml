# python -m havefun.tables table=comparison 'inputs=[RUN/eval/metrics.json,...]' out_dir=results/tables
defaults:
  - tables_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_

out_dir: ???
