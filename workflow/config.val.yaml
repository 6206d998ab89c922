# Tuning: the comparison, the ablations and the seed table on the **val** split (docs/DATA.md), whose
# identities are disjoint from the eval subjects of the reported tables and from the prior split.
# Every choice of a default or a hyper-parameter is made on these tables, never on the eval ones
# (64 reconstructions: about 25 minutes on 2 cores of the Intel Xeon development machine):
#   snakemake --cores 2 --configfile workflow/config.val.yaml
#   ... --config 'reconstruct_overrides=["optim.iterations=100"]'      a candidate default, same subjects
# Results land beside the eval runs (subject names carry the split: body_val_000 ...), tables in
# results/tables/ (titles say "val split"); run it in a separate working directory (-d) to keep both.
preset: default
device: auto
split: val
benchmark:
  body_subjects: 4
  hand_subjects: 4
  resolution: 128
  supersample: 2
  n_eval: 24
  texture_resolution: 512
  noise_level: 1.0
shots: [2, 4, 8]
baselines: [template, static]
baseline_shots: [4]
ablation_subjects: 4
ablation_shots: 4
seeds: [0, 1, 2]
seed_subjects: 1
seed_shots: [4]
animate_shots: []
guidance:
  backend: none
tables:
  comparison: true
  ablation_normal_depth: true
  ablation_inputs: true
  seeds: true
