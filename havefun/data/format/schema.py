"""The subject dataset format: its types, validation rules, normal-map codec and the batch helper.

One folder per subject (see ``docs/DATA.md`` for the full specification)::

    <subject>/
      subject.json              the subject: kind, body model, shared shape, provenance
      train/0000/ ... train/NNNN/   one folder per image, in N-shot order
          frame.json            camera (K, w2c), fitted pose / transl / expression, file names
          rgb.png               8-bit (or 16-bit) RGB
          mask.png              8-bit (or 16-bit) gray, soft allowed, > 0.5 is inside
          normal.png            optional, 16-bit RGB, n -> (n + 1) / 2 * 65535, (0, 0, 0) = background
          depth.npy             optional, float32 [H, W]; "depth_kind": "metric" | "relative"
      eval/0000/ ...            the same for the evaluation views (optional split)

Everything is checked by :func:`check_meta` / :func:`check_frame`, which both the writer
(:mod:`havefun.data.format.writer`: it refuses to write what the loader would reject) and the
loader (:mod:`havefun.data.format.loader`) use, so the two cannot drift apart. Problems are
reported together as one :class:`DatasetError` (a ``ValueError``) with one ``where: what`` line
each, ``where`` naming the file.

Conventions (``docs/conventions.md``): metres and radians, OpenCV cameras (``w2c`` world-to-camera,
``K`` in pixels, top-left pixel centre at (0.5, 0.5)), Anny's world frame (+Y up, body facing +Z),
images float32 in [0, 1], row 0 at the top, normals in world space.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from havefun.render.camera import Cameras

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
    "encode_normal",
    "decode_normal",
    "frames_to_batch",
    "GT_MESH",
]

FORMAT_VERSION = 1
"""The newest ``format_version`` this code reads and the one it writes."""

KINDS = ("body", "hand")
DEPTH_KINDS = ("metric", "relative")
NORMAL_SPACES = ("world", "camera")
SPLITS = ("train", "eval")
"""The standard splits. ``train`` is required; other splits (``eval``, or e.g. ``novel_pose``) are optional."""

MAX_AXIS_ANGLE = 1.5 * math.pi
"""Largest accepted axis-angle norm (radians). Any rotation has a representation of norm <= pi."""
MAX_TRANSL = 100.0
"""Largest accepted root translation norm (metres); larger values are almost always a unit error (mm)."""
ORTHO_TOL = 1e-4
"""Tolerance on ``max |R^T R - I|`` and ``|det R - 1|`` of the rotation part of ``w2c``."""
NORMAL_NORM_TOL = 0.1
"""Foreground normals must have ``| |n| - 1 | <= NORMAL_NORM_TOL`` (they are renormalised on load)."""
PRINCIPAL_POINT_MARGIN = 1.0
"""The principal point must lie within the image grown by this fraction of its size on each side."""

_SPLIT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_MODEL_ID = re.compile(r"^[a-z0-9][a-z0-9._-]*$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")

IMAGE_EXTS = (".png", ".jpg", ".jpeg")
MAP_EXTS = (".png",)
DEPTH_EXTS = (".npy", ".png")


@dataclass(frozen=True)
class ModelInfo:
    """What the format knows about a body-model backend id.

    Attributes:
        kind: the subject kind the model belongs to.
        shape_range: valid ``[lo, hi]`` of every shape parameter, or None (unbounded).
        expression_range: valid ``[lo, hi]`` of every expression coefficient, or None.
    """

    kind: str
    shape_range: tuple[float, float] | None
    expression_range: tuple[float, float] | None


KNOWN_MODELS: dict[str, ModelInfo] = {
    # Anny phenotype parameters (gender, age, muscle, weight, height, proportions, ...) live in
    # [0, 1]; its 52 face-unit expressions are ARKit-style activations in [0, 1].
    "anny-body": ModelInfo(kind="body", shape_range=(0.0, 1.0), expression_range=(0.0, 1.0)),
    "anny-hand": ModelInfo(kind="hand", shape_range=(0.0, 1.0), expression_range=(0.0, 1.0)),
    # the licensed backends (havefun.body.smpl_model): betas and expression PCA coefficients are
    # unbounded standard-deviation units (the model itself refuses |β| > 10)
    **{f"smplx-{g}": ModelInfo(kind="body", shape_range=None, expression_range=None) for g in ("neutral", "male", "female")},
    **{f"mano-{s}": ModelInfo(kind="hand", shape_range=None, expression_range=None) for s in ("right", "left")},
}
"""Backend ids with known ranges. Other ids are accepted (ranges then come from subject.json only)."""


# ----------------------------------------------------------------------------------------- errors
class DatasetError(ValueError):
    """An invalid subject (or an invalid request on one), listing every problem found.

    Attributes:
        root: the subject folder (or None).
        problems: ``[(where, what)]``; ``where`` is a path relative to ``root`` (``"train/0002/mask.png"``),
            ``""`` for the subject as a whole, or an argument name for the writer.
    """

    def __init__(self, root: str | os.PathLike | None, problems: Sequence[tuple[str, str]], header: str | None = None):
        self.root = Path(root) if root is not None else None
        self.problems = [(str(w), str(m)) for w, m in problems]
        if header is None:
            n = len(self.problems)
            header = f"invalid subject {self.root} ({n} problem{'s' if n != 1 else ''})"
        self.header = header
        lines = [f"{header}:"] + [f"  {w}: {m}" if w else f"  {m}" for w, m in self.problems]
        super().__init__("\n".join(lines))


# ----------------------------------------------------------------------------------------- records
@dataclass
class View:
    """Spherical viewpoint of a camera looking at the subject (see ``havefun.render.camera``).

    ``polar``: degrees from world +Y (90 = horizon); ``azimuth``: degrees about +Y from +Z towards +X;
    ``radius``: metres from the look-at target.
    """

    polar: float
    azimuth: float
    radius: float


@dataclass
class SubjectMeta:
    """The contents of ``subject.json``.

    Attributes:
        kind: ``"body"`` or ``"hand"``.
        model: body-model backend id (``"anny-body"``, ``"anny-hand"``, ...).
        num_joints: J, rows of every frame's ``pose`` (row 0 is the root / global orientation).
        num_shape: S, length of ``shape``.
        num_expr: K, length of every frame's ``expression`` (0 for the hand).
        shape: float32 ``[S]`` shape (phenotype) parameters, shared by all images of the subject.
        name: subject id; the loader defaults it to the folder name.
        source: provenance, e.g. ``"fs-anny-body"`` (benchmark) or ``"photos"``.
        seed: random seed of a generated subject, or None.
        notes: free text.
        noise: simulated estimator noise levels of a benchmark (free-form JSON object of finite numbers).
        shape_range, expression_range: valid ``(lo, hi)`` of each parameter; None = the model's default
            (``KNOWN_MODELS``), unbounded for unknown models.
        shape_names, expression_names, joint_names: optional labels (lengths S, K, J).
        extra: free-form JSON object, carried but never interpreted.
    """

    kind: str
    model: str
    num_joints: int
    num_shape: int
    num_expr: int
    shape: np.ndarray
    name: str | None = None
    source: str = "unknown"
    seed: int | None = None
    notes: str = ""
    noise: dict = field(default_factory=dict)
    shape_range: tuple[float, float] | None = None
    expression_range: tuple[float, float] | None = None
    shape_names: list[str] | None = None
    expression_names: list[str] | None = None
    joint_names: list[str] | None = None
    extra: dict = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.shape is not None and not (isinstance(self.shape, np.ndarray) and self.shape.dtype == np.float32):
            try:
                self.shape = _to_f32(self.shape)
            except (TypeError, ValueError) as e:
                raise ValueError(f"SubjectMeta: shape must be a numeric array, got {type(self.shape).__name__} ({e})") from None

    def resolved_shape_range(self) -> tuple[float, float] | None:
        """``shape_range`` or the model's default."""
        if self.shape_range is not None:
            return tuple(self.shape_range)
        info = KNOWN_MODELS.get(self.model)
        return info.shape_range if info else None

    def resolved_expression_range(self) -> tuple[float, float] | None:
        """``expression_range`` or the model's default."""
        if self.expression_range is not None:
            return tuple(self.expression_range)
        info = KNOWN_MODELS.get(self.model)
        return info.expression_range if info else None


@dataclass
class Frame:
    """One image of a subject with its camera and fitted body-model parameters.

    Arrays are numpy float32 (lists, other dtypes and torch tensors are converted; a ``[H, W]`` mask or
    depth gets its trailing axis). Image maps are None when absent (normal, depth) or not loaded
    (``load_subject(..., load_images=False)``).

    Attributes:
        K: ``[3, 3]`` intrinsics in pixels (OpenCV; top-left pixel centre at (0.5, 0.5)).
        w2c: ``[4, 4]`` world-to-camera extrinsics (OpenCV camera frame: +X right, +Y down, +Z forward).
        pose: ``[J, 3]`` axis-angle per bone (radians), in the model's bone order and pose convention
            (:mod:`havefun.body`, ``docs/BODY_MODELS.md``): row 0 is the root (global) rotation.
        transl: ``[3]`` root translation in world (metres).
        expression: ``[K]`` expression coefficients.
        width, height: image size in pixels (inferred from ``rgb`` when None).
        rgb: ``[H, W, 3]`` in [0, 1], values as stored in the file (no gamma conversion).
        mask: ``[H, W, 1]`` in [0, 1] (soft allowed; > 0.5 is inside).
        normal: ``[H, W, 3]`` unit world-space normals, 0 on the background, or None.
        depth: ``[H, W, 1]`` or None: camera-space z in metres (0 = no depth) if ``depth_kind == "metric"``,
            an unknown positive-scale affine function of z (larger = farther) if ``"relative"``.
        depth_kind: ``"metric"`` | ``"relative"`` when ``depth`` is present, else None.
        view: spherical viewpoint (benchmarks), or None.
        keypoints: ``[P, 3]`` 2D keypoints ``(u, v, confidence)`` in pixels, confidence in [0, 1], or None.
        keypoint_layout: name of the keypoint layout (e.g. ``"mediapipe-pose-33"``), or None.
        name: ``"<split>/<index>"`` (set by the loader).
        files: ``{map: file name}`` of the maps on disk (``{"rgb": "rgb.png", "mask": "mask.png", ...}``;
            set by the loader, also with ``load_images=False``).
        extra: free-form JSON object, carried but never interpreted (e.g. benchmark ground truth).
    """

    K: np.ndarray
    w2c: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    expression: np.ndarray
    width: int | None = None
    height: int | None = None
    rgb: np.ndarray | None = None
    mask: np.ndarray | None = None
    normal: np.ndarray | None = None
    depth: np.ndarray | None = None
    depth_kind: str | None = None
    view: View | None = None
    keypoints: np.ndarray | None = None
    keypoint_layout: str | None = None
    name: str = ""
    files: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for attr in ("K", "w2c", "pose", "transl", "expression", "keypoints"):
            v = getattr(self, attr)
            if v is not None and not (isinstance(v, np.ndarray) and v.dtype == np.float32):
                try:
                    setattr(self, attr, _to_f32(v))
                except (TypeError, ValueError) as e:
                    raise ValueError(f"Frame: {attr} must be a numeric array, got {type(v).__name__} ({e})") from None
        for attr in ("rgb", "mask", "normal", "depth"):
            v = getattr(self, attr)
            if v is None:
                continue
            if not (isinstance(v, np.ndarray) and v.dtype == np.float32):
                try:
                    v = _to_f32(v)
                except (TypeError, ValueError) as e:
                    raise ValueError(f"Frame: {attr} must be a numeric array, got {type(v).__name__} ({e})") from None
            if attr in ("mask", "depth") and v.ndim == 2:
                v = v[..., None]  # [H, W] -> [H, W, 1]
            setattr(self, attr, v)
        if isinstance(self.view, Mapping):
            self.view = View(**self.view)
        if self.rgb is not None and getattr(self.rgb, "ndim", 0) >= 2:
            if self.width is None:
                self.width = int(self.rgb.shape[1])
            if self.height is None:
                self.height = int(self.rgb.shape[0])

    @property
    def has_images(self) -> bool:
        return self.rgb is not None and self.mask is not None


@dataclass
class Subject:
    """A loaded subject: its metadata and the frames of each loaded split.

    Attributes:
        root: the subject folder.
        meta: ``subject.json``.
        splits: ``{split: [Frame]}`` in index order (the train split holds the first ``shots``
            frames when ``load_subject(shots=N)`` was used).
        num_available: ``{split: number of frame folders on disk}``.
    """

    root: Path
    meta: SubjectMeta
    splits: dict[str, list[Frame]]
    num_available: dict[str, int] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.meta.name or self.root.name

    @property
    def train(self) -> list[Frame]:
        return self.splits.get("train", [])

    @property
    def eval(self) -> list[Frame]:
        return self.splits.get("eval", [])

    def shots(self, n: int) -> list[Frame]:
        """The N-shot training set: the first ``n`` training frames.

        Raises:
            DatasetError: if fewer than ``n`` training frames are loaded.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"Subject.shots(): n must be a positive int, got {n!r}")
        have = len(self.train)
        if n > have:
            raise DatasetError(
                self.root,
                [("train/", f"subject {self.name} has only {have} training image{'s' if have != 1 else ''}, "
                            f"{n} shots requested")],
            )
        return self.train[: int(n)]

    def batch(self, split: str = "train", n: int | None = None, device="cpu") -> dict:
        """:func:`frames_to_batch` of the first ``n`` frames of ``split`` (all when None), plus
        ``"shape"``: float32 ``[S]``."""
        if split not in self.splits:
            raise ValueError(f"Subject.batch(): split {split!r} is not loaded (loaded: {sorted(self.splits)})")
        frames = self.shots(n) if (split == "train" and n is not None) else self.splits[split][: n]
        out = frames_to_batch(frames, device=device)
        out["shape"] = torch.as_tensor(self.meta.shape, dtype=torch.float32, device=device)
        return out


# ----------------------------------------------------------------------------------------- helpers
def _to_f32(v) -> np.ndarray:
    """Convert nested lists/arrays/tensors to float32 numpy (no validation)."""
    if hasattr(v, "detach"):  # torch tensor
        v = v.detach().cpu().numpy()
    return np.asarray(v, dtype=np.float32)


def _shape_str(shape) -> str:
    return "[" + ", ".join(str(s) for s in shape) + "]"


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _nonfinite_where(a: np.ndarray) -> str:
    bad = ~np.isfinite(a)
    idx = np.argwhere(bad)
    first = tuple(int(i) for i in idx[0]) if idx.size else ()
    kinds = []
    if np.isnan(a).any():
        kinds.append("NaN")
    if np.isinf(a).any():
        kinds.append("inf")
    return f"{'/'.join(kinds)} at {int(bad.sum())} entr{'ies' if bad.sum() != 1 else 'y'} (first at index {list(first)})"


def _check_range(a: np.ndarray, rng, what: str, out: list[str]) -> None:
    if rng is None or a.size == 0:
        return
    lo, hi = float(rng[0]), float(rng[1])
    bad = (a < lo) | (a > hi)
    if bad.any():
        i = int(np.argwhere(bad.reshape(-1))[0][0])
        out.append(
            f"{what} must lie in [{lo:g}, {hi:g}], {int(bad.sum())} value(s) outside "
            f"(first: index {i} = {float(a.reshape(-1)[i]):.6g})"
        )


def _check_range_spec(v, name: str) -> str | None:
    if v is None:
        return None
    try:
        lo, hi = (float(x) for x in v)
    except (TypeError, ValueError):
        return f"{name} must be [lo, hi] (two numbers) or null, got {v!r}"
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        return f"{name} must be two finite numbers with lo < hi, got [{lo}, {hi}]"
    return None


def _check_names(v, n, name: str, count_name: str) -> str | None:
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or not all(isinstance(s, str) for s in v):
        return f"{name} must be a list of strings"
    if n is not None and len(v) != n:
        return f"{name} has {len(v)} entries, expected {count_name}={n}"
    if len(set(v)) != len(v):
        return f"{name} has duplicate entries"
    return None


def _finite_json(obj, path: str = "") -> str | None:
    """First non-finite number (or unsupported type) in a JSON-like object, as a message."""
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return None
    if isinstance(obj, (int, float, np.integer, np.floating)):
        return None if math.isfinite(float(obj)) else f"non-finite number {obj} at {path or 'top level'}"
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if not isinstance(k, str):
                return f"non-string key {k!r} at {path or 'top level'}"
            m = _finite_json(v, f"{path}.{k}" if path else k)
            if m:
                return m
        return None
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            m = _finite_json(v, f"{path}[{i}]")
            if m:
                return m
        return None
    return f"unsupported value of type {type(obj).__name__} at {path or 'top level'}"


def _rotation_problems(R: np.ndarray) -> str | None:
    R = R.astype(np.float64)
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if det < 0:
        return f"w2c rotation is a reflection (det = {det:.4f}); it must be a proper rotation (det = +1)"
    if err > ORTHO_TOL or abs(det - 1.0) > ORTHO_TOL:
        return (f"w2c rotation is not orthonormal (max |R^T R - I| = {err:.2e}, det = {det:.6f}; "
                f"tolerance {ORTHO_TOL:g})")
    return None


# ----------------------------------------------------------------------------------------- checks
def check_meta(meta: SubjectMeta) -> list[tuple[str, str]]:
    """Problems of a :class:`SubjectMeta`, as ``[(field, message)]`` (empty when valid)."""
    out: list[tuple[str, str]] = []

    def add(f: str, m: str) -> None:
        out.append((f, m))

    v = meta.format_version
    if not _is_int(v):
        add("format_version", f"format_version must be an integer, got {v!r}")
    elif v > FORMAT_VERSION:
        add("format_version", f"format_version {v} is newer than this loader supports ({FORMAT_VERSION}); "
                              f"update havefun to read it")
    elif v < 1:
        add("format_version", f"format_version must be >= 1, got {v}")
    if meta.kind not in KINDS:
        add("kind", f"unknown kind {meta.kind!r}; expected one of {list(KINDS)}")
    if not isinstance(meta.model, str) or not _MODEL_ID.match(meta.model):
        add("model", f"model must be a backend id such as 'anny-body' (lowercase letters, digits, '.', '_', '-'), "
                     f"got {meta.model!r}")
    else:
        info = KNOWN_MODELS.get(meta.model)
        if info is not None and meta.kind in KINDS and info.kind != meta.kind:
            add("model", f"model {meta.model!r} is a {info.kind} model but kind is {meta.kind!r}")
    counts = {}
    for f, lo in (("num_joints", 1), ("num_shape", 0), ("num_expr", 0)):
        n = getattr(meta, f)
        if not _is_int(n) or n < lo:
            add(f, f"{f} must be an integer >= {lo}, got {n!r}")
            counts[f] = None
        else:
            counts[f] = int(n)
    for f in ("shape_range", "expression_range"):
        m = _check_range_spec(getattr(meta, f), f)
        if m:
            add(f, m)
    shape = meta.shape
    if shape is None:
        add("shape", "shape is missing")
    else:
        shape = np.asarray(shape)
        S = counts["num_shape"]
        if shape.ndim != 1:
            add("shape", f"shape must be a flat list of num_shape floats, got an array of shape {_shape_str(shape.shape)}")
        elif S is not None and shape.shape[0] != S:
            add("shape", f"shape has {shape.shape[0]} values, expected num_shape={S}")
        elif not np.isfinite(shape).all():
            add("shape", f"shape has {_nonfinite_where(shape)}")
        elif not _check_range_spec(meta.shape_range, "shape_range"):
            msgs: list[str] = []
            what = ("shape parameters (shape_range)" if meta.shape_range is not None
                    else f"shape parameters of model {meta.model!r}")
            _check_range(shape, meta.resolved_shape_range(), what, msgs)
            for m in msgs:
                add("shape", m)
    for f, n, cn in (("shape_names", counts["num_shape"], "num_shape"),
                     ("expression_names", counts["num_expr"], "num_expr"),
                     ("joint_names", counts["num_joints"], "num_joints")):
        m = _check_names(getattr(meta, f), n, f, cn)
        if m:
            add(f, m)
    if meta.name is not None and not isinstance(meta.name, str):
        add("name", f"name must be a string or null, got {meta.name!r}")
    for f in ("source", "notes"):
        if not isinstance(getattr(meta, f), str):
            add(f, f"{f} must be a string, got {getattr(meta, f)!r}")
    if meta.seed is not None and not _is_int(meta.seed):
        add("seed", f"seed must be an integer or null, got {meta.seed!r}")
    for f in ("noise", "extra"):
        v = getattr(meta, f)
        if not isinstance(v, Mapping):
            add(f, f"{f} must be a JSON object, got {type(v).__name__}")
        else:
            m = _finite_json(v)
            if m:
                add(f, f"{f}: {m}")
    return out


def _size_of(a) -> tuple[int, int] | None:
    if a is None or getattr(a, "ndim", 0) < 2:
        return None
    return int(a.shape[1]), int(a.shape[0])


def check_frame(
    frame: Frame,
    meta: SubjectMeta | None = None,
    *,
    names: Mapping[str, str] | None = None,
    image_sizes: Mapping[str, tuple[int, int]] | None = None,
    require_images: bool = False,
) -> list[tuple[str, str]]:
    """Problems of a :class:`Frame`, as ``[(field, message)]`` (empty when valid).

    Args:
        frame: the frame; fields that are None are skipped (except where ``require_images``).
        meta: the subject, for J / K / range checks (skipped when None).
        names: display names of the maps in messages (``{"rgb": "rgb.png", ...}``); default the field names.
        image_sizes: ``{map: (W, H)}`` for maps present on disk but not loaded (size checks only).
        require_images: rgb and mask must be present (the writer sets this).

    ``field`` is one of the Frame's attribute names, or ``"size"`` for the frame-level width/height.
    """
    names = {"rgb": "rgb", "mask": "mask", "normal": "normal", "depth": "depth", **(names or {})}
    sizes = dict(image_sizes or {})
    out: list[tuple[str, str]] = []

    def add(f: str, m: str) -> None:
        out.append((f, m))

    # --- image size
    W, H = frame.width, frame.height
    size_ok = _is_int(W) and _is_int(H) and W > 0 and H > 0
    if not size_ok:
        add("size", f"width and height must be positive integers, got width={W!r}, height={H!r}")

    # --- intrinsics
    K = frame.K
    if K is None:
        add("K", "K is missing")
    elif K.shape != (3, 3):
        add("K", f"K must be a 3x3 matrix, got shape {_shape_str(K.shape)}")
    elif not np.isfinite(K).all():
        add("K", f"K has {_nonfinite_where(K)}")
    else:
        fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        if fx <= 0 or fy <= 0:
            add("K", f"K must have positive focal lengths (pixels), got fx={fx:g}, fy={fy:g}")
        if abs(float(K[1, 0])) > 1e-6 or abs(float(K[2, 0])) > 1e-6 or abs(float(K[2, 1])) > 1e-6 \
                or abs(float(K[2, 2]) - 1.0) > 1e-6:
            rows = " / ".join("[" + ", ".join(f"{float(x):g}" for x in K[r]) + "]" for r in (1, 2))
            add("K", f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got rows {rows}")
        if size_ok:
            m = PRINCIPAL_POINT_MARGIN
            if not (-m * W <= cx <= (1 + m) * W and -m * H <= cy <= (1 + m) * H):
                add("K", f"principal point ({cx:g}, {cy:g}) is far outside the {W}x{H} image "
                         f"(allowed: within {m:g}x the image size of its border)")

    # --- extrinsics
    T = frame.w2c
    if T is None:
        add("w2c", "w2c is missing")
    elif T.shape != (4, 4):
        add("w2c", f"w2c must be a 4x4 matrix, got shape {_shape_str(T.shape)}")
    elif not np.isfinite(T).all():
        add("w2c", f"w2c has {_nonfinite_where(T)}")
    else:
        if np.abs(T[3].astype(np.float64) - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
            add("w2c", f"w2c last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        m = _rotation_problems(T[:3, :3])
        if m:
            add("w2c", m)

    # --- body-model parameters
    J = meta.num_joints if meta is not None and _is_int(meta.num_joints) else None
    Kx = meta.num_expr if meta is not None and _is_int(meta.num_expr) else None
    p = frame.pose
    if p is None:
        add("pose", "pose is missing")
    elif p.ndim != 2 or p.shape[1] != 3 or (J is not None and p.shape[0] != J):
        add("pose", f"pose must be [J, 3] axis-angle with J={J if J is not None else 'num_joints'}, "
                    f"got shape {_shape_str(p.shape)}")
    elif not np.isfinite(p).all():
        add("pose", f"pose has {_nonfinite_where(p)}")
    else:
        norms = np.linalg.norm(p.astype(np.float64), axis=1)
        bad = np.nonzero(norms > MAX_AXIS_ANGLE)[0]
        if bad.size:
            j = int(bad[0])
            add("pose", f"pose axis-angle norm out of range at {bad.size} joint(s) (first: joint {j}, "
                        f"|pose[{j}]| = {norms[j]:.3f} rad > {MAX_AXIS_ANGLE:.3f} = 1.5 pi); wrap angles to [0, pi]")
    t = frame.transl
    if t is None:
        add("transl", "transl is missing")
    elif t.shape != (3,):
        add("transl", f"transl must be [3] (metres), got shape {_shape_str(t.shape)}")
    elif not np.isfinite(t).all():
        add("transl", f"transl has {_nonfinite_where(t)}")
    elif float(np.linalg.norm(t)) > MAX_TRANSL:
        add("transl", f"transl norm {float(np.linalg.norm(t)):.4g} m exceeds {MAX_TRANSL:g} m (is it in millimetres?)")
    e = frame.expression
    if e is None:
        add("expression", "expression is missing")
    elif e.ndim != 1 or (Kx is not None and e.shape[0] != Kx):
        add("expression", f"expression must be [K] with K=num_expr={Kx if Kx is not None else '?'}, "
                          f"got shape {_shape_str(e.shape)}")
    elif not np.isfinite(e).all():
        add("expression", f"expression has {_nonfinite_where(e)}")
    elif meta is not None:
        msgs: list[str] = []
        what = ("expression coefficients (expression_range)" if meta.expression_range is not None
                else f"expression coefficients of model {meta.model!r}")
        _check_range(e, meta.resolved_expression_range(), what, msgs)
        for m in msgs:
            add("expression", m)

    # --- images
    if require_images:
        for f in ("rgb", "mask"):
            if getattr(frame, f) is None:
                add(f, f"{f} is required")
    for f in ("rgb", "mask", "normal", "depth"):
        a = getattr(frame, f)
        if a is not None:
            sizes[f] = _size_of(a)
    rgb = frame.rgb
    if rgb is not None:
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            add("rgb", f"{names['rgb']} must be [H, W, 3] RGB, got shape {_shape_str(rgb.shape)}")
        elif not np.isfinite(rgb).all():
            add("rgb", f"{names['rgb']} has {_nonfinite_where(rgb)}")
        elif rgb.size and (rgb.min() < 0.0 or rgb.max() > 1.0):
            add("rgb", f"{names['rgb']} values must lie in [0, 1], got [{rgb.min():.4g}, {rgb.max():.4g}]"
                       + (" (divide 8-bit images by 255)" if rgb.max() > 1.0 else ""))
    rgb_size = sizes.get("rgb")
    if rgb_size is not None and size_ok and rgb_size != (W, H):
        add("size", f"width/height {W}x{H} do not match the {rgb_size[0]}x{rgb_size[1]} image {names['rgb']}")
    ref_size, ref_name = (rgb_size, names["rgb"]) if rgb_size is not None else ((W, H) if size_ok else None, "width/height")
    for f in ("mask", "normal", "depth"):
        s = sizes.get(f)
        if s is not None and ref_size is not None and s != ref_size:
            add(f, f"{names[f]} is {s[0]}x{s[1]} (WxH) but {ref_name} is {ref_size[0]}x{ref_size[1]}")
    mask = frame.mask
    if mask is not None:
        if mask.ndim != 3 or mask.shape[2] != 1:
            add("mask", f"{names['mask']} must be [H, W, 1], got shape {_shape_str(mask.shape)}")
        elif not np.isfinite(mask).all():
            add("mask", f"{names['mask']} has {_nonfinite_where(mask)}")
        elif mask.size and (mask.min() < 0.0 or mask.max() > 1.0):
            add("mask", f"{names['mask']} values must lie in [0, 1], got [{mask.min():.4g}, {mask.max():.4g}]")
    n = frame.normal
    if n is not None:
        if n.ndim != 3 or n.shape[2] != 3:
            add("normal", f"{names['normal']} must be [H, W, 3], got shape {_shape_str(n.shape)}")
        elif not np.isfinite(n).all():
            add("normal", f"{names['normal']} has {_nonfinite_where(n)}")
        else:
            norm = np.linalg.norm(n.astype(np.float64), axis=-1)
            fg = norm > 0
            bad = fg & (np.abs(norm - 1.0) > NORMAL_NORM_TOL)
            if bad.any():
                i, j = (int(x) for x in np.argwhere(bad)[0])
                add("normal", f"{names['normal']} has {int(bad.sum())} foreground pixel(s) that are not unit normals "
                              f"(first: row {i}, column {j}, |n| = {norm[i, j]:.3f}); background must be exactly 0")
    d = frame.depth
    has_depth = d is not None or "depth" in sizes
    if d is not None:
        if d.ndim != 3 or d.shape[2] != 1:
            add("depth", f"{names['depth']} must be [H, W, 1], got shape {_shape_str(d.shape)}")
        elif not np.isfinite(d).all():
            add("depth", f"{names['depth']} has {_nonfinite_where(d)}")
        elif frame.depth_kind == "metric" and d.size and d.min() < 0:
            add("depth", f"{names['depth']} is metric depth and must be >= 0 (camera z in metres, 0 = none), "
                         f"got min {d.min():.4g}")
    if has_depth and frame.depth_kind not in DEPTH_KINDS:
        add("depth_kind", f"depth_kind must be one of {list(DEPTH_KINDS)} when there is a depth map, "
                          f"got {frame.depth_kind!r}")
    if not has_depth and frame.depth_kind is not None:
        add("depth_kind", f"depth_kind is {frame.depth_kind!r} but the frame has no depth map")

    # --- optional extras
    v = frame.view
    if v is not None:
        try:
            pol, az, rad = float(v.polar), float(v.azimuth), float(v.radius)
        except (TypeError, ValueError, AttributeError):
            add("view", f"view must be {{polar, azimuth, radius}} numbers, got {v!r}")
        else:
            if not all(math.isfinite(x) for x in (pol, az, rad)):
                add("view", f"view has non-finite values {v}")
            elif not (0.0 <= pol <= 180.0) or rad <= 0:
                add("view", f"view needs polar in [0, 180] degrees and radius > 0 metres, got polar={pol:g}, radius={rad:g}")
    kp = frame.keypoints
    if kp is not None:
        if kp.ndim != 2 or kp.shape[1] != 3:
            add("keypoints", f"keypoints must be [P, 3] (u, v, confidence), got shape {_shape_str(kp.shape)}")
        elif not np.isfinite(kp).all():
            add("keypoints", f"keypoints has {_nonfinite_where(kp)}")
        elif kp.size and (kp[:, 2].min() < 0 or kp[:, 2].max() > 1):
            add("keypoints", "keypoint confidences (third column) must lie in [0, 1]")
    if frame.keypoint_layout is not None and not isinstance(frame.keypoint_layout, str):
        add("keypoint_layout", f"keypoint_layout must be a string, got {frame.keypoint_layout!r}")
    if not isinstance(frame.extra, Mapping):
        add("extra", f"extra must be a JSON object, got {type(frame.extra).__name__}")
    else:
        m = _finite_json(frame.extra)
        if m:
            add("extra", f"extra: {m}")
    return out


# ----------------------------------------------------------------------------------------- codecs
def encode_normal(normal_hw3: np.ndarray) -> np.ndarray:
    """World normals ``[H, W, 3]`` in [-1, 1] (0 = background) to the 16-bit PNG encoding ``uint16 [H, W, 3]``:
    ``round((n + 1) / 2 * 65535)``, background ``(0, 0, 0)``."""
    n = np.asarray(normal_hw3, dtype=np.float64)
    fg = np.linalg.norm(n, axis=-1, keepdims=True) > 0
    enc = np.round((np.clip(n, -1.0, 1.0) + 1.0) * 0.5 * 65535.0)
    return np.where(fg, enc, 0).astype(np.uint16)


def decode_normal(enc_hw3: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_normal` for a uint8 or uint16 ``[H, W, 3]`` array: float32 normals
    (not renormalised), 0 where all three channels are 0."""
    enc = np.asarray(enc_hw3)
    scale = 65535.0 if enc.dtype == np.uint16 else 255.0
    n = enc.astype(np.float64) / scale * 2.0 - 1.0
    bg = (enc == 0).all(axis=-1, keepdims=True)
    return np.where(bg, 0.0, n).astype(np.float32)


#: the true surface of a benchmark subject, relative to its folder (see :func:`write_subject`)
GT_MESH = "gt/mesh.npz"


# ----------------------------------------------------------------------------------------- batch
def frames_to_batch(frames: Sequence[Frame], device: str | torch.device = "cpu") -> dict[str, Any]:
    """Stack frames into torch tensors for the optimizer.

    All frames must have their images loaded and share one image size (frames of a subject may
    differ in size; crop or resize them first, ``Cameras.crop/resize`` adjust ``K``), one J and one K.

    Returns a dict (float32 tensors on ``device``; N frames, H x W pixels):
        ``rgb [N, H, W, 3]``, ``mask [N, H, W, 1]``,
        ``normal [N, H, W, 3]`` or None (no frame has one; zeros for frames without), ``has_normal [N]`` bool,
        ``depth [N, H, W, 1]`` or None, ``has_depth [N]`` bool, ``depth_kind`` (str or None),
        ``K [N, 3, 3]``, ``w2c [N, 4, 4]``, ``pose [N, J, 3]``, ``transl [N, 3]``, ``expression [N, K]``,
        ``view [N, 3]`` (polar, azimuth, radius) or None unless every frame has one,
        ``keypoints [N, P, 3]`` or None unless every frame has the same P,
        ``cameras``: :class:`havefun.render.camera.Cameras`, ``names``: list of frame names.

    Raises:
        ValueError: empty input, images not loaded, or frames that cannot be stacked (the message says which).
    """
    frames = list(frames)
    if not frames:
        raise ValueError("frames_to_batch(): frames is empty")
    for i, f in enumerate(frames):
        if not isinstance(f, Frame):
            raise TypeError(f"frames_to_batch(): frames[{i}] must be a Frame, got {type(f).__name__}")
        if not f.has_images:
            raise ValueError(f"frames_to_batch(): frame {f.name or i} has no images; load with load_images=True")
    f0 = frames[0]
    H, W = f0.rgb.shape[:2]
    for f in frames[1:]:
        if f.rgb.shape[:2] != (H, W):
            raise ValueError(
                f"frames_to_batch(): frames must share one image size to be stacked, got {W}x{H} ({f0.name}) and "
                f"{f.rgb.shape[1]}x{f.rgb.shape[0]} ({f.name}); crop or resize them first (Cameras.crop/resize adjust K)"
            )
        if f.pose.shape != f0.pose.shape or f.expression.shape != f0.expression.shape:
            raise ValueError(
                f"frames_to_batch(): frames must share J and K, got pose {list(f0.pose.shape)} / expression "
                f"{list(f0.expression.shape)} ({f0.name}) and {list(f.pose.shape)} / {list(f.expression.shape)} ({f.name})"
            )
    kinds = {f.depth_kind for f in frames if f.depth is not None}
    if len(kinds) > 1:
        raise ValueError(f"frames_to_batch(): frames mix depth kinds {sorted(kinds)}; use one kind per batch")

    def stack(attr):
        return torch.from_numpy(np.stack([getattr(f, attr) for f in frames])).to(device)

    def optional(attr, channels):
        present = [getattr(f, attr) is not None for f in frames]
        if not any(present):
            return None, torch.zeros(len(frames), dtype=torch.bool, device=device)
        zeros = np.zeros((H, W, channels), np.float32)
        t = torch.from_numpy(np.stack([getattr(f, attr) if p else zeros for f, p in zip(frames, present)]))
        return t.to(device), torch.tensor(present, dtype=torch.bool, device=device)

    normal, has_normal = optional("normal", 3)
    depth, has_depth = optional("depth", 1)
    view = None
    if all(f.view is not None for f in frames):
        view = torch.tensor([[f.view.polar, f.view.azimuth, f.view.radius] for f in frames], dtype=torch.float32,
                            device=device)
    keypoints = None
    if all(f.keypoints is not None for f in frames) and len({f.keypoints.shape for f in frames}) == 1:
        keypoints = stack("keypoints")
    K, w2c = stack("K"), stack("w2c")
    return {
        "rgb": stack("rgb"),
        "mask": stack("mask"),
        "normal": normal,
        "has_normal": has_normal,
        "depth": depth,
        "has_depth": has_depth,
        "depth_kind": next(iter(kinds)) if kinds else None,
        "K": K,
        "w2c": w2c,
        "pose": stack("pose"),
        "transl": stack("transl"),
        "expression": stack("expression"),
        "view": view,
        "keypoints": keypoints,
        "cameras": Cameras(K=K, w2c=w2c, width=int(W), height=int(H)),
        "names": [f.name for f in frames],
    }
