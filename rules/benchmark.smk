# FS-Anny benchmark subjects (havefun.generate): 8 training images, 24 evaluation views (config models: Anny, or SMPL-X / MANO).

# seconds of work: on a cluster they run where Snakemake runs, not as scheduler jobs
localrules:
    contact_sheet,


rule generate_subject:
    output:
        subject=directory("results/benchmark/{subject}"),
    log:
        "results/logs/generate_subject/{subject}.log",
    benchmark:
        "results/timing/generate_subject/{subject}.tsv"
    params:
        kind=lambda w: subject_kind(w.subject),
        index=lambda w: subject_index(w.subject),
        split=lambda w: w.subject.split("_")[1],
        b=generation_settings(),
        models=shell_quote(model_overrides()),
    resources:
        mem_mb=stage_mem_mb("generate"),
        runtime=stage_runtime("generate"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.generate kind={params.kind} split={params.split} index={params.index}"
        " out_dir={output.subject} resolution={params.b[resolution]} supersample={params.b[supersample]}"
        " n_eval={params.b[n_eval]} texture_resolution={params.b[texture_resolution]}"
        " noise_level={params.b[noise_level]} {params.models} > {log} 2>&1"


# the same identity with noise-free estimator inputs (exact masks, normals, metric depth, pose and
# shape): the "oracle inputs" row of the ablation_inputs table; photos and evaluation views are the same
rule generate_oracle_subject:
    output:
        subject=directory("results/benchmark_oracle/{subject}"),
    log:
        "results/logs/generate_oracle_subject/{subject}.log",
    benchmark:
        "results/timing/generate_oracle_subject/{subject}.tsv"
    params:
        kind=lambda w: subject_kind(w.subject),
        index=lambda w: subject_index(w.subject),
        split=lambda w: w.subject.split("_")[1],
        b=generation_settings(noise=False),
        models=shell_quote(model_overrides()),
    resources:
        mem_mb=stage_mem_mb("generate"),
        runtime=stage_runtime("generate"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.generate kind={params.kind} split={params.split} index={params.index}"
        " out_dir={output.subject} resolution={params.b[resolution]} supersample={params.b[supersample]}"
        " n_eval={params.b[n_eval]} texture_resolution={params.b[texture_resolution]}"
        " noise_level=0 {params.models} > {log} 2>&1"


rule contact_sheet:
    input:
        subject="results/benchmark/{subject}",
    output:
        report("results/benchmark/{subject}.sheet.png", caption="../workflow/report/contact_sheet.rst", category="Benchmark"),
    log:
        "results/logs/contact_sheet/{subject}.log",
    resources:
        mem_mb=stage_mem_mb("light"),
        runtime=stage_runtime("light"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.data.format.contact_sheet {input.subject} {output} > {log} 2>&1"
