# python -m havefun.reconstruct data.subject_dir=DIR data.shots=4 out_dir=RUN [subject=hand] [preset=paper] [method=template]
# Schema: havefun/config.py (ReconstructConfig); a typo or a bad value fails before any work starts.
defaults:
  - reconstruct_schema
  - subject: body              # body | hand: the paper's per-kind losses
  - preset: default            # default (CPU, ~1 min) | paper (GPU, the paper's schedule) | test (seconds)
  - preset_kind: ${preset}_${subject}
  - guidance: none             # none | own | zero123
  - _self_

data:
  subject_dir: ???
  shots: 4
out_dir: ???

hydra:
  run:
    dir: ${out_dir}
  sweep:
    dir: ${out_dir}
    subdir: ${hydra.job.override_dirname}
  output_subdir: hydra
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [data.subject_dir, out_dir, device, progress]
