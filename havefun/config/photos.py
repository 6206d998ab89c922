"""The schemas of the photo pipeline's apps, ``preprocess`` and ``fit``: the library configs
(:class:`havefun.data.photos.PreprocessConfig`, :class:`havefun.fitting.fit.FitConfig`) extended by the app's own
keys (inputs, outputs, threads), so the command line names the library's fields directly (``kind=body``).
:func:`library_config` gives the library its own dataclass back (it records that one, ``asdict``, in its outputs).
See :mod:`havefun.config`."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Optional, TypeVar

from omegaconf import MISSING

from havefun.data.photos import PreprocessConfig
from havefun.fitting.fit import FitConfig

__all__ = ["PreprocessAppConfig", "FitAppConfig", "library_config"]

T = TypeVar("T")


@dataclass
class PreprocessAppConfig(PreprocessConfig):
    photos: str = MISSING  # the folder of photos
    out_dir: str = MISSING  # the preprocessed album


@dataclass
class FitAppConfig(FitConfig):
    preprocessed: str = MISSING  # the preprocess stage's output folder
    subject_dir: str = MISSING  # the subject to write
    name: Optional[str] = None  # subject name (default: the folder name)
    eval_from: Optional[str] = None  # copy this subject's eval split in (benchmarks)
    threads: Optional[int] = 1  # torch intra-op threads (None = torch's default)


def library_config(cfg, cls: type[T]) -> T:
    """``cfg`` (an app schema extending the library dataclass ``cls``) as a plain ``cls``, less the app's keys."""
    return cls(**{f.name: getattr(cfg, f.name) for f in fields(cls)})
