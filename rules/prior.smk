# The project's own view-conditioned diffusion prior, trained on the prior split (never evaluated on).


rule train_prior:
    output:
        ckpt="results/prior/{kind}/prior.pt",
    log:
        "results/logs/train_prior/{kind}.log",
    benchmark:
        "results/timing/train_prior/{kind}.tsv"
    params:
        preset="gpu" if config["preset"] == "paper" else ("test" if config["preset"] == "test" else "cpu"),
    resources:
        gpu=stage_gpus("prior"),
        # the GPU preset renders its training data with 8 worker processes
        cpus_per_task=8 if uses_gpu("prior") else 1,
        mem_mb=stage_mem_mb("prior"),
        runtime=stage_runtime("prior"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.guidance.train_prior kind={wildcards.kind} out={output.ckpt} prior_preset={params.preset} > {log} 2>&1"
