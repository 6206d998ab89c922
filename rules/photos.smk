# Real photos (docs/PHOTOS.md): a user's album -> preprocess (MediaPipe masks + keypoints, crops) ->
# fit (Anny body / hand) -> reconstruct -> animate/export. Configured by `photos:` in the config:
#   snakemake --cores 2 photos --config 'photos={dir: my_album, kind: body, name: me}'
# Outputs under results/photos/{album}/.


rule preprocess_photos:
    input:
        photos=lambda w: config["photos"]["dir"],
    output:
        pre=directory("results/photos/{album}/preprocessed"),
    log:
        "results/logs/preprocess_photos/{album}.log",
    benchmark:
        "results/timing/preprocess_photos/{album}.tsv"
    params:
        overrides=photos_preprocess_overrides,
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.preprocess photos={input.photos}"
        " out_dir={output.pre} {params.overrides} > {log} 2>&1"


rule fit_photos:
    input:
        pre="results/photos/{album}/preprocessed",
    output:
        subject=directory("results/photos/{album}/subject"),
    log:
        "results/logs/fit_photos/{album}.log",
    benchmark:
        "results/timing/fit_photos/{album}.tsv"
    params:
        overrides=photos_fit_overrides,
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.fit preprocessed={input.pre}"
        " subject_dir={output.subject} name={wildcards.album} {params.overrides} > {log} 2>&1"


rule reconstruct_photos:
    input:
        subject="results/photos/{album}/subject",
    output:
        avatar="results/photos/{album}/reconstruct/avatar.pt",
        renders=report(
            "results/photos/{album}/reconstruct/renders/train_views.png",
            caption="../workflow/report/train_views.rst",
            category="Photos",
            subcategory="{album}",
        ),
    log:
        "results/logs/reconstruct_photos/{album}.log",
    benchmark:
        "results/timing/reconstruct_photos/{album}.tsv"
    params:
        out_dir=lambda w, output: os.path.dirname(output.avatar),
        overrides=photos_reconstruct_overrides,
    resources:
        gpu=1 if config["preset"] == "paper" else 0,
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.reconstruct data.subject_dir={input.subject}"
        " out_dir={params.out_dir} {params.overrides} > {log} 2>&1"


rule animate_photos:
    input:
        avatar="results/photos/{album}/reconstruct/avatar.pt",
    output:
        sheet=report(
            "results/photos/{album}/animate/contact_sheet.png",
            caption="../workflow/report/animation.rst",
            category="Photos",
            subcategory="{album}",
        ),
        glb="results/photos/{album}/animate/avatar.glb",
        summary="results/photos/{album}/animate/animate.json",
    log:
        "results/logs/animate_photos/{album}.log",
    params:
        run_dir=lambda w, input: os.path.dirname(input.avatar),
        out_dir=lambda w, output: os.path.dirname(output.summary),
        device=config.get("device", "auto"),
        overrides=lambda w: shell_quote(config.get("animate_overrides", [])),
    threads: 1
    conda:
        "../environment.yml"
    shell:
        "OMP_NUM_THREADS={threads} MKL_NUM_THREADS={threads} python -m havefun.animate run_dir={params.run_dir} out_dir={params.out_dir}"
        " device={params.device} export=true {params.overrides} > {log} 2>&1"


rule photos:
    input:
        lambda w: photos_targets(),
