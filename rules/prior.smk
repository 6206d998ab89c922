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
        gpu=1 if config["preset"] == "paper" else 0,
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.guidance.train_prior --kind {wildcards.kind} --out {output.ckpt} --preset {params.preset} > {log} 2>&1"
