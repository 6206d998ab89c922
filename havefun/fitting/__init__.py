"""Body / hand model fitting to 2D keypoints and masks of real photos (docs/PHOTOS.md).

:func:`fit_album` turns a preprocessed album (:mod:`havefun.data.photos`) into a subject of the
dataset format (docs/DATA.md) that ``havefun.reconstruct`` reads unchanged: a shared Anny shape,
per-photo pose, expression (body) and camera. :mod:`havefun.data.photos.keypoints` maps MediaPipe's
landmarks to model points, :mod:`havefun.fitting.limits` holds the joint limits,
:mod:`havefun.fitting.metrics` measures a fit against benchmark truth.
"""

from havefun.data.photos.keypoints import LAYOUTS, KeypointMap, keypoint_map
from havefun.fitting.fit import R0, FitConfig, FitError, FitResult, fit_album, fit_frames
from havefun.fitting.limits import body_limits, hand_limits, limit_penalty

__all__ = [
    "FitConfig",
    "FitError",
    "FitResult",
    "fit_album",
    "fit_frames",
    "R0",
    "KeypointMap",
    "keypoint_map",
    "LAYOUTS",
    "body_limits",
    "hand_limits",
    "limit_penalty",
]
