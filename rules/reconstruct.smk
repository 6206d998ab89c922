# Few-shot reconstruction (havefun.reconstruct): one run per subject, method, shots and variant.


rule reconstruct:
    input:
        subject=benchmark_dir,
        prior=prior_input,
    output:
        avatar="results/reconstruct/{subject}/{method}/{shots}shot/{variant}/avatar.pt",
        losses="results/reconstruct/{subject}/{method}/{shots}shot/{variant}/losses.csv",
        renders=report(
            "results/reconstruct/{subject}/{method}/{shots}shot/{variant}/renders/train_views.png",
            caption="../workflow/report/train_views.rst",
            category="Reconstruction",
            subcategory="{subject}",
        ),
    log:
        "results/logs/reconstruct/{subject}/{method}_{shots}shot_{variant}.log",
    benchmark:
        "results/timing/reconstruct/{subject}/{method}_{shots}shot_{variant}.tsv"
    params:
        out_dir=lambda w, output: os.path.dirname(output.avatar),
        overrides=reconstruct_overrides,
    resources:
        gpu=stage_gpus("reconstruct"),
        mem_mb=stage_mem_mb("reconstruct"),
        runtime=stage_runtime("reconstruct"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.reconstruct data.subject_dir={input.subject} out_dir={params.out_dir}"
        " {params.overrides} > {log} 2>&1"


# a fraction of a second: on a cluster it runs where Snakemake runs, not as a scheduler job
localrules:
    loss_curve,


rule loss_curve:
    input:
        losses="results/reconstruct/{subject}/{method}/{shots}shot/{variant}/losses.csv",
    output:
        svg=report(
            "results/reconstruct/{subject}/{method}/{shots}shot/{variant}/renders/losses.svg",
            caption="../workflow/report/loss_curve.rst",
            category="Loss curves",
            subcategory="{subject}",
        ),
    log:
        "results/logs/loss_curve/{subject}/{method}_{shots}shot_{variant}.log",
    resources:
        mem_mb=stage_mem_mb("light"),
        runtime=stage_runtime("light"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "python -m havefun.plots {input.losses} {output.svg} --title '{wildcards.subject} {wildcards.method} {wildcards.shots}-shot {wildcards.variant}' > {log} 2>&1"
