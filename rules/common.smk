# Helpers of the workflow: functions only (no rules). See workflow/Snakefile.
import os


wildcard_constraints:
    subject=r"(body|hand)_(eval|prior)_\d{3}",
    kind=r"body|hand",
    method=r"havefun|template|static",
    shots=r"[1-8]",
    variant=r"[A-Za-z0-9_.]+",
    album=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


PAPER_SDS = {2: 0.05, 4: 0.01, 8: 0.01}


def subjects(kind):
    n = config["benchmark"][f"{kind}_subjects"]
    return [f"{kind}_eval_{i:03d}" for i in range(n)]


def subject_kind(subject):
    return subject.split("_")[0]


def subject_index(subject):
    return int(subject.split("_")[-1])


def variant_overrides(variant):
    """Hydra overrides of a variant name: base | sds<λ> | lap<λ> | normal | depth | none | normal_depth, joined by _."""
    if variant in ("base", "normal_depth"):
        return []
    if variant == "normal":
        return ["loss.depth=0"]
    if variant == "depth":
        return ["loss.normal=0"]
    if variant == "none":
        return ["loss.normal=0", "loss.depth=0"]
    out = []
    for tok in variant.split("_"):
        if tok.startswith("sds"):
            out.append(f"loss.lambda_sds={float(tok[3:])}")
        elif tok.startswith("lap"):
            out.append(f"loss.lap={float(tok[3:])}")
        else:
            raise ValueError(f"unknown variant token {tok!r} in {variant!r}")
    return out


def guidance_on():
    return config.get("guidance", {}).get("backend", "none") != "none"


def reconstruct_overrides(wildcards):
    kind = subject_kind(wildcards.subject)
    ov = [
        f"subject={kind}",
        f"preset={config['preset']}",
        f"method={wildcards.method}",
        f"data.shots={wildcards.shots}",
        f"device={config.get('device', 'auto')}",
        "progress=false",
        f"tag={wildcards.variant}",
    ]
    if guidance_on() and wildcards.method == "havefun":
        ov += ["guidance=own", f"guidance.checkpoint=results/prior/{kind}/prior.pt"]
    ov += variant_overrides(wildcards.variant)
    ov += list(config.get("reconstruct_overrides", []))
    return " ".join(f"'{o}'" for o in ov)


def prior_input(wildcards):
    if guidance_on() and wildcards.method == "havefun":
        return f"results/prior/{subject_kind(wildcards.subject)}/prior.pt"
    return []


def metrics(subject, method, shots, variant="base"):
    return f"results/evaluate/{subject}/{method}/{shots}shot/{variant}/metrics.json"


TABLE_RUNS = {
    # table -> list of (kind, method, shots, variant)
    "comparison": lambda: [(k, "havefun", s, "base") for k in ("body", "hand") for s in config["shots"]]
    + [(k, b, s, "base") for k in ("body", "hand") for b in config.get("baselines", []) for s in config.get("baseline_shots", [4])],
    "ablation_sds": lambda: [("body", "havefun", 4, f"sds{x}") for x in ("0", "0.01", "0.05", "1")],
    "ablation_hand": lambda: [("hand", "havefun", 2, v) for v in ("sds0_lap1", "sds0.01_lap1", "sds0.05_lap1", "sds1_lap1", "sds0.05_lap0", "sds0.05_lap5")],
    # the paper's default (normal + depth on) is the comparison's 4-shot run: "base"
    "ablation_normal_depth": lambda: [("body", "havefun", 4, v) for v in ("base", "normal", "depth", "none")],
    "sds_8shot": lambda: [("body", "havefun", 8, f"sds{x}") for x in ("0", "0.01", "1")],
}


def table_inputs(table):
    out = []
    for kind, method, shots, variant in TABLE_RUNS[table]():
        for subj in subjects(kind):
            out.append(metrics(subj, method, shots, variant))
    return out


def enabled_tables():
    return [t for t, on in config.get("tables", {}).items() if on and table_inputs(t)]


def get_final_output():
    """The tables, and every artifact they stand on (so that deleting any stage's output re-runs
    that stage and what follows it: Snakemake does not regenerate a missing intermediate file
    whose dependants are up to date unless it is requested)."""
    out = [f"results/tables/{t}.md" for t in enabled_tables()]
    out += ["results/tables/stage_costs.md", "results/RESULTS.md"]
    runs = sorted({m for t in enabled_tables() for m in table_inputs(t)})
    for m in runs:
        run = os.path.dirname(m).replace("results/evaluate/", "results/reconstruct/", 1)
        out += [m, os.path.join(os.path.dirname(m), "eval_grid.png"), os.path.join(run, "avatar.pt"), os.path.join(run, "renders", "train_views.png")]
    subs = sorted({m.split("/")[2] for m in runs})
    out += [f"results/benchmark/{s}.sheet.png" for s in subs]
    out += animate_targets()
    return out


def animate_targets():
    """The animation stage's outputs for the HaveFun avatars at ``animate_shots`` (default [4]; [] turns
    the stage off) of every evaluation subject."""
    out = []
    for shots in config.get("animate_shots", [4]):
        for kind in ("body", "hand"):
            for subj in subjects(kind):
                d = f"results/animate/{subj}/havefun/{shots}shot/base"
                out += [f"{d}/contact_sheet.png", f"{d}/avatar.glb", f"{d}/avatar.html", f"{d}/animate.json"]
    return out


# ------------------------------------------------------------------------ real photos (rules/photos.smk)
def photos_album():
    """The album name of config["photos"] (its `name`, else the folder's name)."""
    p = config.get("photos")
    if not p:
        return None
    return p.get("name") or os.path.basename(os.path.normpath(p["dir"]))


def photos_targets():
    """What `snakemake photos` builds: the chain up to the reconstruction, and the animation/export
    unless photos.animate is false. Empty (a clear error) without a `photos:` config."""
    album = photos_album()
    if album is None:
        raise ValueError("the `photos` target needs a `photos: {dir: ..., kind: body|hand}` entry in the config "
                         "(e.g. --config 'photos={dir: my_album, kind: body}'); see docs/PHOTOS.md")
    out = [f"results/photos/{album}/reconstruct/avatar.pt", f"results/photos/{album}/reconstruct/renders/train_views.png"]
    if config["photos"].get("animate", True):
        out += [f"results/photos/{album}/animate/contact_sheet.png", f"results/photos/{album}/animate/avatar.glb"]
    return out


def _quote(ov):
    return " ".join(f"'{o}'" for o in ov)


def photos_preprocess_overrides(wildcards):
    p = config["photos"]
    ov = [f"kind={p['kind']}", f"resolution={p.get('resolution', 512)}", f"require_full_body={str(p.get('require_full_body', True)).lower()}"]
    if p.get("fov_deg") is not None:
        ov.append(f"fov_deg={p['fov_deg']}")
    return _quote(ov + list(p.get("preprocess_overrides", [])))


def photos_fit_overrides(wildcards):
    p = config["photos"]
    ov = [f"kind={p['kind']}", f"device={'cpu' if config.get('device', 'auto') == 'auto' else config['device']}"]
    if p.get("height_m") is not None:
        ov.append(f"height_m={p['height_m']}")
    return _quote(ov + list(p.get("fit_overrides", [])))


def photos_reconstruct_overrides(wildcards):
    p = config["photos"]
    shots = p.get("shots", 4)
    ov = [f"subject={p['kind']}", f"preset={config['preset']}", f"data.shots={shots}", f"device={config.get('device', 'auto')}",
          "progress=false", "loss.normal=0", "loss.depth=0", "tag=photos"]
    return _quote(ov + list(config.get("reconstruct_overrides", [])) + list(p.get("reconstruct_overrides", [])))
