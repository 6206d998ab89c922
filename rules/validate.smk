# Checks of the workflow's config when the DAG is built (functions only; workflow/Snakefile calls them):
# the schema, with one line naming the bad key (Snakemake's own validate() prints ~200 lines of
# schema after it), and the apps' extra Hydra overrides (`*_overrides` lists) composed against the
# apps' schemas, so that `snakemake -n` catches a typo instead of the job's log. docs/RELIABILITY.md.
import os
import sys


def _schema_types(schema):
    t = schema.get("type")
    return set(t) if isinstance(t, list) else {t}


def _coerce(value, schema):
    """``value`` with the strings of Snakemake's ``--config`` turned into what ``schema`` asks for.

    Snakemake reads ``--config 'benchmark={resolution: 64}'`` with YAML's BaseLoader: every scalar
    inside a mapping or list is a string ('64', 'true', 'null'), which the schema would refuse as
    "'64' is not of type 'integer'" and the rules would misuse. A string that parses as the type the
    schema names (integer, number, boolean, null) becomes that value; anything else is left for the
    schema to judge."""
    if not isinstance(schema, dict):
        return value
    if isinstance(value, dict):
        props = schema.get("properties") or {}
        for k in list(value):
            if k in props:
                value[k] = _coerce(value[k], props[k])
        return value
    if isinstance(value, list):
        return [_coerce(v, schema.get("items") or {}) for v in value]
    if not isinstance(value, str):
        return value
    types = _schema_types(schema)
    if "null" in types and value in ("null", "Null", "NULL", "~"):
        return None
    if "string" in types:
        return value
    if "boolean" in types and value.lower() in ("true", "false"):
        return value.lower() == "true"
    for kind, parse in (("integer", int), ("number", float)):
        if kind in types:
            try:
                return parse(value)
            except ValueError:
                pass
    return value


def validate_config_schema(cfg, schema_path):
    """Validate ``cfg`` against the JSON schema at ``schema_path``; a ValueError names the first bad
    key and what is wrong with it. (Defaults are then filled by Snakemake's validate().) The
    strings of ``--config`` mappings and lists are first converted, in place, to the schema's
    types (:func:`_coerce`)."""
    import jsonschema
    import yaml

    with open(schema_path) as f:
        schema = yaml.safe_load(f)
    _coerce(cfg, schema)
    validator = jsonschema.Draft202012Validator(schema)
    err = jsonschema.exceptions.best_match(validator.iter_errors(cfg))
    if err is None:
        return
    key = ".".join(str(p) for p in err.absolute_path) or "(top level)"
    msg = " ".join(err.message.split())
    if len(msg) > 300:
        msg = msg[:300] + "..."
    raise ValueError(f"invalid workflow config at {key}: {msg} (schema: workflow/schemas/{os.path.basename(schema_path)})")


def _override_lists(cfg):
    """``(where, app, base overrides, extra overrides)`` of every non-empty ``*_overrides`` list."""
    out = []
    preset = cfg.get("preset", "default")
    if cfg.get("reconstruct_overrides"):
        for kind in ("body", "hand"):
            out.append(("reconstruct_overrides", "reconstruct", [f"subject={kind}", f"preset={preset}", "data.subject_dir=S", "out_dir=R"],
                        cfg["reconstruct_overrides"]))
    if cfg.get("animate_overrides"):
        out.append(("animate_overrides", "animate", ["run_dir=R"], cfg["animate_overrides"]))
    p = cfg.get("photos") or {}
    kind = p.get("kind", "body")
    if p.get("preprocess_overrides"):
        out.append(("photos.preprocess_overrides", "preprocess", [f"kind={kind}", "photos=P", "out_dir=O"], p["preprocess_overrides"]))
    if p.get("fit_overrides"):
        out.append(("photos.fit_overrides", "fit", [f"kind={kind}", "preprocessed=P", "subject_dir=S"], p["fit_overrides"]))
    if p.get("reconstruct_overrides"):
        out.append(("photos.reconstruct_overrides", "reconstruct", [f"subject={kind}", f"preset={preset}", "data.subject_dir=S", "out_dir=R"],
                    list(cfg.get("reconstruct_overrides", [])) + list(p["reconstruct_overrides"])))
    return out


def _first_line(e):
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


def _compose_app(app, overrides):
    """Compose ``app``'s config with ``overrides`` and run its value checks (raises on a problem)."""
    from hydra import compose
    from omegaconf import OmegaConf

    obj = OmegaConf.to_object(compose(app, overrides=overrides))
    if app == "reconstruct":
        from havefun.config import validate_reconstruct

        validate_reconstruct(obj)
    elif app == "animate":
        from havefun.animate import _validate

        _validate(obj)


def check_app_overrides(cfg, configs_dir):
    """Compose every ``*_overrides`` list of ``cfg`` against its app's Hydra schema; a ValueError
    names the list, the override and the reason in one line. Skipped (with a note) where the havefun
    package cannot be imported by Snakemake itself (e.g. a bare Snakemake with --use-conda)."""
    lists = _override_lists(cfg)
    if not lists:
        return
    try:
        from hydra import initialize_config_dir
        from hydra.core.global_hydra import GlobalHydra

        from havefun.config import register_configs

        register_configs()  # every app's schema (havefun/config/)
    except ImportError as e:
        print(f"note: the *_overrides lists are not checked before the jobs run (cannot import havefun here: {e})", file=sys.stderr)
        return
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=os.path.abspath(configs_dir)):
        for where, app, base, extra in lists:
            extra = [str(o) for o in extra]
            try:
                _compose_app(app, base + extra)
                continue
            except Exception as e:  # noqa: BLE001 - find the override at fault, then say it in one line
                err = e
            bad = None
            for i in range(len(extra)):
                try:
                    _compose_app(app, base + extra[: i + 1])
                except Exception as e:  # noqa: BLE001
                    bad, err = extra[i], e
                    break
            cause = _first_line(err)
            if err.__cause__ is not None and _first_line(err.__cause__) not in cause:
                cause += f" ({_first_line(err.__cause__)})"
            what = f"the override {bad!r}" if bad is not None else f"the overrides {extra}"
            raise ValueError(f"config {where}: {what} does not fit python -m havefun.{app}: {cause}")
