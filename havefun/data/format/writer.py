"""The atomic writer of the subject format (``docs/DATA.md``): JSON serialisation, PNG encoding,
:func:`write_frame` and :func:`write_subject`.

The writer checks what it writes with :func:`~havefun.data.format.schema.check_meta` /
:func:`~havefun.data.format.schema.check_frame`, the checks the loader applies, so it refuses to
write what the loader would reject.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from havefun.data.format.schema import (
    FORMAT_VERSION,
    GT_MESH,
    DatasetError,
    Frame,
    SubjectMeta,
    _SPLIT_NAME,
    check_frame,
    check_meta,
    encode_normal,
)
from havefun.io.atomic import atomic_dir

__all__ = ["meta_to_json", "frame_to_json", "dumps", "write_frame", "write_subject"]


# ----------------------------------------------------------------------------------------- JSON
def _num(x) -> float:
    """A float32 value as the shortest float that round-trips through float32 (``0.1`` not ``0.10000000149``)."""
    return float(str(np.float32(x)))


def _nums(a) -> list:
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 0:
        return _num(a)
    return [_nums(x) for x in a] if a.ndim > 1 else [_num(x) for x in a]


def meta_to_json(meta: SubjectMeta) -> dict:
    """The ``subject.json`` object of ``meta`` (keys in the documented order; optional keys only when set)."""
    d: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "name": meta.name,
        "kind": meta.kind,
        "model": meta.model,
        "num_joints": int(meta.num_joints),
        "num_shape": int(meta.num_shape),
        "num_expr": int(meta.num_expr),
        "shape": _nums(meta.shape),
    }
    if meta.shape_range is not None:
        d["shape_range"] = [float(x) for x in meta.shape_range]
    if meta.expression_range is not None:
        d["expression_range"] = [float(x) for x in meta.expression_range]
    for f in ("shape_names", "expression_names", "joint_names"):
        if getattr(meta, f) is not None:
            d[f] = list(getattr(meta, f))
    d["source"] = meta.source
    d["seed"] = None if meta.seed is None else int(meta.seed)
    d["notes"] = meta.notes
    d["noise"] = dict(meta.noise)
    if meta.extra:
        d["extra"] = dict(meta.extra)
    if d["name"] is None:
        del d["name"]
    return d


def frame_to_json(frame: Frame, files: Mapping[str, str | None] | None = None) -> dict:
    """The ``frame.json`` object of ``frame``; ``files`` gives the map file names (default standard names)."""
    files = dict(files or {})
    d: dict[str, Any] = {
        "width": int(frame.width),
        "height": int(frame.height),
        "K": _nums(frame.K),
        "w2c": _nums(frame.w2c),
        "pose": _nums(frame.pose),
        "transl": _nums(frame.transl),
        "expression": _nums(frame.expression),
        "image": files.get("image", "rgb.png"),
        "mask": files.get("mask", "mask.png"),
    }
    if frame.normal is not None:
        d["normal"] = files.get("normal", "normal.png")
        d["normal_space"] = "world"
    if frame.depth is not None:
        d["depth"] = files.get("depth", "depth.npy")
        d["depth_kind"] = frame.depth_kind
    if frame.view is not None:
        d["view"] = {"polar": _num(frame.view.polar), "azimuth": _num(frame.view.azimuth),
                     "radius": _num(frame.view.radius)}
    if frame.keypoints is not None:
        d["keypoints"] = _nums(frame.keypoints)
        if frame.keypoint_layout is not None:
            d["keypoint_layout"] = frame.keypoint_layout
    if frame.extra:
        d["extra"] = dict(frame.extra)
    return d


def _is_num_list(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)


def dumps(obj, indent: int = 2, _level: int = 0) -> str:
    """JSON text with number lists kept on one line (a [J, 3] pose reads as J short rows)."""
    pad, pad1 = " " * (indent * _level), " " * (indent * (_level + 1))
    if isinstance(obj, Mapping):
        if not obj:
            return "{}"
        if len(obj) <= 4 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in obj.values()):
            return json.dumps({str(k): v for k, v in obj.items()}, allow_nan=False)
        items = [f"{pad1}{json.dumps(str(k))}: {dumps(v, indent, _level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if _is_num_list(obj):
        return json.dumps(obj, allow_nan=False)
    if isinstance(obj, list) and obj and all(_is_num_list(x) for x in obj):
        return "[\n" + ",\n".join(pad1 + json.dumps(x, allow_nan=False) for x in obj) + "\n" + pad + "]"
    if isinstance(obj, list):
        if not obj:
            return "[]"
        return "[\n" + ",\n".join(pad1 + dumps(x, indent, _level + 1) for x in obj) + "\n" + pad + "]"
    return json.dumps(obj, allow_nan=False)


def _encode_png(arr: np.ndarray) -> bytes:
    import cv2

    a = arr
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a))
    if not ok:
        raise OSError("cv2.imencode failed to encode a PNG")
    return buf.tobytes()


def _write_png(path: Path, arr: np.ndarray) -> None:
    """Write a uint8/uint16 ``[H, W]`` or ``[H, W, 3]`` (RGB) array as PNG."""
    data = _encode_png(arr)
    with open(path, "wb") as f:
        f.write(data)


def _quantise(a: np.ndarray, dtype=np.uint8) -> np.ndarray:
    top = float(np.iinfo(dtype).max)
    return np.round(np.clip(np.asarray(a, dtype=np.float64), 0.0, 1.0) * top).astype(dtype)


# ----------------------------------------------------------------------------------------- writer
def _frame_files(frame: Frame, dst: Path) -> None:
    """Write one frame's files into the (temporary) folder ``dst`` (frame.json last)."""
    dst.mkdir(parents=True, exist_ok=True)
    _write_png(dst / "rgb.png", _quantise(frame.rgb))
    _write_png(dst / "mask.png", _quantise(frame.mask[..., 0]))
    if frame.normal is not None:
        _write_png(dst / "normal.png", encode_normal(frame.normal))
    if frame.depth is not None:
        np.save(dst / "depth.npy", np.ascontiguousarray(frame.depth[..., 0], dtype=np.float32), allow_pickle=False)
    (dst / "frame.json").write_text(dumps(frame_to_json(frame)) + "\n")


def _validate_for_write(fn: str, dst: Path, meta: SubjectMeta | None, splits: Mapping[str, Sequence[Frame]]) -> None:
    problems: list[tuple[str, str]] = []
    if meta is not None:
        if not isinstance(meta, SubjectMeta):
            raise TypeError(f"{fn}(): meta must be a SubjectMeta, got {type(meta).__name__}")
        problems += [("meta", m) for _, m in check_meta(meta)]
    for split, frames in splits.items():
        if not isinstance(split, str) or not _SPLIT_NAME.match(split):
            problems.append((f"splits[{split!r}]", "split names must be lowercase identifiers such as 'train', 'eval'"))
        if split == "train" and len(frames) == 0:
            problems.append(("train_frames", "the train split must have at least one frame"))
        for i, fr in enumerate(frames):
            if not isinstance(fr, Frame):
                raise TypeError(f"{fn}(): {split} frame {i} must be a Frame, got {type(fr).__name__}")
            problems += [(f"{split}[{i}]", m) for _, m in check_frame(fr, meta, require_images=True)]
    if problems:
        raise DatasetError(dst, problems, header=f"{fn}(): refusing to write an invalid subject to {dst}")


def write_frame(dst: str | os.PathLike, frame: Frame, meta: SubjectMeta | None = None, *, overwrite: bool = False) -> Path:
    """Write one frame folder (``frame.json``, ``rgb.png``, ``mask.png``, optional ``normal.png``, ``depth.npy``)
    atomically: the folder appears complete or not at all.

    Args:
        dst: the frame folder, e.g. ``<subject>/train/0003``.
        frame: the frame; ``rgb`` and ``mask`` are required. It is validated first (with ``meta``'s
            J / K / ranges when given) and a :class:`DatasetError` lists its problems.
        overwrite: replace an existing folder (else ``FileExistsError``).
    """
    dst = Path(dst)
    _validate_for_write("write_frame", dst, meta, {"frame": [frame]})
    if dst.exists() and not overwrite:
        raise FileExistsError(f"write_frame(): {dst} exists; pass overwrite=True to replace it")
    with atomic_dir(dst) as tmp:
        _frame_files(frame, tmp)
    return dst


def write_subject(
    dst: str | os.PathLike,
    meta: SubjectMeta,
    train_frames: Sequence[Frame],
    eval_frames: Sequence[Frame] = (),
    *,
    extra_splits: Mapping[str, Sequence[Frame]] | None = None,
    overwrite: bool = False,
    gt_mesh: tuple[np.ndarray, np.ndarray] | None = None,
) -> Path:
    """Write a whole subject folder atomically (built in a hidden temporary sibling, then renamed).

    A writer that fails half-way (an exception, a full disk) leaves nothing at ``dst`` (or the previous
    subject untouched when overwriting). Everything is validated before the first byte is written,
    with the same rules the loader applies.

    Args:
        dst: the subject folder.
        meta: ``subject.json``.
        train_frames: the training images in N-shot order (the first N form the N-shot set); at least one.
        eval_frames: the evaluation views (``eval/`` is omitted when empty).
        extra_splits: further splits ``{name: frames}`` (lowercase identifiers, e.g. ``"novel_pose"``).
        overwrite: replace an existing ``dst`` (else ``FileExistsError``).
        gt_mesh: optional true surface ``(verts [V, 3] metres, faces [F, 3])`` in the evaluation
            views' pose and frame, written to ``gt/mesh.npz`` (:data:`GT_MESH`, :func:`load_gt_mesh`).

    Returns:
        ``dst`` as a Path.
    """
    dst = Path(dst)
    if gt_mesh is not None:
        gt_v, gt_f = np.asarray(gt_mesh[0], np.float32), np.asarray(gt_mesh[1])
        if gt_v.ndim != 2 or gt_v.shape[1] != 3 or gt_f.ndim != 2 or gt_f.shape[1] != 3 or not np.isfinite(gt_v).all() \
                or gt_f.size == 0 or gt_f.min() < 0 or gt_f.max() >= len(gt_v):
            raise ValueError(f"write_subject(): gt_mesh must be finite verts [V, 3] and faces [F, 3] indexing them, "
                             f"got {gt_v.shape} and {gt_f.shape}")
    splits: dict[str, Sequence[Frame]] = {"train": list(train_frames)}
    if eval_frames:
        splits["eval"] = list(eval_frames)
    for k, v in (extra_splits or {}).items():
        if k in splits:
            raise ValueError(f"write_subject(): extra_splits must not repeat split {k!r}")
        splits[k] = list(v)
    _validate_for_write("write_subject", dst, meta, splits)
    if dst.exists() and not overwrite:
        raise FileExistsError(f"write_subject(): {dst} exists; pass overwrite=True to replace it")
    with atomic_dir(dst) as tmp:
        for split, frames in splits.items():
            for i, fr in enumerate(frames):
                _frame_files(fr, tmp / split / f"{i:04d}")
        if gt_mesh is not None:
            (tmp / GT_MESH).parent.mkdir(parents=True, exist_ok=True)
            np.savez(tmp / GT_MESH, verts=gt_v, faces=gt_f.astype(np.int32))
        (tmp / "subject.json").write_text(dumps(meta_to_json(meta)) + "\n")
    return dst
