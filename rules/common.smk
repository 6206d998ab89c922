# Helpers of the workflow: functions only (no rules). See workflow/Snakefile.
import functools
import os

from havefun.variants import ABLATIONS, MAX_SHOTS, comparison_variant, parse_variant, shell_quote


wildcard_constraints:
    subject=r"(body|hand)_(eval|val|prior)_\d{3}",
    kind=r"body|hand",
    method=r"havefun|template|static",
    shots=f"[1-{MAX_SHOTS}]",
    variant=r"[A-Za-z0-9_.]+",
    album=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


def split():
    """The benchmark split the tables run on: ``eval`` (the reported tables) or ``val`` (every choice
    of a default or a hyper-parameter; workflow/config.val.yaml). docs/DATA.md."""
    return config.get("split", "eval")


def subjects(kind, n=None):
    """The first ``n`` subjects of ``kind`` of the config's split (default: benchmark.<kind>_subjects)."""
    if n is None:
        n = config["benchmark"][f"{kind}_subjects"]
    n = min(int(n), config["benchmark"][f"{kind}_subjects"])
    return [f"{kind}_{split()}_{i:03d}" for i in range(n)]


GENERATION_KEYS = ("resolution", "supersample", "n_eval", "texture_resolution", "noise_level")


def generation_settings(noise=True):
    """The benchmark settings a subject is generated with (its rule's params): not the subject counts, so
    that a config with more subjects (config.quality.yaml) reuses the subjects and runs it shares."""
    b = config["benchmark"]
    return {k: b[k] for k in GENERATION_KEYS if k in b and (noise or k != "noise_level")}


def ablation_shots():
    """Shots of the normal/depth and inputs ablations (the paper's: 4)."""
    return int(config.get("ablation_shots", 4))


def ablation_subjects(kind):
    """Subjects of the ablation tables: the first ``ablation_subjects`` of the comparison's."""
    return subjects(kind, config.get("ablation_subjects", 1))


def subject_kind(subject):
    return subject.split("_")[0]


def subject_index(subject):
    return int(subject.split("_")[-1])


# Variant names (havefun/variants.py): the run's settings beyond subject, method and shots (λ_sds,
# λ_lap, the normal/depth losses, optim.seed, oracle inputs); one parser, each name parsed once.
_variant = functools.lru_cache(maxsize=None)(parse_variant)


def variant_of(wildcards):
    """The havefun.variants.Variant of a job's ``{variant}`` (a ValueError for a name not canonical)."""
    return _variant(wildcards.variant)


def benchmark_dir(wildcards):
    """The subject folder a run reconstructs from: the benchmark's simulated estimator inputs at the
    config's noise level, or for an ``oracle`` variant the same identity generated noise-free
    (same photos and evaluation views, exact masks, normals, metric depth, pose and shape). Every
    run is evaluated on results/benchmark/{subject}'s evaluation views, the exact truth at any
    noise level."""
    if variant_of(wildcards).oracle:
        return f"results/benchmark_oracle/{wildcards.subject}"
    return f"results/benchmark/{wildcards.subject}"


def model_overrides():
    """Hydra overrides selecting the parametric models (config["models"]; Anny by default)."""
    m = config.get("models") or {}
    ov = [f"body_model={m.get('body') or 'anny'}", f"hand_model={m.get('hand') or 'anny'}"]
    if m.get("model_dir"):
        ov.append(f"model_dir={m['model_dir']}")
    return ov


def guidance_backend():
    """config["guidance"]["backend"]: none | own | zero123 (a zero123 config names its checkpoint folder)."""
    g = config.get("guidance") or {}
    backend = g.get("backend", "none")
    if backend == "zero123" and not g.get("checkpoint"):
        raise ValueError("guidance: {backend: zero123} needs checkpoint: FOLDER (a Zero123 checkpoint in the diffusers layout, docs/GUIDANCE.md)")
    return backend


def guidance_on():
    return guidance_backend() != "none"


def prior_path(kind):
    """The prior a guided run of ``kind`` distils: the trained own prior, or the Zero123 folder."""
    if guidance_backend() == "zero123":
        return os.path.normpath(config["guidance"]["checkpoint"])
    return f"results/prior/{kind}/prior.pt"


def uses_prior(wildcards):
    """Whether a run distils the view-conditioned prior: HaveFun with a variant of λ_sds > 0. Every
    other run is the same whatever the guidance config says, so its artifact is shared."""
    if wildcards.method != "havefun" or not variant_of(wildcards).guided:
        return False
    if not guidance_on():
        raise ValueError(
            f"variant {wildcards.variant!r} of {wildcards.subject} needs the prior: set guidance: {{backend: own}} "
            "(or {backend: zero123, checkpoint: FOLDER}) in the config"
        )
    return True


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
    if uses_prior(wildcards):
        ov += [f"guidance={guidance_backend()}", f"guidance.checkpoint={prior_path(kind)}"]
    iters = config.get("iterations")
    if isinstance(iters, dict):  # per kind: {body: N, hand: N}
        iters = iters.get(kind)
    if iters:
        ov.append(f"optim.iterations={int(iters)}")
    ov += variant_of(wildcards).overrides
    ov += model_overrides()
    ov += list(config.get("reconstruct_overrides", []))
    return shell_quote(ov)


def prior_input(wildcards):
    if uses_prior(wildcards):
        return prior_path(subject_kind(wildcards.subject))
    return []


def metrics(subject, method, shots, variant="base"):
    return f"results/evaluate/{subject}/{method}/{shots}shot/{variant}/metrics.json"


# Variant names are canonical, so that one run serves every table that needs it (havefun/variants.py;
# havefun/tables.py names the rows back from the same table, havefun.variants.ABLATIONS).
def _runs(kinds_subjects, method, shots, variants):
    return [(subj, method, shots, v) for subjs in kinds_subjects for subj in subjs for v in variants]


def comparison_runs():
    out = []
    for k in ("body", "hand"):
        for s in config["shots"]:
            out += _runs([subjects(k)], "havefun", s, [comparison_variant(s, guidance_on()).name])
        for b in config.get("baselines", []):
            for s in config.get("baseline_shots", [4]):
                out += _runs([subjects(k)], b, s, ["base"])
    return out


def seed_runs():
    """The seed table: HaveFun on the first ``seed_subjects`` subjects per kind at ``seed_shots``,
    once per value of ``seeds`` (optim.seed; 0 is the comparison's run)."""
    seeds = config.get("seeds", [0, 1, 2])
    if len(seeds) < 2:
        return []
    n = config.get("seed_subjects", 1)
    return [r for k in ("body", "hand") for s in config.get("seed_shots", [4])
            for r in _runs([subjects(k, n)], "havefun", s, [comparison_variant(s, guidance_on()).with_seed(x).name for x in seeds])]


def ablation_runs(table):
    """An ablation table's runs: one per row of havefun.variants.ABLATIONS[table] on the first
    ``ablation_subjects`` subjects of each of its kinds."""
    a = ABLATIONS[table]
    shots = ablation_shots() if a.shots is None else a.shots
    return _runs([ablation_subjects(k) for k in a.kinds], "havefun", shots, [r.variant.name for r in a.rows])


TABLE_RUNS = {
    # table -> list of (subject, method, shots, variant)
    "comparison": comparison_runs,
    **{t: (lambda t=t: ablation_runs(t)) for t in ABLATIONS},
    "seeds": seed_runs,
}


def table_inputs(table):
    return [metrics(*run) for run in TABLE_RUNS[table]()]


def enabled_tables():
    return [t for t, on in config.get("tables", {}).items() if on and table_inputs(t)]


def get_final_output():
    """The tables, and every artifact they stand on (so that deleting any stage's output re-runs
    that stage and what follows it: Snakemake does not regenerate a missing intermediate file
    whose dependants are up to date unless it is requested)."""
    out = [f"results/tables/{t}{ext}" for t in enabled_tables() for ext in (".md", ".csv", ".subjects.csv", ".pairs.csv")]
    out += ["results/tables/stage_costs.md", "results/RESULTS.md"]
    runs = sorted({m for t in enabled_tables() for m in table_inputs(t)})
    for m in runs:
        run = os.path.dirname(m).replace("results/evaluate/", "results/reconstruct/", 1)
        out += [m, os.path.join(os.path.dirname(m), "eval_grid.png"), os.path.join(run, "avatar.pt"), os.path.join(run, "renders", "train_views.png"),
                os.path.join(run, "renders", "losses.svg")]
    subs = sorted({m.split("/")[2] for m in runs})
    out += [f"results/benchmark/{s}.sheet.png" for s in subs]
    out += animate_targets()
    return out


def animate_targets():
    """The animation stage's outputs for the HaveFun avatars at ``animate_shots`` (default [4]; [] turns
    the stage off) of the first ``animate_subjects`` subjects per kind (default 1)."""
    out = []
    for shots in config.get("animate_shots", [4]):
        for kind in ("body", "hand"):
            for subj in subjects(kind, config.get("animate_subjects", 1)):
                d = f"results/animate/{subj}/havefun/{shots}shot/base"
                out += [f"{d}/contact_sheet.png", f"{d}/avatar.glb", f"{d}/avatar.html", f"{d}/animate.json"]
    return out


# ------------------------------------------------------------------------------------ job resources
# What each stage asks of a scheduler. Locally, `--resources gpu=1 mem_mb=...` caps what runs at once;
# on SLURM (workflow/profiles/slurm) the executor turns them into `--mem`, `-t` and `--gpus`, and the
# profile's partitions.yaml sends GPU jobs to a GPU partition. mem_mb and runtime (minutes) double on
# each retry (`--retries`), so a job killed for its memory or time limit asks for more the next time.
# Figures: the peaks that `benchmark:` measured on the 2-core development machine (docs/CLUSTER.md)
# with headroom for the test and default presets; the paper preset's are estimates (no GPU run of the
# whole workflow yet): tune them with --set-resources or the profile's set-resources.
STAGE_RESOURCES = {
    # preset -> stage -> (mem_mb, runtime_min)
    "test": {
        "generate": (1500, 10),
        "light": (1000, 10),
        "prior": (1500, 10),
        "reconstruct": (1500, 10),
        "evaluate": (1500, 10),
        "animate": (1500, 10),
    },
    "default": {
        "generate": (1500, 10),
        "light": (1000, 10),
        "prior": (4000, 60),
        "reconstruct": (2000, 30),
        "evaluate": (1500, 10),
        "animate": (2000, 20),
    },
    "paper": {
        "generate": (8000, 120),
        "light": (2000, 30),
        "prior": (64000, 720),
        "reconstruct": (32000, 480),
        "evaluate": (16000, 60),
        "animate": (16000, 60),
    },
}

# stages that run the device of config["device"]; train_prior's GPU preset always uses CUDA
DEVICE_STAGES = ("reconstruct", "evaluate", "animate")


def uses_gpu(stage):
    """Whether a job of ``stage`` runs on a GPU under this config: the device stages when ``device``
    is cuda[:N] (or auto with the paper preset), the prior when the preset is paper."""
    if stage == "prior":
        return config["preset"] == "paper"
    if stage not in DEVICE_STAGES:
        return False
    device = str(config.get("device", "auto"))
    return device.startswith("cuda") or (device == "auto" and config["preset"] == "paper")


def stage_gpus(stage):
    """The ``gpu`` resource of a job of ``stage``: 1 on a GPU, else 0 (SLURM: no --gpus)."""
    return 1 if uses_gpu(stage) else 0


def stage_mem_mb(stage):
    """``mem_mb`` of a job of ``stage`` (a function of the attempt: doubles on each retry)."""
    mem = STAGE_RESOURCES[config["preset"]][stage][0]
    return lambda wildcards, attempt: mem * attempt


def stage_runtime(stage):
    """``runtime`` in minutes of a job of ``stage`` (doubles on each retry)."""
    minutes = STAGE_RESOURCES[config["preset"]][stage][1]
    return lambda wildcards, attempt: minutes * attempt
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


def photos_preprocess_overrides(wildcards):
    p = config["photos"]
    ov = [f"kind={p['kind']}", f"resolution={p.get('resolution', 512)}", f"require_full_body={str(p.get('require_full_body', True)).lower()}"]
    if p.get("fov_deg") is not None:
        ov.append(f"fov_deg={p['fov_deg']}")
    return shell_quote(ov + list(p.get("preprocess_overrides", [])))


def photos_fit_overrides(wildcards):
    p = config["photos"]
    ov = [f"kind={p['kind']}", f"device={'cpu' if config.get('device', 'auto') == 'auto' else config['device']}"]
    if p.get("height_m") is not None:
        ov.append(f"height_m={p['height_m']}")
    return shell_quote(ov + list(p.get("fit_overrides", [])))


def photos_reconstruct_overrides(wildcards):
    p = config["photos"]
    shots = p.get("shots", 4)
    ov = [f"subject={p['kind']}", f"preset={config['preset']}", f"data.shots={shots}", f"device={config.get('device', 'auto')}",
          "progress=false", "loss.normal=0", "loss.depth=0", "tag=photos"]
    return shell_quote(ov + list(config.get("reconstruct_overrides", [])) + list(p.get("reconstruct_overrides", [])))
