# Animation and export of a reconstructed avatar (havefun.animate): an MP4 per built-in motion of
# the kind, a turntable, a contact sheet, and the rigged GLB + HTML viewer + OBJ/MTL/PNG.
# The viewer inlines the three.js that ships with the package (havefun/export/three), so it needs no
# npm step; require_viewer=true makes a broken install an error rather than a missing avatar.html.


rule animate_avatar:
    input:
        avatar="results/reconstruct/{subject}/{method}/{shots}shot/{variant}/avatar.pt",
    output:
        sheet=report(
            "results/animate/{subject}/{method}/{shots}shot/{variant}/contact_sheet.png",
            caption="../workflow/report/animation.rst",
            category="Animation",
            subcategory="{subject}",
        ),
        turntable="results/animate/{subject}/{method}/{shots}shot/{variant}/turntable.mp4",
        glb="results/animate/{subject}/{method}/{shots}shot/{variant}/avatar.glb",
        viewer="results/animate/{subject}/{method}/{shots}shot/{variant}/avatar.html",
        summary="results/animate/{subject}/{method}/{shots}shot/{variant}/animate.json",
    log:
        "results/logs/animate/{subject}/{method}_{shots}shot_{variant}.log",
    benchmark:
        "results/timing/animate/{subject}/{method}_{shots}shot_{variant}.tsv"
    params:
        run_dir=lambda w, input: os.path.dirname(input.avatar),
        out_dir=lambda w, output: os.path.dirname(output.summary),
        device=config.get("device", "auto"),
        overrides=lambda w: shell_quote(config.get("animate_overrides", [])),
    resources:
        gpu=stage_gpus("animate"),
        mem_mb=stage_mem_mb("animate"),
        runtime=stage_runtime("animate"),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.animate run_dir={params.run_dir} out_dir={params.out_dir} device={params.device}"
        " export=true require_viewer=true {params.overrides} > {log} 2>&1"
