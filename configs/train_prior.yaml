# python -m havefun.guidance.train_prior kind=hand out=results/prior/hand/prior.pt [prior_preset=cpu|gpu|test] [eval=true]
# Schema: havefun/config/prior.py (TrainPriorAppConfig); the presets themselves are train_prior.preset().
defaults:
  - train_prior_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_

kind: ???
out: ???
