# The paper's tables (havefun.tables): Markdown + CSV (mean ± sd over subjects), the per-subject CSV
# beside it, the paired differences (.pairs.csv), and the per-stage cost table.

# seconds of work: on a cluster they run where Snakemake runs, not as scheduler jobs
localrules:
    table,
    stage_costs,
    results_page,


rule table:
    input:
        lambda w: table_inputs(w.table),
    output:
        md=report("results/tables/{table}.md", caption="../workflow/report/table.rst", category="Tables"),
        csv="results/tables/{table}.csv",
        subjects="results/tables/{table}.subjects.csv",
        pairs="results/tables/{table}.pairs.csv",
    wildcard_constraints:
        table="|".join(TABLE_RUNS),
    log:
        "results/logs/table/{table}.log",
    params:
        inputs=lambda w, input: ",".join(input),
    resources:
        mem_mb=stage_mem_mb("light"),
        runtime=stage_runtime("light"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.tables table={wildcards.table} 'inputs=[{params.inputs}]' out_dir=results/tables > {log} 2>&1"


rule stage_costs:
    input:
        [f"results/tables/{t}.md" for t in enabled_tables()] + animate_targets(),
    output:
        md=report("results/tables/stage_costs.md", caption="../workflow/report/stage_costs.rst", category="Tables"),
    log:
        "results/logs/stage_costs.log",
    resources:
        mem_mb=stage_mem_mb("light"),
        runtime=stage_runtime("light"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.tables table=stage_costs 'inputs=[results/timing]' out_dir=results/tables > {log} 2>&1"


rule results_page:
    input:
        [f"results/tables/{t}.md" for t in enabled_tables()] + ["results/tables/stage_costs.md"],
    output:
        md="results/RESULTS.md",
    log:
        "results/logs/results_page.log",
    params:
        inputs=lambda w, input: ",".join(input),
    resources:
        mem_mb=stage_mem_mb("light"),
        runtime=stage_runtime("light"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.tables table=summary 'inputs=[{params.inputs}]' out_dir=results name=RESULTS > {log} 2>&1"
