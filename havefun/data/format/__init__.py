"""The on-disk subject format (``docs/DATA.md``): :mod:`~havefun.data.format.schema` (types, checks,
the normal-map codec, :func:`frames_to_batch`), :mod:`~havefun.data.format.writer` (the atomic
writer), :mod:`~havefun.data.format.loader` (the validating loader); the shell tools
``python -m havefun.data.format.validate`` and ``python -m havefun.data.format.contact_sheet``.
"""

from havefun.data.format.loader import load_frame, load_gt_mesh, load_meta, load_subject, read_image
from havefun.data.format.schema import (
    DEPTH_KINDS,
    FORMAT_VERSION,
    GT_MESH,
    KINDS,
    KNOWN_MODELS,
    MAX_AXIS_ANGLE,
    MAX_TRANSL,
    NORMAL_SPACES,
    SPLITS,
    DatasetError,
    Frame,
    ModelInfo,
    Subject,
    SubjectMeta,
    View,
    check_frame,
    check_meta,
    decode_normal,
    encode_normal,
    frames_to_batch,
)
from havefun.data.format.writer import dumps, frame_to_json, meta_to_json, write_frame, write_subject

__all__ = [
    "FORMAT_VERSION",
    "KINDS",
    "DEPTH_KINDS",
    "NORMAL_SPACES",
    "SPLITS",
    "KNOWN_MODELS",
    "ModelInfo",
    "MAX_AXIS_ANGLE",
    "MAX_TRANSL",
    "DatasetError",
    "View",
    "SubjectMeta",
    "Frame",
    "Subject",
    "check_meta",
    "check_frame",
    "meta_to_json",
    "frame_to_json",
    "encode_normal",
    "decode_normal",
    "frames_to_batch",
    "write_frame",
    "write_subject",
    "load_gt_mesh",
    "GT_MESH",
    "dumps",
    "load_subject",
    "load_frame",
    "load_meta",
    "read_image",
]
