"""Parametric body and hand models behind one interface (DESIGN.md, "Parametric model").

>>> from havefun.body import load_model
>>> body = load_model("body")                      # doctest: +SKIP
>>> out = body(body.canonical_pose()[None])        # doctest: +SKIP
>>> out.vertices.shape                             # doctest: +SKIP
torch.Size([1, 13718, 3])

The models come from Anny (``anny`` on PyPI), exported once into a compact asset under
``HAVEFUN_CACHE_DIR`` (default ``~/.cache/havefun``) by ``python -m havefun.body.export``; see
docs/BODY_MODELS.md for the pose convention, joint names and the asset format.
"""

from __future__ import annotations

import os
from typing import Optional, Union

import torch

from havefun.body.anny_model import KINDS, AnnyModel, AssetError, asset_path, default_cache_dir, ensure_asset
from havefun.body.base import (
    ModelOutput,
    ParametricModel,
    axis_angle_to_matrix,
    canonical_to_pose,
    linear_blend_skinning,
    relative_transforms,
    rigid_inverse,
)

__all__ = [
    "load_model",
    "ParametricModel",
    "ModelOutput",
    "AnnyModel",
    "AssetError",
    "KINDS",
    "asset_path",
    "default_cache_dir",
    "axis_angle_to_matrix",
    "canonical_to_pose",
    "relative_transforms",
    "rigid_inverse",
    "linear_blend_skinning",
]


def load_model(
    kind: str = "body",
    device: Union[str, torch.device] = "cpu",
    cache_dir: Optional[Union[str, os.PathLike]] = None,
) -> ParametricModel:
    """Load the Anny ``"body"`` or ``"hand"`` model (float32) on ``device``.

    Reads the cached asset ``<cache_dir>/anny_<kind>_v<N>.pt`` (``cache_dir`` defaults to
    ``$HAVEFUN_CACHE_DIR`` or ``~/.cache/havefun``); when it is missing, corrupt or exported by
    another Anny version it is rebuilt from Anny first (about a minute, needs ``anny``), with a
    logged warning saying why.

    Raises:
        ValueError: unknown ``kind``.
        AssetError: the asset cannot be read nor rebuilt.
    """
    if kind not in KINDS:
        raise ValueError(f"load_model(): kind must be one of {list(KINDS)}, got {kind!r}")
    asset = ensure_asset(kind, cache_dir)
    return AnnyModel(asset).to(device)
