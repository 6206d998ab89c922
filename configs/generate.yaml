# python -m havefun.generate kind=body split=eval index=0 out_dir=DIR [resolution=512] [noise_level=1] [body_model=smplx | hand_model=mano model_dir=DIR]
defaults:
  - generate_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_
