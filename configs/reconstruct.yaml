# python -m havefun.reconstruct data.subject_dir=DIR data.shots=4 out_dir=RUN [subject=hand] [preset=paper] [method=template]
#   [body_model=smplx | hand_model=mano] [model_dir=FOLDER] [model_options.gender=male]  (docs/BODY_MODELS.md)
# Schema: havefun/config/reconstruct.py (ReconstructConfig); a typo or a bad value fails before any work starts.
defaults:
  - reconstruct_schema
  - subject: body              # body | hand: the paper's per-kind losses
  - preset: default            # default (CPU, ~1 min) | paper (GPU, the paper's schedule) | test (seconds)
  - optional preset_kind: ${preset}_${subject}   # the preset's per-kind part (paper: schedules; default: loss weights)
  - guidance: none             # none | own | zero123
  - app_hydra                  # the apps' shared hydra: block (the run folder is out_dir here)
  - _self_

data:
  subject_dir: ???
  shots: 4
out_dir: ???

# the parametric model: Anny (open, the default) or the licensed SMPL-X / MANO files in model_dir
body_model: anny           # anny | smplx
hand_model: anny           # anny | mano
model_dir: null            # folder with SMPLX_<GENDER>.npz|pkl and MANO_<SIDE>.pkl (null: $HAVEFUN_MODEL_DIR)

hydra:
  run:
    dir: ${out_dir}
  sweep:
    dir: ${out_dir}
    subdir: ${hydra.job.override_dirname}
  output_subdir: hydra
  job:
    config:
      override_dirname:
        exclude_keys: [data.subject_dir, out_dir, device, progress]
