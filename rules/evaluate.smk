# Evaluation on the 24 canonical-pose views (havefun.evaluate).


rule evaluate:
    input:
        avatar="results/reconstruct/{subject}/{method}/{shots}shot/{variant}/avatar.pt",
        subject="results/benchmark/{subject}",
    output:
        metrics="results/evaluate/{subject}/{method}/{shots}shot/{variant}/metrics.json",
        grid=report(
            "results/evaluate/{subject}/{method}/{shots}shot/{variant}/eval_grid.png",
            caption="../workflow/report/eval_grid.rst",
            category="Evaluation",
            subcategory="{subject}",
        ),
    log:
        "results/logs/evaluate/{subject}/{method}_{shots}shot_{variant}.log",
    benchmark:
        "results/timing/evaluate/{subject}/{method}_{shots}shot_{variant}.tsv"
    params:
        run_dir=lambda w, input: os.path.dirname(input.avatar),
        out_dir=lambda w, output: os.path.dirname(output.metrics),
        device=config.get("device", "auto"),
    resources:
        gpu=stage_gpus("evaluate"),
        mem_mb=stage_mem_mb("evaluate"),
        runtime=stage_runtime("evaluate"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.evaluate run_dir={params.run_dir} subject_dir={input.subject}"
        " out_dir={params.out_dir} device={params.device} > {log} 2>&1"
