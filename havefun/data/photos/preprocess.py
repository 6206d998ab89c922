"""Real-photo preprocessing: masks, 2D keypoints, crops and cameras for an unconstrained album.

The paper's real use (Sec. 4.4): 2–8 photos of one person (or one hand) in different poses, from any
camera. :func:`preprocess_album` reads a folder of JPEG/PNG photos and, per photo:

1. decodes it upright (EXIF orientation applied) and reads the focal length from EXIF
   (``FocalLengthIn35mmFilm``, else ``FocalLength`` with ``FocalPlaneXResolution``), else uses
   :attr:`PreprocessConfig.default_focal_35mm`; :attr:`PreprocessConfig.fov_deg` overrides both;
2. runs MediaPipe 0.10.21 in its own environment (:mod:`havefun.data.photos.mediapipe_env`): for bodies the
   BlazePose person detector (to count people), the pose landmark model (33 keypoints and its person
   segmentation), the full-range face detector (also to count people); for hands the palm detector +
   hand landmark model (21 keypoints, handedness) and the selfie segmentation;
3. checks the photo: unreadable, no person / hand, several, subject too small, subject cut off —
   each a :class:`PhotoError` naming the file; the other photos are still processed;
4. refines the mask at its boundary (GrabCut on a trimap from the model's soft mask, hands also
   seeded with their skeleton; then a guided filter for a soft edge; :func:`refine_mask`);
5. crops a square around the subject, resizes it to :attr:`PreprocessConfig.resolution`, composites
   the photo on white with the mask (the renderer's background) and keeps the crop in the intrinsics
   (``K`` of the crop, the convention of :meth:`havefun.render.Cameras.crop`). A left hand is
   mirrored into a right hand (the hand model is a right hand) when ``mirror_left_hands``.

Output folder (written atomically)::

    <out>/preprocess.json        the config, per photo: ok or its error, and for the good ones the crop
                                 box, K, focal source, keypoints (u, v, confidence) in crop pixels,
                                 MediaPipe's world landmarks, mirrored flag
    <out>/images/<stem>/rgb.png  the crop composited on white (what the reconstruction sees)
    <out>/images/<stem>/mask.png the refined mask (8-bit, soft edge)
    <out>/images/<stem>/photo.png the raw crop (no compositing)

:mod:`havefun.fitting` turns it into a subject of the dataset format (docs/DATA.md).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from havefun.body import load_model
from havefun.data.photos.keypoints import keypoint_map
from havefun.data.photos.landmarks import HAND_BONES, HAND_LANDMARKS, POSE_LANDMARKS
from havefun.io.atomic import atomic_dir

__all__ = [
    "PreprocessConfig",
    "PhotoError",
    "AlbumError",
    "PhotoResult",
    "POSE_LANDMARKS",
    "HAND_LANDMARKS",
    "PHOTO_EXTS",
    "list_photos",
    "count_people",
    "read_photo",
    "focal_from_exif",
    "run_mediapipe",
    "refine_mask",
    "preprocess_album",
    "load_preprocessed",
]

PHOTO_EXTS = (".jpg", ".jpeg", ".png")

_PALM = (0, 1, 5, 9, 13, 17)
_HEAD = tuple(range(0, 11))
_FEET = (27, 28, 29, 30, 31, 32)
_HANDS = (15, 16)
_HAND_DETECT_PAD = 0.15  # hands are padded by this fraction (edge pixels repeated): the palm detector
# misses hands that fill the frame (7 of 8 FS-Anny hand views found with it, 5 of 8 without)
_DIAG_35MM = math.hypot(36.0, 24.0)  # 43.27 mm: the diagonal of a 35 mm film frame


@dataclass
class PreprocessConfig:
    """Options of :func:`preprocess_album` (the ``preprocess`` Hydra app's schema)."""

    kind: str = "body"  # body | hand
    resolution: int = 512  # side of the square crops written
    margin: float = 0.08  # crop margin on each side, as a fraction of the subject's larger extent
    fov_deg: Optional[float] = None  # vertical field of view of every photo (overrides EXIF)
    default_focal_35mm: float = 35.0  # 35 mm-equivalent focal length when EXIF has none (63.4° diagonal)
    max_detect_side: int = 1280  # photos are downscaled to this for MediaPipe (it resizes to 256 anyway)
    min_detection_confidence: float = 0.5
    min_subject_px: int = 128  # the subject's larger extent in the photo must be at least this (pixels)
    require_full_body: bool = True  # body: head, hands and feet in the frame (else "cut off")
    mirror_left_hands: bool = True  # hand: mirror a left hand into a right hand (the model's side)
    refine: str = "grabcut"  # grabcut | guided | none
    min_images: int = 1  # fewer good photos than this is an error of the whole album

    def __post_init__(self) -> None:
        problems = []
        if self.kind not in ("body", "hand"):
            problems.append(f"kind must be 'body' or 'hand', got {self.kind!r}")
        if self.resolution < 32:
            problems.append(f"resolution must be >= 32, got {self.resolution}")
        if not 0.0 <= self.margin <= 1.0:
            problems.append(f"margin must be in [0, 1], got {self.margin}")
        if self.fov_deg is not None and not 1.0 < self.fov_deg < 170.0:
            problems.append(f"fov_deg must be in (1, 170) degrees or null, got {self.fov_deg}")
        if not self.default_focal_35mm > 0:
            problems.append(f"default_focal_35mm must be positive, got {self.default_focal_35mm}")
        if self.refine not in ("grabcut", "guided", "none"):
            problems.append(f"refine must be grabcut, guided or none, got {self.refine!r}")
        if self.min_images < 1 or self.min_subject_px < 1 or self.max_detect_side < 64:
            problems.append("min_images and min_subject_px must be >= 1 and max_detect_side >= 64")
        if not 0.0 < self.min_detection_confidence < 1.0:
            problems.append(f"min_detection_confidence must be in (0, 1), got {self.min_detection_confidence}")
        if problems:
            raise ValueError("PreprocessConfig: " + "; ".join(problems))


class PhotoError(ValueError):
    """One photo cannot be used; ``file`` names it, ``reason`` says why (and what to do)."""

    def __init__(self, file: str | os.PathLike, reason: str):
        self.file = str(file)
        self.reason = reason
        super().__init__(f"{self.file}: {reason}")


class AlbumError(ValueError):
    """The album as a whole cannot be used (missing folder, no photos, too few good ones)."""


@dataclass
class PhotoResult:
    """What the preprocessing made of one photo (``error`` is None for a good one)."""

    file: str
    name: str
    error: Optional[str] = None
    width: int = 0  # the upright photo's size
    height: int = 0
    focal_px: float = 0.0
    focal_source: str = ""
    crop: list = field(default_factory=list)  # [x0, y0, side] in the photo's pixels
    K: list = field(default_factory=list)  # 3x3 of the crop
    keypoints: list = field(default_factory=list)  # P x 3 (u, v, confidence) in crop pixels
    keypoint_layout: str = ""
    world_landmarks: list = field(default_factory=list)  # MediaPipe's metric landmarks (P x 3)
    mirrored: bool = False
    people: int = 0  # persons / hands MediaPipe found
    subject_px: float = 0.0  # the subject's larger extent in the photo (pixels)

    @property
    def ok(self) -> bool:
        return self.error is None


# ----------------------------------------------------------------------------------------- reading
def list_photos(folder: str | os.PathLike) -> list[Path]:
    """The photos of ``folder`` (``.jpg``, ``.jpeg``, ``.png``, any case; hidden files skipped), sorted by name.

    Raises:
        AlbumError: the folder does not exist or holds no photo.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise AlbumError(f"photo folder {folder} does not exist (or is not a folder)")
    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in PHOTO_EXTS)
    if not files:
        others = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))[:5]
        raise AlbumError(f"photo folder {folder} holds no .jpg/.jpeg/.png photo" + (f" (found: {', '.join(others)})" if others else ""))
    return files


def _exif_ratio(v) -> Optional[float]:
    try:
        f = float(v[0]) / float(v[1]) if isinstance(v, tuple) else float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) and f > 0 else None


def focal_from_exif(exif, width: int, height: int) -> tuple[Optional[float], str]:
    """Focal length in pixels of an upright ``width × height`` photo from its EXIF, and where it came from.

    ``FocalLengthIn35mmFilm`` (tag 41989) scales the 35 mm frame's diagonal (43.27 mm) to the image
    diagonal; else ``FocalLength`` (37386) in mm × ``FocalPlaneXResolution`` (41486, pixels per
    ``FocalPlaneResolutionUnit`` 41488: 2 = inch, 3 = cm, 4 = mm), rescaled from ``ExifImageWidth``
    (40962) to the photo's size. Returns ``(None, "")`` when neither is there.
    """
    if exif is None:
        return None, ""
    try:
        ifd = dict(exif.get_ifd(0x8769))
    except Exception:
        ifd = {}
    tags = {**dict(exif), **ifd}
    f35 = _exif_ratio(tags.get(41989))
    diag = math.hypot(width, height)
    if f35:
        return f35 / _DIAG_35MM * diag, f"exif FocalLengthIn35mmFilm={f35:g} mm"
    f_mm, res = _exif_ratio(tags.get(37386)), _exif_ratio(tags.get(41486))
    if f_mm and res:
        unit = {2: 25.4, 3: 10.0, 4: 1.0}.get(int(tags.get(41488, 2) or 2), 25.4)  # mm per unit
        px_per_mm = res / unit
        ew = _exif_ratio(tags.get(40962))
        longest = max(width, height)
        scale = longest / ew if ew else 1.0
        return f_mm * px_per_mm * scale, f"exif FocalLength={f_mm:g} mm x FocalPlaneXResolution"
    return None, ""


def read_photo(path: str | os.PathLike) -> tuple[np.ndarray, Optional[float], str]:
    """Decode a photo upright (EXIF orientation applied) as uint8 RGB ``[H, W, 3]``.

    Returns ``(rgb, focal_px or None, focal source)``. Grayscale and RGBA photos are converted
    (RGBA composited on white).

    Raises:
        PhotoError: the file cannot be read or decoded (truncated, not an image, empty).
    """
    import PIL.Image
    import PIL.ImageOps

    path = Path(path)
    try:
        with PIL.Image.open(path) as im:
            im.load()
            exif = im.getexif()
            up = PIL.ImageOps.exif_transpose(im)
            if up.mode in ("RGBA", "LA", "P"):
                up = up.convert("RGBA")
                bg = PIL.Image.new("RGBA", up.size, (255, 255, 255, 255))
                up = PIL.Image.alpha_composite(bg, up)
            rgb = np.asarray(up.convert("RGB"), dtype=np.uint8).copy()
    except (OSError, ValueError, SyntaxError, PIL.Image.DecompressionBombError) as e:
        raise PhotoError(path.name, f"unreadable photo ({type(e).__name__}: {e}); is it a complete JPEG/PNG file?") from None
    if rgb.ndim != 3 or rgb.shape[0] < 2 or rgb.shape[1] < 2:
        raise PhotoError(path.name, f"unreadable photo: decoded to an empty image {rgb.shape}")
    h, w = rgb.shape[:2]
    f, src = focal_from_exif(exif, w, h)
    return rgb, f, src


# ----------------------------------------------------------------------------------------- mediapipe
def _worker_script() -> Path:
    return Path(__file__).with_name("_mediapipe_worker.py")


def run_mediapipe(kind: str, images: Sequence[np.ndarray], *, min_detection_confidence: float = 0.5,
                  timeout: float = 600.0) -> list:
    """Run the MediaPipe worker on uint8 RGB images; per image a dict of arrays (see
    :mod:`havefun.data.photos._mediapipe_worker`) or an ``Exception`` for an image MediaPipe failed on.

    Creates the MediaPipe environment on first use (:func:`havefun.data.photos.mediapipe_env.ensure_env`).
    """
    import cv2

    # at call time, as below: ``python -m havefun.data.photos.mediapipe_env`` must not find itself
    # imported by its package first (runpy would run a second copy of the module)
    from havefun.data.photos.mediapipe_env import MediapipeEnvError, ensure_env

    py = ensure_env()
    with tempfile.TemporaryDirectory(prefix="havefun-mp-") as tmp:
        tmp = Path(tmp)
        items = []
        for i, img in enumerate(images):
            p = tmp / f"{i:04d}.png"
            cv2.imwrite(str(p), np.ascontiguousarray(img[..., ::-1]))
            items.append({"path": str(p), "out": str(tmp / f"{i:04d}.npz")})
        req = {"kind": kind, "images": items, "result": str(tmp / "result.json"),
               "options": {"min_detection_confidence": float(min_detection_confidence)}}
        (tmp / "request.json").write_text(json.dumps(req))
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
        env.update(GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="3", OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
        try:
            r = subprocess.run([str(py), "-I", str(_worker_script()), str(tmp / "request.json")], capture_output=True,
                               text=True, timeout=timeout, env=env)
        except subprocess.TimeoutExpired:
            raise MediapipeEnvError(f"the MediaPipe worker did not finish within {timeout:.0f} s") from None
        if r.returncode != 0 or not (tmp / "result.json").exists():
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-12:])
            raise MediapipeEnvError(f"the MediaPipe worker failed (exit {r.returncode}):\n{tail}")
        res = json.loads((tmp / "result.json").read_text())["images"]
        out = []
        for item, rr in zip(items, res):
            if rr["ok"]:
                with np.load(item["out"]) as z:
                    out.append({k: z[k] for k in z.files})
            else:
                out.append(RuntimeError(rr["error"]))
        return out


# ----------------------------------------------------------------------------------------- masks
def _components(binary: np.ndarray, keep_frac: float = 0.02) -> np.ndarray:
    """``binary`` with its small connected components (< keep_frac of the largest) removed."""
    import cv2

    n, lab, stats, _ = cv2.connectedComponentsWithStats(binary.astype(np.uint8), connectivity=8)
    if n <= 2:
        return binary.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.nonzero(areas >= keep_frac * areas.max())[0] + 1
    return np.isin(lab, keep)


def refine_mask(rgb: np.ndarray, soft: np.ndarray, method: str = "grabcut", sure_fg: Optional[np.ndarray] = None,
                sure_bg: Optional[np.ndarray] = None) -> np.ndarray:
    """Refine a soft segmentation ``soft [H, W]`` in [0, 1] at its boundary, guided by ``rgb`` (uint8).

    ``grabcut``: a trimap from the soft mask (sure foreground: ``soft > 0.9`` eroded by ~1.5 % of the
    image; sure background: ``soft < 0.1`` away from the foreground by the same band; probable
    foreground / background in the band by ``soft > 0.5``; ``sure_fg`` / ``sure_bg`` boolean seeds on
    top), 4 GrabCut iterations (OpenCV), then a guided filter (radius ~0.6 %, image-guided) for a soft
    edge. ``guided``: the guided filter on the soft mask alone. ``none``: ``soft`` unchanged.

    Returns float32 ``[H, W]`` in [0, 1].
    """
    import cv2

    soft = np.clip(soft.astype(np.float32), 0.0, 1.0)
    if method == "none":
        return soft
    h, w = soft.shape
    r = max(1, int(round(0.006 * max(h, w))))
    if method == "grabcut":
        band = max(2, int(round(0.015 * max(h, w))))
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
        fg = cv2.erode((soft > 0.9).astype(np.uint8), ker) > 0
        near = cv2.dilate((soft > 0.1).astype(np.uint8), ker) > 0
        gc = np.where(soft > 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD).astype(np.uint8)
        gc[~near] = cv2.GC_BGD
        gc[fg] = cv2.GC_FGD
        if sure_bg is not None:
            gc[sure_bg] = cv2.GC_BGD
        if sure_fg is not None:
            gc[sure_fg] = cv2.GC_FGD
        if (gc == cv2.GC_FGD).any() or (gc == cv2.GC_PR_FGD).any():
            if ((gc == cv2.GC_BGD) | (gc == cv2.GC_PR_BGD)).any():
                bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
                cv2.grabCut(np.ascontiguousarray(rgb[..., ::-1]), gc, None, bgd, fgd, 4, cv2.GC_INIT_WITH_MASK)
        hard = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.float32)
        hard = _components(hard > 0.5).astype(np.float32)
        src = hard
    elif method == "guided":
        src = soft
    else:
        raise ValueError(f"refine_mask(): method must be grabcut, guided or none, got {method!r}")
    out = cv2.ximgproc.guidedFilter(guide=np.ascontiguousarray(rgb), src=src, radius=r, eps=(0.02 * 255) ** 2)
    out = np.clip(out, 0.0, 1.0)
    # the filter must only soften the edge: far from the boundary keep the hard decision
    inner = cv2.erode((src > 0.5).astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    outer = cv2.dilate((src > 0.5).astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    out[inner] = 1.0
    out[~outer] = 0.0
    return out.astype(np.float32)


# ----------------------------------------------------------------------------------------- analysis
def _box_of(mask: np.ndarray, pts: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    x = list(xs + 0.5) + list(pts[:, 0])
    y = list(ys + 0.5) + list(pts[:, 1])
    return float(min(x)), float(min(y)), float(max(x)), float(max(y))


def _border_contact(mask: np.ndarray, box: tuple) -> list[str]:
    """Image sides along which the mask runs for >= 2 % of the subject's extent."""
    h, w = mask.shape
    bw, bh = max(box[2] - box[0], 1.0), max(box[3] - box[1], 1.0)
    sides = []
    for name, line, ext in (("top", mask[0], bw), ("bottom", mask[-1], bw), ("left", mask[:, 0], bh), ("right", mask[:, -1], bh)):
        if line.sum() >= max(2.0, 0.02 * ext):
            sides.append(name)
    return sides


def count_people(pose_landmarks: np.ndarray, detections: np.ndarray, faces: np.ndarray, W: int, H: int,
                 conf: float = 0.5) -> tuple[int, int, int]:
    """How many people a body photo shows: ``(people, person detections, other people's faces)``.

    The pose model found one person (``pose_landmarks [33, 4]``, normalised x, y, z, visibility).
    ``detections`` (BlazePose's person detector) and ``faces`` (the full-range face detector) are
    ``[N, 5]`` rows (score, xmin, ymin, width, height; normalised), rows below ``conf`` ignored.
    The person's head size ``s`` is the distance between its ears (landmarks 7, 8), else 12 % of the
    landmarks' height. A face is another person's unless its centre lies inside the person's box (the
    visible landmarks' box padded by ``s``: the person's own face, a second detection of it, a face
    printed on a shirt) or it is small and far from the body (under half the person's face width,
    the largest face inside the box or else ``s``, and more than that width outside the box: a
    poster, a distant bystander). ``people = max(detections, 1 + other faces)``.
    """
    n_det = int((detections[:, 0] >= conf).sum()) if len(detections) else 0
    faces = faces[faces[:, 0] >= conf] if len(faces) else np.zeros((0, 5))
    if not len(faces):
        return max(n_det, 1), n_det, 0
    vis = pose_landmarks[:, 3] > 0.5
    if vis.sum() < 2:
        vis = np.ones(len(pose_landmarks), bool)
    px, py = pose_landmarks[vis, 0] * W, pose_landmarks[vis, 1] * H
    ears = pose_landmarks[[7, 8]]
    s = float(np.hypot((ears[0, 0] - ears[1, 0]) * W, (ears[0, 1] - ears[1, 1]) * H)) if (ears[:, 3] > 0.5).all() else 0.0
    if not s > 0:
        s = 0.12 * float(py.max() - py.min())
    x0, y0, x1, y1 = px.min() - s, py.min() - s, px.max() + s, py.max() + s
    fw = faces[:, 3] * W
    fx, fy = (faces[:, 1] + 0.5 * faces[:, 3]) * W, (faces[:, 2] + 0.5 * faces[:, 4]) * H
    inside = (fx >= x0) & (fx <= x1) & (fy >= y0) & (fy <= y1)
    ref = float(fw[inside].max()) if inside.any() else s
    gap = np.hypot(np.maximum(np.maximum(x0 - fx, fx - x1), 0.0), np.maximum(np.maximum(y0 - fy, fy - y1), 0.0))
    small_far = (fw < 0.5 * ref) & (gap > ref)
    n_faces = int((~inside & ~small_far).sum())
    return max(n_det, 1 + n_faces), n_det, n_faces


def _analyse_body(det: dict, W: int, H: int, cfg: PreprocessConfig, file: str):
    lm = det.get("pose_landmarks")
    if lm is None:
        raise PhotoError(file, "no person found (MediaPipe Pose detected nobody); use a photo where one person is clearly visible")
    people, n_det, n_faces = count_people(lm, det.get("detections", np.zeros((0, 5))), det.get("faces", np.zeros((0, 5))),
                                          W, H, cfg.min_detection_confidence)
    if people > 1:
        raise PhotoError(file, f"several people found ({people}: {n_det} by the person detector, {n_faces} faces besides "
                               "the person's own); crop the photo to the one person to reconstruct")
    pts = np.stack([lm[:, 0] * W, lm[:, 1] * H], -1)
    vis = np.clip(lm[:, 3], 0.0, 1.0)
    soft = det.get("pose_mask")
    if soft is None:
        soft = det["selfie_mask"]
    soft = _resize_float(soft, W, H)
    binary = _components(soft > 0.5)
    if binary.sum() == 0:
        raise PhotoError(file, "no person found (the person segmentation is empty)")
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= W) & (pts[:, 1] >= 0) & (pts[:, 1] <= H)
    box = _box_of(binary, pts[(vis > 0.5) & inside])
    extent = max(box[2] - box[0], box[3] - box[1])
    if extent < cfg.min_subject_px:
        raise PhotoError(file, f"subject too small: the person spans {extent:.0f} px, at least {cfg.min_subject_px} px "
                               "are needed (min_subject_px); use a closer or higher-resolution photo")
    if cfg.require_full_body:
        missing = []
        for part, idx in (("head", _HEAD), ("hands", _HANDS), ("feet", _FEET)):
            idx = list(idx)
            out = (~inside[idx]) | (vis[idx] < 0.3)
            if out.mean() > 0.5:
                missing.append(part)
        sides = _border_contact(binary, box)
        if missing or sides:
            what = []
            if sides:
                what.append("the person touches the " + "/".join(sides) + " edge of the photo")
            if missing:
                what.append("the " + ", ".join(missing) + " are outside the photo or not visible")
            raise PhotoError(file, "subject cut off: " + " and ".join(what) + "; use a photo that shows the whole "
                                   "body (or set require_full_body=false to fit the visible part)")
    kps = np.concatenate([pts, vis[:, None]], -1)
    world = det.get("pose_world")
    return soft, binary, box, kps, (world[:, :3] if world is not None else None), people, None, None


def _hand_seeds(kps: np.ndarray, W: int, H: int, forearm: float, world: Optional[np.ndarray] = None):
    """Sure-foreground skeleton, sure background and the kept region of a hand (full-photo pixels).

    The forearm is cut where the model's mesh ends: ``forearm`` wrist -> middle-knuckle lengths past
    the wrist, measured in 3D on MediaPipe's metric world landmarks (so a foreshortened palm does not
    move the cut) and brought into the image by the 2D similarity that maps them onto the keypoints.
    """
    import cv2

    pts = kps[:, :2]
    extent = float(max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1.0))
    palm2 = float(np.linalg.norm(pts[9] - pts[0]))
    fg = np.zeros((H, W), np.uint8)
    th = max(1, int(round(0.035 * extent)))
    for a, b in HAND_BONES:
        cv2.line(fg, tuple(np.round(pts[a]).astype(int)), tuple(np.round(pts[b]).astype(int)), 1, th)
    cv2.fillConvexPoly(fg, cv2.convexHull(np.round(pts[list(_PALM)]).astype(np.int32)), 1)
    hull = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.round(pts).astype(np.int32)), 1)
    d = max(1, int(round(0.2 * extent)))
    near = cv2.dilate(hull, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1))) > 0
    axis = (pts[9] - pts[0]) / max(palm2, 1e-6)
    if world is not None and len(world) == 21:
        a3 = world[9] - world[0]
        cut3 = world[0] - a3 * forearm
        # 2D similarity world xy -> image (Umeyama)
        src, dst = world[:, :2].astype(np.float64), pts.astype(np.float64)
        ms, md = src.mean(0), dst.mean(0)
        cov = (dst - md).T @ (src - ms) / len(src)
        U, S, Vt = np.linalg.svd(cov)
        D = np.diag([1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        scale = float(np.trace(np.diag(S) @ D) / max(((src - ms) ** 2).sum() / len(src), 1e-12))
        cut = scale * R @ (cut3[:2] - ms) + md
    else:
        cut = pts[0] - axis * forearm * palm2
    yy, xx = np.mgrid[0:H, 0:W]
    keep = ((xx + 0.5 - cut[0]) * axis[0] + (yy + 0.5 - cut[1]) * axis[1]) >= 0
    fg = (fg > 0) & keep
    return fg, (~near) | (~keep), keep & near


def _analyse_hand(det: dict, W: int, H: int, cfg: PreprocessConfig, file: str, forearm: float):
    lms = det.get("hand_landmarks", np.zeros((0, 21, 3)))
    if len(lms) == 0:
        raise PhotoError(file, "no hand found (MediaPipe Hands detected none); use a photo where one hand is clearly visible")
    scores = det.get("hand_scores", np.ones(len(lms)))
    if len(lms) > 1:
        raise PhotoError(file, f"several hands found ({len(lms)}); crop the photo to the one hand to reconstruct")
    lm = lms[0]
    pts = np.stack([lm[:, 0] * W, lm[:, 1] * H], -1)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= W) & (pts[:, 1] >= 0) & (pts[:, 1] <= H)
    conf = float(scores[0])
    kps = np.concatenate([pts, np.full((21, 1), conf)], -1)
    box = (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))
    extent = max(box[2] - box[0], box[3] - box[1])
    if extent < cfg.min_subject_px:
        raise PhotoError(file, f"subject too small: the hand spans {extent:.0f} px, at least {cfg.min_subject_px} px "
                               "are needed (min_subject_px); use a closer or higher-resolution photo")
    # a keypoint outside the photo, or (but the wrist, which an arm may carry out of the frame) within
    # 0.5 % of its edge, where MediaPipe puts the points it extrapolates
    m = 0.005 * max(W, H)
    edge = (pts[:, 0] < m) | (pts[:, 0] > W - m) | (pts[:, 1] < m) | (pts[:, 1] > H - m)
    edge[0] = False
    inside = inside & ~edge
    if not inside.all():
        names = [HAND_LANDMARKS[i] for i in np.nonzero(~inside)[0]]
        raise PhotoError(file, f"subject cut off: {len(names)} hand keypoint(s) outside or at the edge of the photo ({', '.join(names[:4])}"
                               f"{', ...' if len(names) > 4 else ''}); use a photo that shows the whole hand")
    world = det.get("hand_world")
    world = world[0] if world is not None and len(world) else None
    fg, bg, keep = _hand_seeds(kps, W, H, forearm, world)
    soft = _resize_float(det["selfie_mask"], W, H) * keep
    soft = np.maximum(soft, fg.astype(np.float32))
    binary = _components(soft > 0.5)
    box = _box_of(binary, pts)
    # MediaPipe's label assumes a mirrored selfie: "Left" (0) is a right hand in an ordinary photo
    handed = det.get("handedness", np.zeros(1))
    left_hand = bool(handed[0] > 0.5)
    return soft, binary, box, kps, world, len(lms), (fg, bg), left_hand


def _resize_float(a: np.ndarray, W: int, H: int) -> np.ndarray:
    import cv2

    a = a.astype(np.float32)
    if a.shape[:2] == (H, W):
        return a
    return cv2.resize(a, (W, H), interpolation=cv2.INTER_LINEAR)


def _crop(img: np.ndarray, x0: int, y0: int, side: int, res: int, pad_value, interp_down: int, interp_up: int) -> np.ndarray:
    """The square ``[x0, x0+side) × [y0, y0+side)`` of ``img`` (padded with ``pad_value``), resized to ``res``."""
    import cv2

    h, w = img.shape[:2]
    shape = (side, side) + img.shape[2:]
    out = np.empty(shape, img.dtype)
    out[...] = pad_value
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = img[sy0:sy1, sx0:sx1]
    interp = interp_down if side > res else interp_up
    return cv2.resize(out, (res, res), interpolation=interp) if side != res else out


def _hand_forearm_fraction() -> float:
    """How far the hand model's mesh reaches past MediaPipe's wrist point, as a fraction of the wrist ->
    middle knuckle distance (default shape, the keypoint map of :mod:`havefun.data.photos.keypoints`): the
    forearm in a photo is cut there, where the model's mesh ends."""
    m = load_model("hand")
    km = keypoint_map(m, "mediapipe-hand-21")
    with torch.no_grad():
        v, j = m.rest_vertices(), m.rest_joints()
        kp = km(v, j)[0]
    w, mid = kp[HAND_LANDMARKS.index("wrist")], kp[HAND_LANDMARKS.index("middle_mcp")]
    axis = (mid - w) / (mid - w).norm()
    reach = float(-((v[0] - w) @ axis).min())
    return reach / float((mid - w).norm())


# ----------------------------------------------------------------------------------------- album
def preprocess_album(folder: str | os.PathLike, out_dir: str | os.PathLike, cfg: Optional[PreprocessConfig] = None,
                     progress: bool = True) -> list[PhotoResult]:
    """Preprocess every photo of ``folder`` into ``out_dir`` (see the module docstring).

    Every photo gets a :class:`PhotoResult`; a bad one carries its error and the others go on. The
    results are written to ``out_dir/preprocess.json`` (good and failed alike) before the check on
    ``cfg.min_images``, unless the album fails that check and ``out_dir`` already holds a good
    preprocessed album: that one is kept (a failed run never replaces a good result).

    Raises:
        AlbumError: the folder is missing or empty, or fewer than ``cfg.min_images`` photos are usable
            (the message lists every failed photo and why).
    """
    import cv2

    cfg = cfg or PreprocessConfig()
    t0 = time.time()
    files = list_photos(folder)
    results: list[PhotoResult] = []
    photos: list[Optional[np.ndarray]] = []
    small: list[np.ndarray] = []
    for f in files:
        res = PhotoResult(file=f.name, name=_stem(f, files))
        try:
            rgb, focal, src = read_photo(f)
            res.height, res.width = rgb.shape[:2]
            if cfg.fov_deg is not None:
                res.focal_px = 0.5 * res.height / math.tan(math.radians(cfg.fov_deg) / 2)
                res.focal_source = f"config fov_deg={cfg.fov_deg:g} (vertical)"
            elif focal:
                res.focal_px, res.focal_source = float(focal), src
            else:
                res.focal_px = cfg.default_focal_35mm / _DIAG_35MM * math.hypot(res.width, res.height)
                res.focal_source = f"default 35 mm-equivalent focal {cfg.default_focal_35mm:g} mm (no EXIF focal length)"
            s = min(1.0, cfg.max_detect_side / max(rgb.shape[:2]))
            small.append(cv2.resize(rgb, (max(1, round(rgb.shape[1] * s)), max(1, round(rgb.shape[0] * s))),
                                    interpolation=cv2.INTER_AREA) if s < 1 else rgb)
            photos.append(rgb)
        except PhotoError as e:
            res.error = e.reason
            photos.append(None)
        results.append(res)
    good = [i for i, p in enumerate(photos) if p is not None]
    pads = [int(round(_HAND_DETECT_PAD * max(im.shape[:2]))) if cfg.kind == "hand" else 0 for im in small]
    padded = [cv2.copyMakeBorder(im, k, k, k, k, cv2.BORDER_REPLICATE) if k else im for im, k in zip(small, pads)]
    dets = run_mediapipe(cfg.kind, padded, min_detection_confidence=cfg.min_detection_confidence) if good else []
    dets = [_unpad(d, k, im.shape[1], im.shape[0]) for d, k, im in zip(dets, pads, small)]
    det_of = dict(zip(good, dets))
    forearm = _hand_forearm_fraction() if cfg.kind == "hand" else 0.0

    dst = Path(out_dir)
    with atomic_dir(dst) as tmp:
        for i, res in enumerate(results):
            if res.error is not None:
                continue
            rgb, det = photos[i], det_of[i]
            try:
                if isinstance(det, Exception):
                    raise PhotoError(res.file, f"MediaPipe failed on this photo: {det}")
                _process_one(res, rgb, det, cfg, forearm, tmp / "images" / res.name)
            except PhotoError as e:
                res.error = e.reason
            if progress:
                print(f"[preprocess] {res.file}: {'ok' if res.ok else 'FAILED: ' + res.error}", file=sys.stderr)
        for res in results:
            if progress and res.error and photos[results.index(res)] is None:
                print(f"[preprocess] {res.file}: FAILED: {res.error}", file=sys.stderr)
        n_ok = sum(r.ok for r in results)
        summary = {
            "kind": cfg.kind, "folder": str(Path(folder).resolve()), "config": asdict(cfg),
            "mediapipe": _mediapipe_version(), "seconds": round(time.time() - t0, 2),
            "ok": [r.name for r in results if r.ok],
            "failed": {r.file: r.error for r in results if not r.ok},
            "images": [asdict(r) for r in results],
        }
        if n_ok < cfg.min_images and _holds_good_album(dst):  # a failed run never replaces a good result
            raise AlbumError(_too_few(folder, results, n_ok, cfg) + f"\n  (the earlier preprocessed album in {dst} is kept)")
        (tmp / "preprocess.json").write_text(json.dumps(summary, indent=1) + "\n")
    if n_ok < cfg.min_images:
        raise AlbumError(_too_few(folder, results, n_ok, cfg))
    return results


def _too_few(folder, results, n_ok: int, cfg) -> str:
    lines = "\n".join(f"  {r.file}: {r.error}" for r in results if not r.ok)
    return f"{folder}: only {n_ok} of {len(results)} photos are usable, at least {cfg.min_images} needed:\n{lines}"


def _holds_good_album(dst: Path) -> bool:
    """Whether ``dst`` holds a preprocessed album with enough usable photos (its own min_images)."""
    try:
        meta = json.loads((dst / "preprocess.json").read_text())
        return len(meta.get("ok") or []) >= int((meta.get("config") or {}).get("min_images", 1))
    except (OSError, ValueError, TypeError, AttributeError):
        return False


def _unpad(det, k: int, w: int, h: int):
    """Detections on an image padded by ``k`` pixels on each side, back in the unpadded image's frame."""
    if k == 0 or isinstance(det, Exception):
        return det
    out = dict(det)
    W, H = w + 2 * k, h + 2 * k
    for key in ("hand_landmarks", "pose_landmarks"):
        if key in out and len(out[key]):
            a = out[key].copy()
            a[..., 0] = (a[..., 0] * W - k) / w
            a[..., 1] = (a[..., 1] * H - k) / h
            out[key] = a
    for key in ("selfie_mask", "pose_mask"):
        if key in out:
            out[key] = out[key][k:k + h, k:k + w]
    return out


def _mediapipe_version() -> str:
    from havefun.data.photos.mediapipe_env import MEDIAPIPE_VERSION  # at call time: see run_mediapipe()

    return MEDIAPIPE_VERSION


def _stem(f: Path, files: Sequence[Path]) -> str:
    """A folder name for the photo: its stem (made safe), with the extension when two photos share a stem."""
    import re

    stem = re.sub(r"[^A-Za-z0-9._-]", "_", f.stem) or "photo"
    if sum(1 for g in files if g.stem == f.stem) > 1:
        stem += "_" + f.suffix.lower().lstrip(".")
    return stem


def _process_one(res: PhotoResult, rgb: np.ndarray, det: dict, cfg: PreprocessConfig, forearm: float, out: Path) -> None:
    import cv2

    H, W = rgb.shape[:2]
    if cfg.kind == "body":
        soft, binary, box, kps, world, people, seeds, left = _analyse_body(det, W, H, cfg, res.file)
        layout = "mediapipe-pose-33"
    else:
        soft, binary, box, kps, world, people, seeds, left = _analyse_hand(det, W, H, cfg, res.file, forearm)
        layout = "mediapipe-hand-21"
    res.people = int(people)
    res.subject_px = float(max(box[2] - box[0], box[3] - box[1]))
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = int(math.ceil(res.subject_px * (1 + 2 * cfg.margin)))
    x0, y0 = int(round(cx - side / 2)), int(round(cy - side / 2))
    R = cfg.resolution
    crop_rgb = _crop(rgb, x0, y0, side, R, 255, cv2.INTER_AREA, cv2.INTER_CUBIC)
    crop_soft = _crop(soft, x0, y0, side, R, 0.0, cv2.INTER_AREA, cv2.INTER_LINEAR)
    fg = bg = None
    if seeds is not None:
        fg = _crop(seeds[0].astype(np.uint8), x0, y0, side, R, 0, cv2.INTER_NEAREST, cv2.INTER_NEAREST) > 0
        bg = _crop(seeds[1].astype(np.uint8), x0, y0, side, R, 1, cv2.INTER_NEAREST, cv2.INTER_NEAREST) > 0
    mask = refine_mask(crop_rgb, crop_soft, cfg.refine, sure_fg=fg, sure_bg=bg)
    if cfg.kind == "hand" and seeds is not None:
        keep = ~bg
        mask = mask * keep
    if mask.max() <= 0.5:
        raise PhotoError(res.file, f"no {'person' if cfg.kind == 'body' else 'hand'} found (the mask is empty after refinement)")
    scale = R / side
    K = np.array([[res.focal_px * scale, 0.0, (W / 2 - x0) * scale], [0.0, res.focal_px * scale, (H / 2 - y0) * scale], [0, 0, 1.0]])
    kp = kps.copy()
    kp[:, 0] = (kp[:, 0] - x0) * scale
    kp[:, 1] = (kp[:, 1] - y0) * scale
    if cfg.kind == "hand" and left and cfg.mirror_left_hands:
        crop_rgb, mask, crop_soft = crop_rgb[:, ::-1], mask[:, ::-1], crop_soft[:, ::-1]
        K[0, 2] = R - K[0, 2]
        kp[:, 0] = R - kp[:, 0]
        if world is not None:
            world = world * np.array([-1.0, 1.0, 1.0])
        res.mirrored = True
    composite = crop_rgb.astype(np.float32) * mask[..., None] + 255.0 * (1.0 - mask[..., None])
    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "rgb.png"), np.clip(np.round(composite), 0, 255).astype(np.uint8)[..., ::-1])
    cv2.imwrite(str(out / "mask.png"), np.clip(np.round(mask * 255), 0, 255).astype(np.uint8))
    cv2.imwrite(str(out / "photo.png"), np.ascontiguousarray(crop_rgb[..., ::-1]))
    res.crop = [x0, y0, side]
    res.K = K.round(6).tolist()
    res.keypoints = np.round(kp, 4).tolist()
    res.keypoint_layout = layout
    res.world_landmarks = np.round(world, 5).tolist() if world is not None else []


def load_preprocessed(out_dir: str | os.PathLike) -> dict:
    """Read ``preprocess.json`` of a preprocessed album; each good image gets ``rgb``, ``mask`` (float32
    in [0, 1], ``[R, R, 3]`` / ``[R, R]``) and its folder.

    Raises:
        AlbumError: no ``preprocess.json``, or no usable image in it.
    """
    import cv2

    out_dir = Path(out_dir)
    p = out_dir / "preprocess.json"
    if not p.is_file():
        raise AlbumError(f"{out_dir} is not a preprocessed album (no preprocess.json); run the preprocess stage first")
    meta = json.loads(p.read_text())
    images = []
    for r in meta["images"]:
        if r["error"] is not None:
            continue
        d = out_dir / "images" / r["name"]
        rgb = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(d / "mask.png"), cv2.IMREAD_GRAYSCALE)
        if rgb is None or mask is None:
            raise AlbumError(f"{d}: rgb.png or mask.png is missing or unreadable")
        images.append({**r, "dir": str(d), "rgb": rgb[..., ::-1].astype(np.float32) / 255.0, "mask": mask.astype(np.float32) / 255.0})
    if not images:
        raise AlbumError(f"{out_dir}: no usable image (failed: {meta.get('failed')})")
    meta["images"] = images
    return meta
