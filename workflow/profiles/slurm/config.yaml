# The workflow on a SLURM cluster (snakemake-executor-plugin-slurm; docs/CLUSTER.md):
#   snakemake --workflow-profile workflow/profiles/slurm --configfile workflow/config.paper.yaml
# Snakemake runs on the login node and submits one SLURM job per stage job; the per-rule resources
# (mem_mb, runtime in minutes, gpu) are declared in rules/*.smk. Edit partitions.yaml to your
# cluster's partitions first. Command-line options override any entry here.
executor: slurm
jobs: 200                  # jobs queued or running at once
latency-wait: 60           # seconds to wait for a job's outputs to show on the shared filesystem
retries: 1                 # resubmit a failed job once, with twice its mem_mb and runtime
rerun-incomplete: true     # re-make the outputs of jobs that were cut off, never trust them
keep-going: true           # a failed job does not stop the jobs that do not depend on it
printshellcmds: true
# partition per job from its resources: gpu=1 goes to a partition with GPUs (resolved relative to this folder)
slurm-partition-config: partitions.yaml
slurm-logdir: results/logs/slurm
slurm-init-seconds-before-status-checks: 20
# your account, if the cluster needs one (otherwise the plugin guesses it from sacctmgr;
# pass --slurm-no-account where there are no accounts):
# default-resources:
#   slurm_account: myproject
