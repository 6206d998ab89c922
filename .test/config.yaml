# The tiny CI workflow: the test preset, seconds per stage. Two hand subjects (so the tables have a
# standard deviation and paired intervals), one body; estimator noise on; the inputs ablation (oracle
# inputs) and the seed table on one subject per kind.
preset: test
iterations: null           # the test preset's
device: cpu
benchmark:
  body_subjects: 1
  hand_subjects: 2
  resolution: 48
  supersample: 1
  n_eval: 3
  texture_resolution: 64
  noise_level: 1.0
shots: [2]
baselines: [template]
baseline_shots: [2]
ablation_subjects: 1
ablation_shots: 2
seeds: [0, 1]
seed_subjects: 1
seed_shots: [2]
tables:
  comparison: true
  ablation_normal_depth: true
  ablation_inputs: true
  seeds: true
animate_shots: [2]
animate_overrides: ["resolution=32", "frame_step=8", "turntable_frames=4", "motions=[fist]", "texture_resolution=64"]
