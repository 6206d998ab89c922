# The paper-sized benchmark on a GPU machine:
#   snakemake --cores 4 --resources gpu=1 --configfile workflow/config.paper.yaml
# or on a SLURM cluster (docs/CLUSTER.md):
#   snakemake --workflow-profile workflow/profiles/slurm --configfile workflow/config.paper.yaml
# 20 FS-Anny-Body and 100 FS-Anny-Hand identities at 512², the paper's schedules (body 17,000
# iterations, hand 2,000), the own view-conditioned prior for the SDS ablations, every table.
preset: paper
iterations: null           # the paper preset's schedules
device: cuda
benchmark:
  body_subjects: 20
  hand_subjects: 100
  resolution: 512
  supersample: 2
  n_eval: 24
  texture_resolution: 1024
  noise_level: 1.0         # simulated estimator inputs (docs/DATA.md); the oracle row: ablation_inputs
shots: [2, 4, 8]
baselines: [template, static]
baseline_shots: [2, 4, 8]
ablation_subjects: 100     # every subject (capped at the kind's count)
seeds: [0, 1, 2]
seed_subjects: 2
seed_shots: [2, 4, 8]
guidance:
  backend: own
tables:
  comparison: true
  ablation_sds: true
  ablation_hand: true
  ablation_normal_depth: true
  sds_8shot: true
  ablation_inputs: true
  seeds: true
