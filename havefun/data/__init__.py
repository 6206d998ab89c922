"""Subject datasets, in three subpackages by concern:

* :mod:`havefun.data.format`: the on-disk format (``docs/DATA.md``), its atomic writer and its
  validating loader; ``python -m havefun.data.format.validate <subject_dir> [--shots N]`` checks a
  subject from the shell. Its public names are re-exported here.
* :mod:`havefun.data.benchmark`: the FS-Anny benchmark generator (identities, poses, rendering).
* :mod:`havefun.data.photos`: real-photo preprocessing (MediaPipe in its own environment, crops,
  the keypoint map onto the body model).

Benchmark generation and real-photo preprocessing write subjects with :func:`write_subject`; the
reconstruction reads them with :func:`load_subject` and stacks frames with :func:`frames_to_batch`.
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
    frames_to_batch,
    load_frame,
    load_gt_mesh,
    load_meta,
    load_subject,
    read_image,
    write_frame,
    write_subject,
)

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
