"""Validating loader of the subject format (``docs/DATA.md``) and :func:`load_gt_mesh`.

:func:`load_subject` checks everything it reads and collects every problem of a subject into one
:class:`~havefun.data.format.DatasetError` whose lines name the file and the problem::

    invalid subject /data/fs-anny-body/s03 (2 problems):
      train/0002/mask.png: mask.png is 16x12 (WxH) but rgb.png is 16x16
      train/0003/frame.json: pose must be [J, 3] axis-angle with J=104, got shape [103, 3]
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import struct
import zlib
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from havefun.data.format.schema import (
    GT_MESH,
    DEPTH_EXTS,
    FORMAT_VERSION,
    IMAGE_EXTS,
    MAP_EXTS,
    NORMAL_SPACES,
    DatasetError,
    Frame,
    Subject,
    SubjectMeta,
    View,
    _FILE_NAME,
    _SPLIT_NAME,
    check_frame,
    check_meta,
    decode_normal,
)

__all__ = ["load_subject", "load_frame", "load_meta", "read_image", "load_gt_mesh"]

SUBJECT_KEYS = (
    "format_version", "name", "kind", "model", "num_joints", "num_shape", "num_expr", "shape",
    "shape_range", "expression_range", "shape_names", "expression_names", "joint_names",
    "source", "seed", "notes", "noise", "extra",
)
SUBJECT_REQUIRED = ("format_version", "kind", "model", "num_joints", "num_shape", "num_expr", "shape")
FRAME_KEYS = (
    "width", "height", "K", "w2c", "pose", "transl", "expression",
    "image", "mask", "normal", "normal_space", "depth", "depth_kind", "depth_scale",
    "view", "keypoints", "keypoint_layout", "extra",
)
FRAME_REQUIRED = ("width", "height", "K", "w2c", "pose", "transl")
_FRAME_DIR = re.compile(r"^\d{4,}$")
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # IHDR colour type -> channels as OpenCV decodes them


class _Problems:
    """Collects ``(where, what)`` pairs; ``where`` is relative to the subject root."""

    def __init__(self, root: Path):
        self.root = root
        self.items: list[tuple[str, str]] = []

    def add(self, where: str, what: str) -> None:
        self.items.append((where, what))

    def raise_if_any(self) -> None:
        if self.items:
            raise DatasetError(self.root, self.items)


# ----------------------------------------------------------------------------------------- JSON
def _read_json(path: Path, where: str, P: _Problems) -> dict | None:
    if not path.is_file():
        P.add(where, "missing file" if not path.exists() else "is not a regular file")
        return None
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        P.add(where, f"cannot read: {e}")
        return None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        P.add(where, f"invalid JSON: {e.msg} at line {e.lineno}, column {e.colno}")
        return None
    if not isinstance(obj, dict):
        P.add(where, f"must hold a JSON object, got {type(obj).__name__}")
        return None
    return obj


def _check_keys(obj: dict, known: Sequence[str], required: Iterable[str], where: str, P: _Problems) -> set[str]:
    """Report unknown and missing keys; return the missing ones."""
    unknown = [k for k in obj if k not in known]
    if unknown:
        P.add(where, f"unknown key(s) {', '.join(repr(k) for k in unknown)} (allowed: {', '.join(known)}; "
                     f"put free-form data under 'extra')")
    missing = {k for k in required if k not in obj}
    for k in sorted(missing, key=list(known).index):
        P.add(where, f"missing key {k!r}")
    return missing


def _numeric(v, name: str, ndim: int | None = None) -> tuple[np.ndarray | None, str | None]:
    """Nested JSON lists of numbers -> float64 array, or an error message (null, strings, ragged)."""

    def ok(x) -> bool:
        if isinstance(x, list):
            return all(ok(y) for y in x)
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if not ok(v):
        return None, f"{name} must be {'a number' if ndim == 0 else 'a (nested) list of numbers'}, got {json.dumps(v)[:80]}"
    try:
        a = np.array(v, dtype=np.float64)
    except ValueError:
        return None, f"{name} is a ragged nested list (rows of different lengths)"
    if ndim is not None and a.ndim != ndim:
        shape = list(a.shape)
        want = {0: "a number", 1: "a flat list", 2: "a list of rows"}.get(ndim, f"{ndim}-D")
        return None, f"{name} must be {want}, got an array of shape {shape}"
    return a, None


def _f32(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else a.astype(np.float32)


# ----------------------------------------------------------------------------------------- meta
def load_meta(path: str | os.PathLike) -> SubjectMeta:
    """Read and validate ``<subject>/subject.json`` (``path`` is the subject folder).

    Raises:
        DatasetError: listing every problem of the file.
    """
    root = Path(path)
    P = _Problems(root)
    meta = _load_meta(root, P)
    P.raise_if_any()
    return meta


def _load_meta(root: Path, P: _Problems) -> SubjectMeta | None:
    where = "subject.json"
    obj = _read_json(root / where, where, P)
    if obj is None:
        return None
    v = obj.get("format_version")
    if isinstance(v, int) and not isinstance(v, bool) and v > FORMAT_VERSION:
        # A newer format may legitimately have keys we do not know: report only this.
        P.add(where, f"format_version {v} is newer than this loader supports ({FORMAT_VERSION}); update havefun to read it")
        raise DatasetError(root, P.items)
    n_before = len(P.items)
    missing = _check_keys(obj, SUBJECT_KEYS, SUBJECT_REQUIRED, where, P)
    shape = None
    if "shape" in obj:
        shape, err = _numeric(obj["shape"], "shape", 1)
        if err:
            P.add(where, err)
    meta = SubjectMeta(
        kind=obj.get("kind"),
        model=obj.get("model"),
        num_joints=obj.get("num_joints"),
        num_shape=obj.get("num_shape"),
        num_expr=obj.get("num_expr"),
        shape=_f32(shape),
        name=obj.get("name", root.name),
        source=obj.get("source", "unknown"),
        seed=obj.get("seed"),
        notes=obj.get("notes", ""),
        noise=obj.get("noise", {}),
        shape_range=obj.get("shape_range"),
        expression_range=obj.get("expression_range"),
        shape_names=obj.get("shape_names"),
        expression_names=obj.get("expression_names"),
        joint_names=obj.get("joint_names"),
        extra=obj.get("extra", {}),
        format_version=obj.get("format_version"),
    )
    for f, m in check_meta(meta):
        if f in missing or (f == "shape" and meta.shape is None):
            continue  # already reported
        P.add(where, m)
    if len(P.items) > n_before:
        return meta if _meta_usable(meta) else None
    return meta


def _meta_usable(meta: SubjectMeta) -> bool:
    """Whether J / K are trustworthy enough to check frames against."""
    def good(n, lo):
        return isinstance(n, int) and not isinstance(n, bool) and n >= lo

    return good(meta.num_joints, 1) and good(meta.num_expr, 0)


# ----------------------------------------------------------------------------------------- images
@contextlib.contextmanager
def _quiet_cv2():
    """Silence OpenCV's decoder warnings (we report problems ourselves)."""
    import cv2

    try:
        lg = cv2.utils.logging
        old = lg.getLogLevel()
        lg.setLogLevel(lg.LOG_LEVEL_SILENT)
    except AttributeError:  # pragma: no cover - very old OpenCV
        yield
        return
    try:
        yield
    finally:
        lg.setLogLevel(old)


def _png_header(data_head: bytes, data_tail: bytes) -> tuple[tuple[int, int, int, int] | None, str | None]:
    """``(W, H, channels, bit_depth)`` from a PNG's first 33 and last 12 bytes, or an error."""
    if not data_head:
        return None, "empty file"
    if not data_head.startswith(_PNG_SIG):
        return None, "not a PNG file (bad signature)"
    if len(data_head) < 33 or data_head[12:16] != b"IHDR":
        return None, "truncated or corrupt PNG (no IHDR header)"
    w, h, depth, ctype = struct.unpack(">IIBB", data_head[16:26])
    if not data_tail.endswith(_PNG_END):
        return None, "truncated PNG (no IEND chunk at the end of the file)"
    if ctype not in _PNG_CHANNELS:
        return None, f"corrupt PNG (colour type {ctype})"
    return (w, h, _PNG_CHANNELS[ctype], depth), None


def _png_chunks(data: bytes) -> str | None:
    """Walk a whole PNG's chunks, checking lengths and CRCs; an error message or None."""
    pos, n = 8, len(data)
    while True:
        if pos + 8 > n:
            return "truncated PNG (the file ends before its IEND chunk)"
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        ctype = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"truncated PNG (chunk {ctype.decode('latin-1')!r} at byte {pos} runs past the end of the file)"
        if zlib.crc32(data[pos + 4:pos + 8 + length]) != struct.unpack(">I", data[end - 4:end])[0]:
            return f"corrupt PNG (CRC mismatch in chunk {ctype.decode('latin-1')!r} at byte {pos})"
        if ctype == b"IEND":
            return None
        pos = end


def _header(path: Path) -> tuple[tuple[int, int, int, int] | None, str | None]:
    """``(W, H, channels, bit_depth)`` of an image without decoding its pixels."""
    try:
        with open(path, "rb") as f:
            head = f.read(33)
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 12))
            tail = f.read(12)
    except OSError as e:
        return None, f"cannot read: {e}"
    if head.startswith(_PNG_SIG) or path.suffix.lower() == ".png":
        return _png_header(head, tail)
    try:
        from PIL import Image
    except ImportError:  # no Pillow: decode fully instead
        img, err = _decode(path)
        if err:
            return None, err
        return (int(img.shape[1]), int(img.shape[0]), 1 if img.ndim == 2 else int(img.shape[2]), 8 * img.itemsize), None
    try:
        with Image.open(path) as im:
            bands = len(im.getbands())
            return (int(im.width), int(im.height), bands, 8), None
    except Exception as e:  # noqa: BLE001 - PIL raises many types for bad files
        return None, f"unreadable image ({type(e).__name__}: {e})"


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file as stored: ``uint8``/``uint16`` ``[H, W]`` (gray) or ``[H, W, C]`` (RGB/RGBA order).

    Raises:
        ValueError: unreadable, truncated or undecodable file (message names the file and the problem).
    """
    path = Path(path)
    img, err = _decode(path)
    if err:
        raise ValueError(f"read_image(): {path}: {err}")
    return img


def _decode(path: Path) -> tuple[np.ndarray | None, str | None]:
    import cv2

    try:
        data = path.read_bytes()
    except OSError as e:
        return None, f"cannot read: {e}"
    if not data:
        return None, "empty file"
    if path.suffix.lower() == ".png" or data.startswith(_PNG_SIG):
        _, err = _png_header(data[:33], data[-12:])
        if err is None or err.startswith("truncated PNG (no IEND"):
            err = _png_chunks(data) or err
        if err:
            return None, err
    with _quiet_cv2():
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        return None, "unreadable or truncated image (cannot be decoded)"
    if img.ndim == 3:
        if img.shape[2] == 3:
            img = img[..., ::-1]
        elif img.shape[2] == 4:
            img = img[..., [2, 1, 0, 3]]
    return np.ascontiguousarray(img), None


def _to_unit(img: np.ndarray) -> np.ndarray:
    return (img.astype(np.float32) / float(np.iinfo(img.dtype).max)).astype(np.float32)


_ROLE_RULES = {
    # role: allowed channel counts (as OpenCV decodes them)
    "rgb": (3,),
    "mask": (1,),
    "normal": (3,),
    "depth": (1,),
}


def _channel_problem(role: str, name: str, channels: int, bits: int) -> str | None:
    if bits not in (8, 16):
        return f"{name} must be 8- or 16-bit, got {bits}-bit"
    if channels in _ROLE_RULES[role]:
        return None
    if role == "rgb":
        if channels == 4:
            return f"{name} has an alpha channel (RGBA); store the colour as RGB and the alpha as the mask"
        if channels in (1, 2):
            return f"{name} is grayscale ({channels} channel{'s' if channels > 1 else ''}); the format needs RGB"
    if role == "mask":
        return f"{name} must be single-channel grayscale, got {channels} channels"
    if role == "normal":
        return f"{name} must be a 3-channel RGB normal map (n -> (n + 1) / 2 * 65535), got {channels} channel(s)"
    return f"{name} must be single-channel, got {channels} channels"


class _Map:
    """One image map of a frame: decoded array (or None) and size ``(W, H)`` (or None)."""

    def __init__(self, array=None, size=None):
        self.array, self.size = array, size


def _read_map(path: Path, role: str, where: str, load: bool, P: _Problems, depth_scale: float | None = None) -> _Map | None:
    name = path.name
    if not path.is_file():
        P.add(where, "missing file" if not path.exists() else "is not a regular file")
        return None
    if role == "depth" and path.suffix.lower() == ".npy":
        return _read_npy(path, where, load, P)
    if not load:
        hdr, err = _header(path)
        if err:
            P.add(where, err)
            return None
        w, h, ch, bits = hdr
        err = _channel_problem(role, name, ch, bits)
        if err:
            P.add(where, err)
            return None
        return _Map(None, (w, h))
    img, err = _decode(path)
    if err:
        P.add(where, err)
        return None
    ch = 1 if img.ndim == 2 else img.shape[2]
    bits = 8 * img.itemsize if img.dtype in (np.uint8, np.uint16) else 0
    err = _channel_problem(role, name, ch, bits)
    if err:
        P.add(where, err)
        return None
    size = (int(img.shape[1]), int(img.shape[0]))
    if role == "rgb":
        arr = _to_unit(img)
    elif role == "mask":
        arr = _to_unit(img)[..., None]
    elif role == "normal":
        arr = decode_normal(img)
    else:  # 16-bit / 8-bit depth PNG
        arr = (img.astype(np.float32) * np.float32(depth_scale if depth_scale else 1.0))[..., None]
    return _Map(arr, size)


def _read_npy(path: Path, where: str, load: bool, P: _Problems) -> _Map | None:
    try:
        a = np.load(path, allow_pickle=False, mmap_mode=None if load else "r")
    except Exception as e:  # noqa: BLE001 - numpy raises ValueError/OSError/EOFError/UnpicklingError
        P.add(where, f"unreadable .npy file ({type(e).__name__}: {e})")
        return None
    if not isinstance(a, np.ndarray) or a.dtype.kind != "f":
        P.add(where, f"depth must be a float array (float32), got dtype {getattr(a, 'dtype', type(a).__name__)}")
        return None
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        P.add(where, f"depth must be [H, W] (or [H, W, 1]), got shape {list(a.shape)}")
        return None
    size = (int(a.shape[1]), int(a.shape[0]))
    return _Map(np.asarray(a, dtype=np.float32)[..., None] if load else None, size)


# ----------------------------------------------------------------------------------------- frames
def _file_ref(obj: dict, key: str, default: str | None, exts: Sequence[str], where: str, P: _Problems) -> tuple[str | None, bool]:
    """Validated file name of a map (``(name, ok)``); ``name`` None when absent."""
    v = obj.get(key, default)
    if v is None:
        return None, True
    if not isinstance(v, str) or not _FILE_NAME.match(v) or ".." in v:
        P.add(where, f"{key} must be a file name inside the frame folder (no '/'), got {v!r}")
        return None, False
    if Path(v).suffix.lower() not in exts:
        P.add(where, f"{key} file {v!r} must end in one of {', '.join(exts)}")
        return None, False
    return v, True


def load_frame(
    frame_dir: str | os.PathLike,
    meta: SubjectMeta | None = None,
    *,
    load_images: bool = True,
    name: str | None = None,
) -> Frame:
    """Read and validate one frame folder (``frame.json`` and its maps).

    Args:
        frame_dir: the folder, e.g. ``<subject>/train/0003``.
        meta: the subject, for the J / K / range checks (skipped when None).
        load_images: decode the maps (else only their headers are read to check sizes and channels).
        name: the frame's name (default ``"<split>/<index>"`` from the path).

    Raises:
        DatasetError: listing every problem, each naming its file relative to the subject folder.
    """
    frame_dir = Path(frame_dir)
    root = frame_dir.parent.parent
    rel = name or f"{frame_dir.parent.name}/{frame_dir.name}"
    P = _Problems(root)
    fr = _load_frame(frame_dir, rel, meta, load_images, P)
    P.raise_if_any()
    return fr


def _load_frame(d: Path, rel: str, meta: SubjectMeta | None, load_images: bool, P: _Problems) -> Frame | None:
    jwhere = f"{rel}/frame.json"
    obj = _read_json(d / "frame.json", jwhere, P)
    if obj is None:
        return None
    n_before = len(P.items)
    required = list(FRAME_REQUIRED)
    if meta is None or meta.num_expr != 0:
        required.append("expression")
    missing = _check_keys(obj, FRAME_KEYS, required, jwhere, P)
    reported: set[str] = set(missing)

    arrays: dict[str, np.ndarray | None] = {}
    for key, ndim in (("K", 2), ("w2c", 2), ("pose", 2), ("transl", 1), ("expression", 1), ("keypoints", 2)):
        if key not in obj:
            arrays[key] = None
            continue
        a, err = _numeric(obj[key], key, ndim)
        if err:
            P.add(jwhere, err)
            reported.add(key)
        arrays[key] = a
    if arrays["expression"] is None and "expression" not in obj and "expression" not in missing:
        arrays["expression"] = np.zeros(0)  # allowed to be omitted when num_expr == 0

    view = None
    if obj.get("view") is not None:
        v = obj["view"]
        if not isinstance(v, dict) or set(v) != {"polar", "azimuth", "radius"} or \
                not all(isinstance(v[k], (int, float)) and not isinstance(v[k], bool) for k in v):
            P.add(jwhere, f"view must be {{\"polar\": deg, \"azimuth\": deg, \"radius\": m}} numbers, got {json.dumps(v)[:80]}")
            reported.add("view")
        else:
            view = View(polar=float(v["polar"]), azimuth=float(v["azimuth"]), radius=float(v["radius"]))

    normal_space = obj.get("normal_space", "world")
    if normal_space not in NORMAL_SPACES:
        P.add(jwhere, f"normal_space must be one of {list(NORMAL_SPACES)}, got {normal_space!r}")
        normal_space = None
    depth_scale = obj.get("depth_scale")
    if depth_scale is not None and (not isinstance(depth_scale, (int, float)) or isinstance(depth_scale, bool)
                                    or not np.isfinite(depth_scale) or depth_scale <= 0):
        P.add(jwhere, f"depth_scale must be a positive number (depth units per PNG step), got {depth_scale!r}")
        depth_scale = None

    # --- maps
    names: dict[str, str] = {}
    maps: dict[str, _Map | None] = {}
    for role, key, default, exts in (("rgb", "image", "rgb.png", IMAGE_EXTS), ("mask", "mask", "mask.png", MAP_EXTS),
                                     ("normal", "normal", None, MAP_EXTS), ("depth", "depth", None, DEPTH_EXTS)):
        fname, ok = _file_ref(obj, key, default, exts, jwhere, P)
        if fname is None:
            maps[role] = None
            if not ok and role in ("normal", "depth"):
                reported.add("depth_kind")  # don't also complain about depth_kind without a depth map
            continue
        names[role] = fname
        if role == "depth" and fname.lower().endswith(".png") and depth_scale is None and "depth_scale" not in obj:
            P.add(jwhere, "a PNG depth map needs 'depth_scale' (depth units per PNG step, e.g. 0.001 for millimetres)")
        m = _read_map(d / fname, role, f"{rel}/{fname}", load_images, P, depth_scale)
        maps[role] = m
        if m is None:
            reported.add(role)
            if role == "depth":
                reported.add("depth_kind")

    def arr(role):
        m = maps.get(role)
        return m.array if m is not None else None

    normal = arr("normal")
    w2c = arrays["w2c"]
    if normal is not None and normal_space == "camera":
        if w2c is not None and w2c.shape == (4, 4) and np.isfinite(w2c).all():
            R = w2c[:3, :3].astype(np.float32)
            normal = normal @ R  # n_world = R^T n_cam, per pixel (row vectors)

    frame = Frame(
        K=_f32(arrays["K"]),
        w2c=_f32(w2c),
        pose=_f32(arrays["pose"]),
        transl=_f32(arrays["transl"]),
        expression=_f32(arrays["expression"]),
        width=obj.get("width"),
        height=obj.get("height"),
        rgb=arr("rgb"),
        mask=arr("mask"),
        normal=normal,
        depth=arr("depth"),
        depth_kind=obj.get("depth_kind"),
        view=view,
        keypoints=_f32(arrays["keypoints"]),
        keypoint_layout=obj.get("keypoint_layout"),
        name=rel,
        files=dict(names),
        extra=obj.get("extra", {}),
    )
    if reported & {"width", "height"}:
        reported.add("size")
    sizes = {role: m.size for role, m in maps.items() if m is not None and m.size is not None}
    file_of = {role: f"{rel}/{fname}" for role, fname in names.items()}
    for f, msg in check_frame(frame, meta, names=names, image_sizes=sizes):
        if f in reported:
            continue
        P.add(file_of.get(f, jwhere), msg)
    if len(P.items) > n_before:
        return None
    if frame.normal is not None:  # renormalise (quantisation) now that the norms are known to be sane
        nn = np.linalg.norm(frame.normal, axis=-1, keepdims=True)
        frame.normal = np.where(nn > 0, frame.normal / np.maximum(nn, 1e-12), 0.0).astype(np.float32)
    return frame


# ----------------------------------------------------------------------------------------- subject
def _list_frames(split_dir: Path, split: str, P: _Problems) -> list[str]:
    """Frame folder names of a split in index order; reports bad names and gaps."""
    entries = sorted(e for e in os.listdir(split_dir) if not e.startswith("."))
    frames: list[tuple[int, str]] = []
    for e in entries:
        p = split_dir / e
        if not p.is_dir():
            continue  # stray files are ignored
        if not _FRAME_DIR.match(e) or e != f"{int(e):04d}":
            P.add(f"{split}/{e}", "unexpected folder (frame folders are named 0000, 0001, ... with 4 digits)")
            continue
        frames.append((int(e), e))
    frames.sort()
    idx = [i for i, _ in frames]
    if idx and idx != list(range(len(idx))):
        have = set(idx)
        gaps = [i for i in range(max(idx) + 1) if i not in have]
        shown = ", ".join(f"{i:04d}" for i in gaps[:5]) + (" ..." if len(gaps) > 5 else "")
        found = ", ".join(n for _, n in frames[:8]) + (" ..." if len(frames) > 8 else "")
        P.add(f"{split}/", f"frame folders are not contiguous: missing {shown} (found {found}); "
                           f"the frame order defines the N-shot sets, so renumber them 0000, 0001, ...")
    return [n for _, n in frames]


def load_subject(
    path: str | os.PathLike,
    shots: int | None = None,
    splits: Sequence[str] | None = None,
    load_images: bool = True,
) -> Subject:
    """Load and validate a subject folder.

    Args:
        path: the subject folder (holding ``subject.json``).
        shots: load only the first ``shots`` training frames (the N-shot set); an error if there are fewer.
        splits: the splits to load; each must exist and be non-empty. None (default): ``train`` (required)
            and ``eval`` if the subject has one (real-photo subjects have no evaluation views).
        load_images: decode the image maps; with False only their headers are read (sizes, channels,
            PNG completeness), and ``Frame.rgb/mask/normal/depth`` are None.

    Returns:
        The :class:`Subject`.

    Raises:
        DatasetError: every problem found, one ``file: problem`` line each.
        ValueError / TypeError: bad arguments.
    """
    if shots is not None and (isinstance(shots, bool) or not isinstance(shots, (int, np.integer)) or shots < 1):
        raise ValueError(f"load_subject(): shots must be a positive int or None, got {shots!r}")
    if isinstance(splits, str):
        raise TypeError(f"load_subject(): splits must be a sequence of split names such as ('train', 'eval'), "
                        f"got the string {splits!r}")
    root = Path(path)
    if splits is not None:
        splits = list(splits)
        if not splits:
            raise ValueError("load_subject(): splits must not be empty")
        for s in splits:
            if not isinstance(s, str) or not _SPLIT_NAME.match(s):
                raise ValueError(f"load_subject(): split names must be lowercase identifiers, got {s!r}")
        if shots is not None and "train" not in splits:
            raise ValueError("load_subject(): shots needs the 'train' split among splits")
    if not root.exists():
        raise DatasetError(root, [("", f"subject folder {root} does not exist")])
    if not root.is_dir():
        raise DatasetError(root, [("", f"{root} is not a folder")])

    P = _Problems(root)
    meta = _load_meta(root, P)
    if splits is None:
        splits = ["train"] + (["eval"] if (root / "eval").exists() else [])
    name = (meta.name if meta is not None and isinstance(meta.name, str) else None) or root.name

    loaded: dict[str, list[Frame]] = {}
    available: dict[str, int] = {}
    for split in dict.fromkeys(splits):
        sdir = root / split
        if not sdir.is_dir():
            P.add(f"{split}/", "missing split folder" if not sdir.exists() else "is not a folder")
            continue
        try:
            names = _list_frames(sdir, split, P)
        except OSError as e:
            P.add(f"{split}/", f"cannot list: {e}")
            continue
        available[split] = len(names)
        if not names:
            P.add(f"{split}/", "empty split: no frame folders (0000, 0001, ...)")
            continue
        if split == "train" and shots is not None:
            if shots > len(names):
                n = len(names)
                P.add("train/", f"subject {name} has only {n} training image{'s' if n != 1 else ''}, "
                                f"{shots} shots requested")
            names = names[:shots]
        frames = [_load_frame(sdir / n, f"{split}/{n}", meta, load_images, P) for n in names]
        loaded[split] = [f for f in frames if f is not None]
    P.raise_if_any()
    return Subject(root=root, meta=meta, splits=loaded, num_available=available)


def load_gt_mesh(subject_dir: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """The subject's true surface ``(verts float32 [V, 3] metres, faces int32 [F, 3])`` in the pose
    and frame of its evaluation views, or None when the subject has none (real photos, or a
    benchmark subject generated before the generator wrote it)."""
    p = Path(subject_dir) / GT_MESH
    if not p.is_file():
        return None
    with np.load(p) as z:
        return z["verts"].astype(np.float32), z["faces"].astype(np.int32)
