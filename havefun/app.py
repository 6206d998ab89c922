"""The apps' runner: what every ``python -m havefun.<app>`` does around its own work.

:func:`hydra_app` turns a function of the app's config into the app's ``main()``::

    @hydra_app("fit", register=register_configs, required=("preprocessed", "subject_dir"),
               example="preprocessed=OUT subject_dir=SUBJECT kind=body", errors=(DatasetError,))
    def main(cfg: FitAppConfig) -> None:
        run(cfg)

    if __name__ == "__main__":
        main()

``main()`` then, in this order:

1. turns SIGTERM (``scancel``, a time limit) into ``SystemExit(143)``, so the atomic writers' temporaries are
   removed (:func:`havefun.io.exit_on_sigterm`);
2. before Hydra starts, checks the mandatory ``key=value`` arguments (``APP: error: KEY is required: pass
   KEY=...``), composes the command line with ``configs/<config>.yaml`` (a key not in the schema, a value of the
   wrong type, an override that does not parse: one line), and makes the folder Hydra will run in
   (``run_dir``) writable (:func:`havefun.io.require_arguments`);
3. runs ``hydra.main`` on ``configs/<config>.yaml`` and calls the function with the config object
   (``OmegaConf.to_object``: the schema's dataclass);
4. ends a user error or a file-system failure with ``APP: error: MESSAGE`` and exit status 1
   (:func:`havefun.io.one_line_errors`: ``ValueError``, ``OSError``, a missing mandatory value,
   :class:`DeviceError`, plus the app's ``errors``).

The schema is registered with Hydra's ConfigStore when the decorator runs (when the app's module is
imported), so ``hydra.compose("<config>")`` works after an import, as the tests use it.

:func:`resolve_device` is the apps' ``device=`` (``auto``, ``cpu``, ``cuda``, ``cuda:N``).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

from havefun.io.errors import one_line_errors, require_arguments
from havefun.io.signals import exit_on_sigterm

if TYPE_CHECKING:
    import torch

__all__ = ["CONFIGS", "DeviceError", "hydra_app", "resolve_device"]

#: the apps' Hydra configs (``configs/`` of the checkout; the package is installed editable)
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


class DeviceError(RuntimeError):
    """The config asks for a device this machine does not have."""


def resolve_device(name: str) -> "torch.device":
    """The torch device of a config's ``device``: ``auto`` is CUDA where there is one, else the CPU;
    ``cuda``/``cuda:N`` without CUDA is a :class:`DeviceError`."""
    import torch  # here, not above: an app that runs no model (tables) starts without torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DeviceError(f"device={name} requested but CUDA is not available")
    return torch.device(name)


def hydra_app(name: str, *, register: Callable[[str], None] | None = None,
              config: str | None = None, required: Sequence[str] = (), example: str = "",
              run_dir: str | None = None, errors: Sequence[type] = ()) -> Callable[[Callable], Callable[[], None]]:
    """Decorate ``fn(cfg)``, the app's work on its config object; returns the app's ``main()`` (no arguments).

    ``name``: the app, as its error lines name it (``fit: error: ...``).
    ``config``: its Hydra config, ``configs/<config>.yaml`` (default: ``name``).
    ``register``: called with the config's name, stores its schema in the ConfigStore as ``<config>_schema``
    (the config's defaults list names it): ``havefun.config.register_configs``, which holds every app's schema.
    ``required``: keys the command line must give (``out_dir``, ...); ``example``: the command line the
    error line suggests. ``run_dir``: the key Hydra makes its run folder of (checked writable before Hydra).
    ``errors``: the app's own user-error classes besides ``ValueError`` and ``OSError``.
    """
    config_name = config or name

    def decorate(fn: Callable) -> Callable[[], None]:
        if register is not None:
            register(config_name)

        # wraps: Hydra names the job (its log file, ``--help``) and finds relative config paths from the
        # function it is given, unwrapped: the app's own, so ``reconstruct.log`` stays reconstruct.log
        @functools.wraps(fn)
        def task(cfg) -> None:
            from omegaconf import OmegaConf

            with one_line_errors(name, (DeviceError, *errors)):
                fn(OmegaConf.to_object(cfg))

        def main() -> None:
            exit_on_sigterm()  # a scheduler's SIGTERM (scancel, time limit) still cleans up temporaries
            require_arguments(name, list(required), example=example, run_dir=run_dir, config=config_name)
            import hydra

            hydra.main(version_base="1.3", config_path=str(CONFIGS), config_name=config_name)(task)()

        main.__module__ = fn.__module__
        main.__doc__ = fn.__doc__
        return main

    return decorate
