"""Subject datasets: the on-disk format (``docs/DATA.md``), its atomic writer and its validating loader.

Benchmark generation and real-photo preprocessing write subjects with :func:`write_subject`; the
reconstruction reads them with :func:`load_subject` and stacks frames with :func:`frames_to_batch`.
``python -m havefun.data.validate <subject_dir> [--shots N]`` checks a subject from the shell.
"""

from havefun.data.format import (
    FORMAT_VERSION,
    KINDS,
    KNOWN_MODELS,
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
    load_gt_mesh,
    write_frame,
    write_subject,
)
from havefun.data.loader import frames_to_batch, load_frame, load_meta, load_subject, read_image

__all__ = [
    "FORMAT_VERSION",
    "KINDS",
    "KNOWN_MODELS",
    "ModelInfo",
    "DatasetError",
    "View",
    "SubjectMeta",
    "Frame",
    "Subject",
    "check_meta",
    "check_frame",
    "encode_normal",
    "decode_normal",
    "write_frame",
    "write_subject",
    "load_gt_mesh",
    "load_subject",
    "load_frame",
    "load_meta",
    "read_image",
    "frames_to_batch",
]
