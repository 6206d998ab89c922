"""Anny body and hand (NAVER Labs, Apache-2.0 code / CC0 data) behind :class:`ParametricModel`.

Anny itself takes about a minute and up to ~1.5 GB of ``ANNY_CACHE_DIR`` to build. We export what
the project needs once into a compact float32 asset (:func:`build_asset`, ``torch.save`` of plain
tensors, ~30 MB for the body) under ``HAVEFUN_CACHE_DIR`` (default ``~/.cache/havefun``), and
:class:`AnnyModel` reimplements Anny's forward in plain torch from it: loading takes a fraction of
a second and never imports ``anny``.

What is reimplemented (checked against Anny's own forward in ``tests/body/test_body.py``):

* rest vertices = template + compact phenotype blendshapes · coefficients + face units · activations;
* rest bone heads = template heads + head blendshapes · coefficients;
* phenotype -> blendshape coefficients: Anny's ``phenotype_blendshape_weights`` (piecewise-linear
  interpolation between the MakeHuman anchors, products over the variation mask, race and breast
  parameters at their defaults) followed by the compact-basis projection;
* forward kinematics and dense LBS (:mod:`havefun.body.base`).

Frames: Anny is Z-up, facing -Y. The asset is stored in the project's frame (docs/conventions.md:
+Y up, facing +Z, +X = the body's left): the body by the rotation ``x' = Rx(-90°) x``; the hand is
moved to a wrist frame (origin at the wrist bone head of the default shape, fingers along +Y,
palm facing +Z, thumb towards +X). ``frame_rotation``/``frame_translation`` in the asset map
Anny's world coordinates to ours: ``x' = R x + t``.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Optional

import torch
import torch.nn.functional as F

from havefun.body.base import ParametricModel
from havefun.io.atomic import atomic_path
from havefun.body._anny_fast import fast_target_reader
from havefun.body._build import Progress, exclusive
from havefun.io import write_json_atomic

__all__ = [
    "AnnyModel",
    "FORMAT_VERSION",
    "KINDS",
    "build_asset",
    "save_asset",
    "load_asset",
    "asset_path",
    "default_cache_dir",
    "ensure_asset",
    "build_lock",
    "anny_cache_dir",
    "build_and_save",
    "AssetError",
    "build_anny",
    "export_asset",
    "anny_world_bone_poses",
]

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
FORMAT_NAME = "havefun-anny-asset"
KINDS = ("body", "hand")

# How each kind is built in Anny (recorded in the asset).
_ANNY_CONFIG = {
    "body": dict(rig="anny", topology="anny", facial_actions="all"),
    "hand": dict(rig="anny-hand.R", topology="hand.R", facial_actions="none"),
}

# Phenotype features of Anny in its column order (anny.models.model_data.PHENOTYPE_VARIATIONS),
# copied into the asset at export time; the interpolated ones have anchors, "race" is normalised.
_RACE = "race"


class AssetError(RuntimeError):
    """A cached asset is missing, corrupt or stale (it is rebuilt by :func:`ensure_asset`)."""


def default_cache_dir() -> Path:
    """``$HAVEFUN_CACHE_DIR`` or ``~/.cache/havefun``."""
    env = os.environ.get("HAVEFUN_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "havefun"


def asset_path(kind: str, cache_dir: Optional[os.PathLike] = None) -> Path:
    """Path of the cached asset of ``kind`` (``"body"`` or ``"hand"``)."""
    _check_kind("asset_path()", kind)
    base = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return base / f"anny_{kind}_v{FORMAT_VERSION}.pt"


def _check_kind(fn: str, kind: Any) -> None:
    if kind not in KINDS:
        raise ValueError(f"{fn}: kind must be one of {list(KINDS)}, got {kind!r}")


def _installed_anny_version() -> Optional[str]:
    try:
        return importlib.metadata.version("anny")
    except importlib.metadata.PackageNotFoundError:
        return None


# ---------------------------------------------------------------------------------------- export
def _hand_frame(joints: torch.Tensor, names: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation R and translation t (Anny -> ours, float64) of the right hand's wrist frame."""
    j = {n: joints[i] for i, n in enumerate(names)}
    origin = j["wrist.R"]
    y = j["finger3-1.R"] - origin  # towards the middle finger's knuckle
    y = y / y.norm()
    across = j["finger2-1.R"] - j["finger5-1.R"]  # pinky -> index knuckle, towards the thumb side
    z = torch.linalg.cross(across, y)
    z = z / z.norm()
    x = torch.linalg.cross(y, z)
    basis = torch.stack([x, y, z], 1)  # columns: our axes in Anny's coordinates
    rot = basis.T
    return rot, -rot @ origin


def _flat_hand_pose(names: list[str], parents: list[int], bone_axes: torch.Tensor) -> torch.Tensor:
    """Pose [J, 3] (hand frame) that removes the flexion of the four fingers: a flat hand.

    In the hand frame (fingers along +Y, palm facing +Z), flexion is a rotation about +X. Each
    phalanx ``finger{f}-{1,2,3}`` of fingers 2-5 (index..pinky) is turned about +X so that its axis
    (the bone's y axis, which Anny aims at the bone's tail) ends up with no +Z component, i.e. in
    the palm plane; rotations about one fixed axis compose additively, so phalanx ``k`` turns by
    ``e_parent - e_k`` (``e`` = elevation ``atan2(y_z, y_y)`` of the rest axis; ``e_parent = 0``
    for the proximal phalanx). Finger splay (abduction) and the thumb are left as in the rest pose.
    """
    pose = torch.zeros(len(names), 3, dtype=torch.float64)
    elevation = torch.atan2(bone_axes[:, 2, 1], bone_axes[:, 1, 1])  # of each bone's y axis
    for b, name in enumerate(names):
        if not name.startswith("finger") or name.startswith("finger1-"):
            continue
        phalanx = name.split(".")[0].split("-")[1]
        e_parent = 0.0 if phalanx == "1" else float(elevation[parents[b]])
        pose[b, 0] = e_parent - float(elevation[b])
    return pose


def _part_labels(uv, face_uv, faces, n_verts):
    """Per-face and per-vertex body-part labels from Anny's UV segmentation image."""
    import numpy as np
    import PIL.Image
    import yaml

    from anny.paths import get_anny_root_dir

    root = Path(get_anny_root_dir()) / "data/segmentation"
    image = np.asarray(PIL.Image.open(root / "body_parts_segmentation.png").convert("RGB"))
    with open(root / "body_parts_segmentation.yaml") as f:
        colors = yaml.safe_load(f)["colors"]
    names = list(colors)
    # same lookup as anny.face_segmentation.get_face_segmentation_mask (face centre in UV)
    centre = uv[face_uv].mean(1).numpy()
    h, w = image.shape[:2]
    u = np.clip(np.round(centre[:, 0] * w).astype(np.int64), 0, w - 1)
    v = np.clip(np.round((1 - centre[:, 1]) * h).astype(np.int64), 0, h - 1)
    face_colors = image[v, u]
    face_labels = np.full(len(face_uv), -1, dtype=np.int64)
    for k, name in enumerate(names):
        face_labels[np.all(face_colors == np.asarray(colors[name]), axis=-1)] = k
    # unmatched faces (anti-aliased borders) take the label of the nearest-colour part
    missing = face_labels < 0
    if missing.any():
        palette = np.asarray([colors[n] for n in names], dtype=np.float64)
        d = ((face_colors[missing][:, None, :].astype(np.float64) - palette[None]) ** 2).sum(-1)
        face_labels[missing] = d.argmin(1)
    counts = np.zeros((n_verts, len(names)), dtype=np.int64)
    fv = faces.numpy()
    for corner in range(3):
        np.add.at(counts, (fv[:, corner], face_labels), 1)
    vert_labels = counts.argmax(1)
    return names, torch.from_numpy(face_labels), torch.from_numpy(vert_labels)


def build_anny(kind: str, skinning_method: str = "lbs"):
    """Build the Anny model (float64) that the ``kind`` asset is exported from (slow the first
    time: ~1 min and ~1.5 GB written to ``ANNY_CACHE_DIR``; seconds afterwards)."""
    _check_kind("build_anny()", kind)
    import anny

    cfg = _ANNY_CONFIG[kind]
    with fast_target_reader():  # Anny's per-line target parsing is ~90 % of a first build
        return anny.Anny(
            rig=cfg["rig"],
            topology=cfg["topology"],
            facial_actions=cfg["facial_actions"],
            pose_parameterization="local-ref",
            skinning_method=skinning_method,
        )


@torch.no_grad()
def build_asset(kind: str, anny_model=None) -> dict:
    """Export the ``kind`` model from Anny into a dict of plain (float32 / int64) tensors.

    Args:
        kind: ``"body"`` or ``"hand"``.
        anny_model: an already built :func:`build_anny` model of that kind (built here if None).
    Returns:
        the asset dict (see docs/BODY_MODELS.md, "Asset format").
    """
    _check_kind("build_asset()", kind)
    import anny
    from anny.models.model_data import PHENOTYPE_VARIATIONS
    from anny.models.phenotype import make_phenotype_anchors

    m = anny_model if anny_model is not None else build_anny(kind)
    f64 = torch.float64
    labels = list(m.blendshape_labels)
    n_phen = len(m.blendshapes) - len(m.facial_action_labels) - 2 * len(m.local_change_labels)
    if m.local_change_labels or not all(lbl.startswith("phenotype_basis:") for lbl in labels[:n_phen]):
        raise AssetError(f"build_asset(): unexpected Anny blendshape layout: {labels[:3]} ... {labels[-3:]}")
    expr_rows = list(range(n_phen, n_phen + len(m.facial_action_labels)))
    if [lbl.split(":", 1)[1] for lbl in (labels[i] for i in expr_rows)] != list(m.facial_action_labels):
        raise AssetError("build_asset(): facial-action blendshape rows are not where expected")
    if expr_rows and float(m.bone_heads_blendshapes[expr_rows].abs().max()) != 0.0:
        raise AssetError("build_asset(): Anny's facial actions move bone heads; the exporter assumes they do not")

    names = list(m.bone_labels)
    parents = [int(p) for p in m.bone_parents]
    template = m.template_vertices.to(f64)
    blend = m.blendshapes.to(f64)
    heads = m.template_bone_heads.to(f64)
    heads_blend = m.bone_heads_blendshapes.to(f64)

    # default-shape rest state (for the frame, bone axes, canonical pose)
    phen_default = torch.full((1, len(m.phenotype_labels)), 0.5, dtype=m.dtype)
    coeffs0 = m._get_phenotype_blendshape_coefficients(
        phen_default,
        torch.zeros(1, 0, dtype=m.dtype),
        torch.zeros(1, len(m.facial_action_labels), dtype=m.dtype),
    )
    rest0 = m.get_rest_model(coeffs0)
    rest_axes = rest0["rest_bone_poses"][0, :, :3, :3].to(f64)

    if kind == "body":
        rot = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=f64)  # Rx(-90°)
        trans = torch.zeros(3, dtype=f64)
    else:
        rot, trans = _hand_frame(rest0["rest_bone_heads"][0].to(f64), names)

    def pts(x):  # points: rotate + translate
        return x @ rot.T + trans

    def vecs(x):  # offsets: rotate only
        return x @ rot.T

    bone_axes = rot @ rest_axes
    # canonical pose = the zero pose for both (exact: the canonical mesh is the LBS rest mesh)
    canonical = torch.zeros(len(names), 3, dtype=f64)
    flat = _flat_hand_pose(names, parents, bone_axes) if kind == "hand" else torch.zeros(len(names), 3, dtype=f64)

    # texture coordinates: keep the used ones only (the hand references a small part of the atlas)
    face_uv = m.face_texture_coordinate_indices.to(torch.int64)
    used = torch.unique(face_uv)
    uv = m.texture_coordinates.to(f64)[used]
    face_uv = torch.searchsorted(used, face_uv)
    faces = m.faces.to(torch.int64)

    part_names, face_parts, vert_parts = _part_labels(uv, face_uv, faces, len(template))

    variations = [(feat, list(vals)) for feat, vals in PHENOTYPE_VARIATIONS.items()]
    anchors = {k: v.to(torch.float32) for k, v in make_phenotype_anchors(torch.float64).items()}

    f32 = torch.float32
    asset = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "anny_version": getattr(anny, "__version__", _installed_anny_version() or "unknown"),
        "kind": kind,
        "anny_config": dict(_ANNY_CONFIG[kind], pose_parameterization="local-ref", phenotype_blendshapes="compact"),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "frame_rotation": rot.to(f32),
        "frame_translation": trans.to(f32),
        "joint_names": names,
        "parents": parents,
        "template_vertices": pts(template).to(f32),
        "shape_dirs": vecs(blend[:n_phen]).to(f32).contiguous(),
        "template_joints": pts(heads).to(f32),
        "joint_shape_dirs": vecs(heads_blend[:n_phen]).to(f32).contiguous(),
        "shape_names": list(m.phenotype_labels),
        "shape_default": torch.full((len(m.phenotype_labels),), 0.5, dtype=f32),
        "shape_range": (0.0, 1.0),
        "phenotype_variations": variations,
        "phenotype_anchors": anchors,
        "phenotype_mask": m.stacked_phenotype_blend_shapes_mask.to(f32).contiguous(),
        "phenotype_projection": m.phenotype_blendshape_projection.to(f32).contiguous(),
        "expression_names": list(m.facial_action_labels),
        "expr_dirs": vecs(blend[expr_rows]).permute(1, 2, 0).to(f32).contiguous()
        if expr_rows
        else torch.zeros(len(template), 3, 0, dtype=f32),
        "faces": faces,
        "uv": uv.to(f32),
        "face_uv": face_uv,
        "skin_weight_values": m.vertex_bone_weights.to(f32).contiguous(),
        "skin_weight_indices": m.vertex_bone_indices.to(torch.int64).contiguous(),
        "canonical_pose": canonical.to(f32),
        "flat_hand_pose": flat.to(f32),
        "bone_axes": bone_axes.to(f32),
        "part_names": part_names,
        "face_part_labels": face_parts,
        "part_labels": vert_parts,
    }
    return asset


def save_asset(asset: dict, path: os.PathLike) -> Path:
    """Write ``asset`` atomically (temp file + ``os.replace``) to ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(asset, tmp)
    return path


_REQUIRED = (
    "joint_names", "parents", "template_vertices", "shape_dirs", "template_joints", "joint_shape_dirs",
    "shape_names", "shape_default", "shape_range", "phenotype_variations", "phenotype_anchors",
    "phenotype_mask", "phenotype_projection", "expression_names", "expr_dirs", "faces", "uv", "face_uv",
    "skin_weight_values", "skin_weight_indices", "canonical_pose", "flat_hand_pose", "bone_axes",
    "part_names", "face_part_labels", "part_labels",
)  # fmt: skip


def load_asset(path: os.PathLike, kind: Optional[str] = None, check_anny_version: bool = True) -> dict:
    """Read and check an asset file.

    Raises:
        AssetError: the file is missing, unreadable, of another format/kind/version, or was
            exported by another Anny version than the installed one (``check_anny_version``).
    """
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"no asset at {path}")
    try:
        asset = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated / garbage file
        raise AssetError(f"corrupt asset {path}: {type(exc).__name__}: {exc}") from exc
    if not isinstance(asset, dict) or asset.get("format") != FORMAT_NAME:
        raise AssetError(f"{path} is not a {FORMAT_NAME} file")
    if asset.get("format_version") != FORMAT_VERSION:
        raise AssetError(f"{path} has format version {asset.get('format_version')}, expected {FORMAT_VERSION}")
    if kind is not None and asset.get("kind") != kind:
        raise AssetError(f"{path} holds a {asset.get('kind')!r} model, expected {kind!r}")
    missing = [k for k in _REQUIRED if k not in asset]
    if missing:
        raise AssetError(f"{path} lacks {missing}")
    installed = _installed_anny_version()
    if check_anny_version and installed is not None and asset.get("anny_version") != installed:
        raise AssetError(f"{path} was exported from anny {asset.get('anny_version')}, but anny {installed} is installed")
    return asset


def export_asset(kind: str, cache_dir: Optional[os.PathLike] = None, anny_model=None) -> Path:
    """Build the ``kind`` asset from Anny and write it to :func:`asset_path`; returns the path.
    No lock and no progress: :func:`ensure_asset` and ``python -m havefun.body.export`` add both."""
    asset = build_asset(kind, anny_model=anny_model)
    return save_asset(asset, asset_path(kind, cache_dir))


# The build's expected wall time on a first run (empty ANNY_CACHE_DIR), until this machine has
# built one and recorded its own time in <HAVEFUN_CACHE_DIR>/anny_build_times.json.
_DEFAULT_BUILD_S = {"body": 90.0, "hand": 60.0}
BUILD_LOCK = "havefun_build.lock"  # in ANNY_CACHE_DIR: one Anny build at a time, whatever the kind or asset folder


def _cache_base(cache_dir: Optional[os.PathLike]) -> Path:
    return Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()


def _build_estimate(kind: str, cache_dir: Optional[os.PathLike]) -> tuple[float, str]:
    try:
        rec = json.loads((_cache_base(cache_dir) / "anny_build_times.json").read_text())[kind]
        return float(rec["seconds"]), "the last build on this machine"
    except (OSError, ValueError, KeyError, TypeError):
        return _DEFAULT_BUILD_S[kind], "a first build on a 2-core machine"


def _record_build_time(kind: str, cache_dir: Optional[os.PathLike], seconds: float) -> None:
    path = _cache_base(cache_dir) / "anny_build_times.json"
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        rec = {}
    rec[kind] = {"seconds": round(seconds, 1), "anny_version": _installed_anny_version(), "date": time.strftime("%Y-%m-%d")}
    write_json_atomic(path, rec)


def anny_cache_dir() -> Path:
    """Anny's own cache folder (``$ANNY_CACHE_DIR`` or ``~/.cache/anny``, as :mod:`anny.paths` reads it)."""
    try:
        from anny.paths import get_anny_cache_path
    except ImportError:
        env = os.environ.get("ANNY_CACHE_DIR")
        return Path(env).expanduser() if env else Path.home() / ".cache" / "anny"
    return Path(get_anny_cache_path())


def build_lock(cache_dir: Optional[os.PathLike] = None, task: str = "building an Anny asset", **kw):
    """The exclusive lock every Anny asset build holds (:func:`havefun.body._build.exclusive` on
    ``$ANNY_CACHE_DIR/havefun_build.lock``). It sits with what the build fills first, Anny's own
    ~1.5 GB cache, so processes that share it build one at a time whatever the kind and whatever
    their asset folder; a waiting process finds its asset written when it gets the lock.
    (``cache_dir`` is the asset folder, unused for the lock; kept for the callers' symmetry.)"""
    return exclusive(anny_cache_dir() / BUILD_LOCK, task, **kw)


def build_and_save(kind: str, cache_dir: Optional[os.PathLike] = None, *, stream=None, every: float = 15.0) -> Path:
    """Build Anny, export the ``kind`` asset and write it, reporting progress (numbered steps, and
    every ``every`` seconds the elapsed time and an estimate of the time left) on ``stream``
    (default stderr). Call it holding :func:`build_lock`. Returns the asset's path."""
    _check_kind("build_and_save()", kind)
    est, basis = _build_estimate(kind, cache_dir)
    path = asset_path(kind, cache_dir)
    with Progress(f"building the Anny {kind} asset", est, 3, every=every, basis=basis, stream=stream) as p:
        with p.step("the Anny model", note="anny.Anny; on a cold ANNY_CACHE_DIR it writes up to ~1.5 GB there"):
            anny_model = build_anny(kind)
        with p.step("exporting the compact asset"):
            asset = build_asset(kind, anny_model=anny_model)
        with p.step(f"writing {path}"):
            save_asset(asset, path)
    _record_build_time(kind, cache_dir, p.seconds)
    return path


def ensure_asset(kind: str, cache_dir: Optional[os.PathLike] = None) -> dict:
    """Load the cached ``kind`` asset, (re)building it from Anny when missing, corrupt or stale.

    The build holds :func:`build_lock`: a second process that needs an asset meanwhile waits (and
    says so), then loads what the first one wrote. Progress goes to stderr (:func:`build_and_save`).
    """
    _check_kind("ensure_asset()", kind)
    path = asset_path(kind, cache_dir)
    try:
        return load_asset(path, kind)
    except AssetError:
        pass
    with build_lock(cache_dir, f"building the Anny {kind} asset"):
        try:  # another process may have built it while this one waited
            return load_asset(path, kind)
        except AssetError as exc:
            if path.exists():
                logger.warning("havefun.body: %s; rebuilding it from Anny", exc)
            else:
                logger.warning("havefun.body: no %s asset at %s; building it from Anny (about a minute)", kind, path)
            if _installed_anny_version() is None:
                raise AssetError(f"{exc}; and anny is not installed to rebuild it (pip install 'anny>=0.6.2,<0.7')") from exc
        build_and_save(kind, cache_dir)
    return load_asset(path, kind)


# ---------------------------------------------------------------------------------------- model
def _interpolation_coefficients(value: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Anny's ``linear_interpolation_coefficients`` (no extrapolation): [B] -> [B, n].

    Values are clamped to the anchor range; at an anchor the gradient is one-sided (from below),
    like Anny's, so the default 0.5 keeps a non-zero gradient.
    """
    n = anchors.shape[0]
    value = torch.where(value < anchors[0], anchors[0], value)
    value = torch.where(value > anchors[-1], anchors[-1], value)
    idx = torch.searchsorted(anchors, value.contiguous(), side="left").clamp(1, n - 1)
    lo, hi = anchors[idx - 1], anchors[idx]
    alpha = (value - lo) / (hi - lo)
    return alpha[:, None] * F.one_hot(idx, n).to(value.dtype) + (1 - alpha)[:, None] * F.one_hot(idx - 1, n).to(
        value.dtype
    )


class AnnyModel(ParametricModel):
    """Anny body (13,718 vertices, 104 bones, 52 face units) or right hand (1,609 vertices, 21
    bones) from an exported asset; see :mod:`havefun.body.base` for the pose convention.

    Shape parameters are Anny's phenotypes ``['gender', 'age', 'muscle', 'weight', 'height',
    'proportions']`` in [0, 1] (default 0.5; race, cup size and firmness stay at Anny's defaults).
    Extra attributes: ``part_names``, ``part_labels`` (int64 [V]), ``face_part_labels`` (int64 [F])
    from Anny's body-part segmentation; ``bone_axes`` (float32 [J, 3, 3], the default shape's rest
    bone frames in world axes, columns = the bone's x/y/z, y along the bone), ``anny_version``,
    ``frame_rotation`` / ``frame_translation`` (Anny world -> ours).
    """

    def __init__(self, asset: dict) -> None:
        kind = asset["kind"]
        n_verts = asset["template_vertices"].shape[0]
        n_joints = len(asset["joint_names"])
        weights = torch.zeros(n_verts, n_joints, dtype=torch.float32)
        weights.scatter_add_(1, asset["skin_weight_indices"], asset["skin_weight_values"].float())
        weights = weights / weights.sum(1, keepdim=True)
        super().__init__(
            kind=kind,
            joint_names=asset["joint_names"],
            parents=asset["parents"],
            faces=asset["faces"],
            uv=asset["uv"],
            face_uv=asset["face_uv"],
            skin_weights=weights,
            expr_dirs=asset["expr_dirs"],
            shape_names=asset["shape_names"],
            shape_default=asset["shape_default"],
            shape_range=tuple(asset["shape_range"]),
            expression_names=asset["expression_names"],
            canonical_pose=asset["canonical_pose"],
            model_id=f"anny-{kind}",
            shape_description=f"Anny phenotypes {list(asset['shape_names'])}",
            spec={"backend": "anny", "kind": kind},
        )
        self.anny_version = asset.get("anny_version")
        self.part_names = list(asset["part_names"])
        n_coeffs = asset["shape_dirs"].shape[0]
        self.register_buffer("template_vertices", asset["template_vertices"].float().contiguous())
        self.register_buffer("shape_dirs", asset["shape_dirs"].float().reshape(n_coeffs, -1).contiguous())
        self.register_buffer("template_joints", asset["template_joints"].float().contiguous())
        self.register_buffer("joint_shape_dirs", asset["joint_shape_dirs"].float().reshape(n_coeffs, -1).contiguous())
        self.register_buffer("phenotype_mask", asset["phenotype_mask"].float().contiguous())
        self.register_buffer("phenotype_projection", asset["phenotype_projection"].float().contiguous())
        self.register_buffer("bone_axes", asset["bone_axes"].float().contiguous())
        self.register_buffer("frame_rotation", asset["frame_rotation"].float())
        self.register_buffer("frame_translation", asset["frame_translation"].float())
        self.register_buffer("part_labels", asset["part_labels"].to(torch.int64))
        self.register_buffer("face_part_labels", asset["face_part_labels"].to(torch.int64))
        self.register_buffer("_flat_hand_pose", asset["flat_hand_pose"].float(), persistent=False)
        self._variations = [(feat, list(vals)) for feat, vals in asset["phenotype_variations"]]
        for feat, anchor in asset["phenotype_anchors"].items():
            self.register_buffer(f"_anchors_{feat}", anchor.float(), persistent=False)

    def shape_coefficients(self, shape: torch.Tensor) -> torch.Tensor:
        """Compact phenotype-blendshape coefficients [B, C] from phenotypes ``shape`` [B, S]
        (Anny's ``phenotype_blendshape_weights`` + projection, without input checks)."""
        bsz = shape.shape[0]
        columns = []
        for feat, vals in self._variations:
            if feat == _RACE:
                # each race value defaults to 0.5; Anny normalises them to sum to one
                columns.append(shape.new_full((bsz, len(vals)), 1.0 / len(vals)))
                continue
            if feat in self.shape_names:
                value = shape[:, self.shape_names.index(feat)]
            else:
                value = shape.new_full((bsz,), 0.5)
            columns.append(_interpolation_coefficients(value, getattr(self, f"_anchors_{feat}").to(shape.dtype)))
        phens = torch.cat(columns, 1)  # [B, 26]
        mask = self.phenotype_mask
        weights = torch.prod(phens[:, None, :] * mask + (1 - mask), dim=-1)  # [B, R]
        return weights @ self.phenotype_projection

    def _rest_geometry(self, shape, expression):
        coeffs = self.shape_coefficients(shape)
        bsz = coeffs.shape[0]
        verts = self.template_vertices + (coeffs @ self.shape_dirs).reshape(bsz, -1, 3)
        joints = self.template_joints + (coeffs @ self.joint_shape_dirs).reshape(bsz, -1, 3)
        if expression is not None and expression.shape[0] > bsz:
            verts = verts.expand(expression.shape[0], -1, -1)
            joints = joints.expand(expression.shape[0], -1, -1)
        return self._apply_expression(verts, expression), joints

    def flat_hand_pose(self) -> torch.Tensor:
        """Hand model only: a pose [J, 3] that straightens the four fingers into the palm plane.

        Anny's rest (= canonical, zero) hand is relaxed, each finger joint flexed by ~7-20°. This
        pose turns each phalanx of the index..pinky about the hand frame's +X axis so that it lies
        in the palm plane (splay and thumb unchanged). Note that using it as a canonical pose
        makes canonical-to-pose skinning an approximation (LBS does not compose), ~1.5 mm here.
        """
        if self.kind != "hand":
            raise ValueError(f"{type(self).__name__}.flat_hand_pose(): only the hand model has one, this is the {self.kind}")
        return self._flat_hand_pose.to(self.dtype).clone()

    def bone_index(self, name: str) -> int:
        """Index of the bone called ``name`` (ValueError listing close names otherwise)."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            close = [n for n in self.joint_names if name.split(".")[0][:4] in n][:8]
            raise ValueError(f"{type(self).__name__}.bone_index(): no bone {name!r} in the {self.kind} model; similar: {close}") from None


def anny_world_bone_poses(model: AnnyModel, transforms: torch.Tensor, anny_rest_bone_poses: torch.Tensor) -> torch.Tensor:
    """Anny ``'world'`` pose parameters (posed bone frames, Anny coordinates) equivalent to our
    rest-relative ``transforms`` [B, J, 4, 4]: ``W = C^-1 · T · C · P`` with ``C`` our frame map and
    ``P`` Anny's rest bone poses [B or 1, J, 4, 4]. Used to compare with Anny's own forward."""
    c = torch.eye(4, dtype=transforms.dtype, device=transforms.device)
    c[:3, :3] = model.frame_rotation.to(transforms.dtype)
    c[:3, 3] = model.frame_translation.to(transforms.dtype)
    c_inv = torch.linalg.inv(c)
    return c_inv @ transforms @ c @ anny_rest_bone_poses.to(transforms.dtype)
