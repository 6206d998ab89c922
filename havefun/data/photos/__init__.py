"""Real-photo preprocessing (docs/PHOTOS.md): :mod:`~havefun.data.photos.preprocess` turns an album
into masks, keypoints, crops and cameras, running MediaPipe in an environment of its own
(:mod:`~havefun.data.photos.mediapipe_env`, ``python -m havefun.data.photos.mediapipe_env``; the
worker :mod:`~havefun.data.photos._mediapipe_worker` runs there); :mod:`~havefun.data.photos.landmarks`
names MediaPipe's keypoints and :mod:`~havefun.data.photos.keypoints` maps them onto the body model.
"""

from havefun.data.photos.keypoints import LAYOUTS, MIRROR_POSE, KeypointMap, keypoint_map
from havefun.data.photos.landmarks import HAND_BONES, HAND_LANDMARKS, POSE_LANDMARKS
from havefun.data.photos.preprocess import (
    PHOTO_EXTS,
    AlbumError,
    PhotoError,
    PhotoResult,
    PreprocessConfig,
    count_people,
    focal_from_exif,
    list_photos,
    load_preprocessed,
    preprocess_album,
    read_photo,
    refine_mask,
    run_mediapipe,
)

__all__ = [
    "PreprocessConfig",
    "PhotoError",
    "AlbumError",
    "PhotoResult",
    "POSE_LANDMARKS",
    "HAND_LANDMARKS",
    "HAND_BONES",
    "PHOTO_EXTS",
    "list_photos",
    "count_people",
    "read_photo",
    "focal_from_exif",
    "run_mediapipe",
    "refine_mask",
    "preprocess_album",
    "load_preprocessed",
    "KeypointMap",
    "keypoint_map",
    "LAYOUTS",
    "MIRROR_POSE",
]
