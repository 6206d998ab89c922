"""Real-photo preprocessing (docs/PHOTOS.md): :mod:`~havefun.data.photos.preprocess` turns an album
into masks, keypoints, crops and cameras, running MediaPipe in an environment of its own
(:mod:`~havefun.data.photos.mediapipe_env`, ``python -m havefun.data.photos.mediapipe_env``; the
worker :mod:`~havefun.data.photos._mediapipe_worker` runs there); :mod:`~havefun.data.photos.landmarks`
names MediaPipe's keypoints and :mod:`~havefun.data.photos.keypoints` maps them onto the body model.
"""

from havefun.data.photos import keypoints, landmarks, preprocess
from havefun.data.photos.keypoints import *  # noqa: F401,F403 (its __all__)
from havefun.data.photos.landmarks import *  # noqa: F401,F403 (its __all__)
from havefun.data.photos.preprocess import *  # noqa: F401,F403 (its __all__)

# the public names are the submodules' own lists, not a copy of them
# (preprocess re-exports the landmark names for its old module path: listed once)
__all__ = list(dict.fromkeys([*keypoints.__all__, *landmarks.__all__, *preprocess.__all__]))
