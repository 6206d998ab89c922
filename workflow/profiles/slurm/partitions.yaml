# The partitions workflow/profiles/slurm submits to. The SLURM executor picks for each job the partition
# that fits its resources best: a job with gpu=1 (the GPU stages when `device: cuda`, see rules/common.smk)
# only goes to a partition with max_gpu >= 1, and CPU jobs prefer partitions without GPUs.
# Rename these to your cluster's partitions and set their limits (`sinfo -s`, `scontrol show partition`),
# or write this file from the live cluster:  generate-slurm-partition-config -o workflow/profiles/slurm/partitions.yaml
partitions:
  cpu:
    max_runtime: 2880      # minutes
    max_threads: 32
    max_mem_mb: 128000
  gpu:
    max_runtime: 2880
    max_gpu: 4
    max_threads: 32
    max_mem_mb: 256000
