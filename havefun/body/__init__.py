"""Parametric body and hand models behind one interface (DESIGN.md, "Parametric model").

>>> from havefun.body import load_model
>>> body = load_model("body")                      # doctest: +SKIP
>>> out = body(body.canonical_pose()[None])        # doctest: +SKIP
>>> out.vertices.shape                             # doctest: +SKIP
torch.Size([1, 13718, 3])

The default models come from Anny (``anny`` on PyPI), exported once into a compact asset under
``HAVEFUN_CACHE_DIR`` (default ``~/.cache/havefun``) by ``python -m havefun.body.export``. Users who
hold the licensed files can use SMPL-X (``backend="smplx"``) for the body and MANO
(``backend="mano"``) for the hand instead, read from ``model_dir``; see docs/BODY_MODELS.md for the
pose convention, joint names, the asset format and what differs between the backends.
"""

from __future__ import annotations

import os
from typing import Optional, Union

import torch

from havefun.body.anny_model import KINDS, AnnyModel, AssetError, asset_path, default_cache_dir, ensure_asset
from havefun.body.smpl_files import ModelFileError
from havefun.body.smpl_model import MANOModel, SMPLXModel, default_model_dir, find_model_file, load_mano, load_smplx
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
    "BACKENDS",
    "SMPLXModel",
    "MANOModel",
    "ModelFileError",
    "default_model_dir",
    "find_model_file",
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


#: the backends of each kind (the first is the default)
BACKENDS = {"body": ("anny", "smplx"), "hand": ("anny", "mano")}


def load_model(
    kind: str = "body",
    device: Union[str, torch.device] = "cpu",
    cache_dir: Optional[Union[str, os.PathLike]] = None,
    *,
    backend: Optional[str] = None,
    model_dir: Optional[Union[str, os.PathLike]] = None,
    gender: str = "neutral",
    side: str = "right",
    num_betas: int = 10,
    num_expression: int = 10,
    pose_correctives: bool = True,
) -> ParametricModel:
    """Load the ``"body"`` or ``"hand"`` model (float32) on ``device``.

    ``backend="anny"`` (default): reads the cached asset ``<cache_dir>/anny_<kind>_v<N>.pt``
    (``cache_dir`` defaults to ``$HAVEFUN_CACHE_DIR`` or ``~/.cache/havefun``); when it is missing,
    corrupt or exported by another Anny version it is rebuilt from Anny first (about a minute, needs
    ``anny``), with a logged warning saying why.

    ``backend="smplx"`` (body) / ``"mano"`` (hand): reads the licensed model file from ``model_dir``
    (a folder holding ``SMPLX_<GENDER>.npz|pkl`` / ``MANO_<SIDE>.pkl``, directly or in ``smplx/`` /
    ``mano/``, or the file itself; default ``$HAVEFUN_MODEL_DIR``). ``gender`` (SMPL-X: neutral,
    male, female), ``side`` (MANO: right, left), ``num_betas``, ``num_expression`` (SMPL-X) and
    ``pose_correctives`` apply to these backends only.

    Raises:
        ValueError: unknown ``kind`` or a backend that does not exist for it.
        AssetError: the Anny asset cannot be read nor rebuilt.
        ModelFileError: the SMPL-X / MANO file is missing, unreadable, or lacks a key / has one of
            the wrong shape (the message names the file and the key).
    """
    if kind not in KINDS:
        raise ValueError(f"load_model(): kind must be one of {list(KINDS)}, got {kind!r}")
    backend = backend or "anny"
    if backend not in BACKENDS[kind]:
        raise ValueError(f"load_model(): the {kind} backend must be one of {list(BACKENDS[kind])}, got {backend!r}")
    if backend == "anny":
        asset = ensure_asset(kind, cache_dir)
        return AnnyModel(asset).to(device)
    if backend == "smplx":
        return load_smplx(model_dir, gender=gender, num_betas=num_betas, num_expression=num_expression,
                          pose_correctives=pose_correctives).to(device)
    return load_mano(model_dir, side=side, num_betas=num_betas, pose_correctives=pose_correctives).to(device)
