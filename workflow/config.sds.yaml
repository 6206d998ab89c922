# The λ_sds ablations on the embedded default (CPU): the project's own view-conditioned prior, trained
# on the benchmark's prior split, distilled into the few-shot reconstructions (paper Table 1 and
# supplement Table 6), on the first subject per kind (ablation_subjects) with the default's simulated
# estimator inputs. Reuses every run of the default pipeline that has λ_sds = 0.
#   snakemake --cores 2 --configfile workflow/config.sds.yaml
preset: default
device: auto
benchmark:
  body_subjects: 3
  hand_subjects: 3
  resolution: 128
  supersample: 2
  n_eval: 24
  texture_resolution: 512
  noise_level: 1.0
shots: [4]
baselines: [template]
baseline_shots: [4]
ablation_subjects: 1
animate_shots: []
guidance:
  backend: own
tables:
  comparison: false
  ablation_sds: true
  ablation_hand: true
  ablation_normal_depth: false
  sds_8shot: true
  ablation_inputs: false   # in the default run
  seeds: false
