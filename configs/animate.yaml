# python -m havefun.animate run_dir=RUN [motions=[walk,wave]] [bvh=[clip.bvh]] [resolution=256] [orbit=0] [out_dir=RUN/animate] [export=true] [model_dir=DIR]
# Schema: havefun/config/reconstruct.py (AnimateConfig); a typo or a bad value fails before any work starts.
defaults:
  - animate_schema
  - app_hydra                  # the apps' shared hydra: block
  - override hydra/job_logging: stdout
  - _self_

run_dir: ???
