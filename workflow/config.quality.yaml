# Many subjects: ≥ 8 per kind for every table, for a GPU machine (device: cuda) or a long CPU run
# (200 reconstructions at the embedded default's 100 (body) and 200 (hand) iterations: about 3–4 CPU-hours at today's default-preset cost on the Intel Xeon development
# machine, 2.7x that on the AMD EPYC one; 2 cores halve the wall time).
#   snakemake --cores 4 --resources gpu=1 --configfile workflow/config.quality.yaml --config device=cuda
#   snakemake --cores 2 --configfile workflow/config.quality.yaml                    (CPU, hours)
# Same preset, resolution and noise as the embedded default, so its figures extend the default tables.
preset: default
device: auto
split: eval
benchmark:
  body_subjects: 8
  hand_subjects: 8
  resolution: 128
  supersample: 2
  n_eval: 24
  texture_resolution: 512
  noise_level: 1.0
shots: [2, 4, 8]
baselines: [template, static]
baseline_shots: [2, 4, 8]
ablation_subjects: 8
ablation_shots: 4
seeds: [0, 1, 2]
seed_subjects: 2
seed_shots: [2, 4]
animate_shots: [4]
animate_subjects: 1
animate_overrides: ["resolution=128", "frame_step=2", "turntable_frames=36"]
guidance:
  backend: none
tables:
  comparison: true
  ablation_normal_depth: true
  ablation_inputs: true
  seeds: true
