# @package hydra.launcher
# Each job of a Hydra sweep as a SLURM job (hydra-submitit-launcher; docs/CLUSTER.md):
#   python -m havefun.reconstruct -m hydra/launcher=slurm preset=paper device=cuda data.subject_dir=... \
#       out_dir=runs/sweep loss.lambda_sds=0,0.01,0.05 [hydra.launcher.partition=gpu-long]
# The sweep's process submits the jobs, waits for them and collects their results; the jobs run the
# same Python environment on a shared filesystem. Defaults: one GPU job as rules/reconstruct.smk asks
# with the paper preset; hydra.launcher.gpus_per_node=0 hydra.launcher.partition=<cpu partition> for CPU work.
defaults:
  - submitit_slurm

partition: gpu
gpus_per_node: 1
tasks_per_node: 1
nodes: 1
cpus_per_task: 1
mem_gb: 32
timeout_min: 480
# submitit's pickled jobs, logs and results, beside the sweep's run folders
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# shell lines run before each job on the node (e.g. ["source /path/to/.venv/bin/activate"])
setup: []
