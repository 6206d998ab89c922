# The tiny CI workflow: one hand subject, the test preset, seconds per stage.
preset: test
device: cpu
benchmark:
  body_subjects: 1
  hand_subjects: 1
  resolution: 48
  supersample: 1
  n_eval: 3
  texture_resolution: 64
shots: [2]
baselines: [template]
baseline_shots: [2]
tables:
  comparison: true
  ablation_normal_depth: true
animate_shots: [2]
animate_overrides: ["resolution=32", "frame_step=8", "turntable_frames=4", "motions=[fist]", "texture_resolution=64"]
