"""Structured config schemas of every Hydra app (threestudio / Hydra style: a typo or a bad value is an error
at compose time, before any work starts), in one place:

===============  =====================  ================================
app              schema                 module
===============  =====================  ================================
reconstruct      ReconstructConfig      havefun.config.reconstruct
evaluate         EvaluateConfig         havefun.config.reconstruct
animate          AnimateConfig          havefun.config.reconstruct
generate         GenerateConfig         havefun.config.reconstruct
preprocess       PreprocessAppConfig    havefun.config.photos
fit              FitAppConfig           havefun.config.photos
tables           TablesConfig           havefun.config.tables
train_prior      TrainPriorAppConfig    havefun.config.prior
===============  =====================  ================================

The schemas embed the library configs instead of copying their fields: ``model`` extends
:class:`havefun.avatar.RepresentationConfig`, ``guidance`` is :class:`havefun.guidance.GuidanceConfig`, the
``preprocess`` and ``fit`` schemas extend :class:`~havefun.data.photos.PreprocessConfig` and
:class:`~havefun.fitting.fit.FitConfig`. :func:`register_configs` stores them with Hydra's ConfigStore as
``<app>_schema``, the name each ``configs/<app>.yaml`` defaults list starts with; the YAML files extend them,
library code takes the plain dataclasses (``OmegaConf.to_object(cfg)``).

``from havefun.config import X`` imports X's module only when X is asked for (PEP 562), so the tables app
starts without torch.
"""

from __future__ import annotations

import importlib

__all__ = ["SCHEMAS", "register_configs"]

#: app (its ``configs/<app>.yaml``) -> (module, schema class)
SCHEMAS: dict[str, tuple[str, str]] = {
    "reconstruct": ("havefun.config.reconstruct", "ReconstructConfig"),
    "evaluate": ("havefun.config.reconstruct", "EvaluateConfig"),
    "animate": ("havefun.config.reconstruct", "AnimateConfig"),
    "generate": ("havefun.config.reconstruct", "GenerateConfig"),
    "preprocess": ("havefun.config.photos", "PreprocessAppConfig"),
    "fit": ("havefun.config.photos", "FitAppConfig"),
    "tables": ("havefun.config.tables", "TablesConfig"),
    "train_prior": ("havefun.config.prior", "TrainPriorAppConfig"),
}

#: the names of the modules (``from havefun.config import X``); the other names of havefun.config.reconstruct
#: that were importable from the one-file havefun.config (TextureConfig, GuidanceConfig) are found there too
_EXPORTS = {
    "havefun.config.reconstruct": ("ModelOptions", "model_kwargs", "check_model_choice", "DataConfig", "ModelConfig", "LossConfig",
                                   "OptimConfig", "ReconstructConfig", "EvaluateConfig", "AnimateConfig", "GenerateConfig",
                                   "validate_reconstruct", "sdf_residual_for_shots", "crop_weight_for_shots", "shot_factor",
                                   "loss_for_views", "grid_for_views", "model_for_views", "TextureConfig", "GuidanceConfig", "RepresentationConfig"),
    "havefun.config.photos": ("PreprocessAppConfig", "FitAppConfig", "library_config"),
    "havefun.config.tables": ("TablesConfig",),
    "havefun.config.prior": ("TrainPriorAppConfig",),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ += list(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'havefun.config' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


def register_configs(app: str | None = None) -> None:
    """Store every app's schema (or only ``app``'s) with Hydra's ConfigStore as ``<app>_schema`` (idempotent)."""
    from hydra.core.config_store import ConfigStore

    if app is not None and app not in SCHEMAS:
        raise ValueError(f"register_configs(): no app {app!r}; the apps are {list(SCHEMAS)}")
    cs = ConfigStore.instance()
    for name in SCHEMAS if app is None else (app,):
        module, cls = SCHEMAS[name]
        cs.store(name=f"{name}_schema", node=getattr(importlib.import_module(module), cls))
