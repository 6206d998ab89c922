"""Real-photo preprocessing: MediaPipe masks and keypoints on the project's renders and on a real photo
(scikit-image's astronaut), crops kept in the intrinsics, EXIF handling, and every bad-input message."""

import json
import math

import cv2
import numpy as np
import PIL.Image
import pytest
import torch

from havefun.data import load_subject
from havefun.data.photos import (
    AlbumError,
    PhotoError,
    PreprocessConfig,
    focal_from_exif,
    list_photos,
    load_preprocessed,
    preprocess_album,
    read_photo,
)
from havefun.data.photos.preprocess import _crop
from havefun.render import Cameras


def _rgb(subject, i):
    return np.asarray(PIL.Image.open(subject / "train" / f"{i:04d}" / "rgb.png").convert("RGB"))


def _album(subject, dst, n=3):
    dst.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        PIL.Image.fromarray(_rgb(subject, i)).save(dst / f"{i:04d}.png")
    return dst


def _truth_mask_in_crop(frame, crop, res):
    x0, y0, side = crop
    return _crop(frame.mask[..., 0], x0, y0, side, res, 0.0, cv2.INTER_AREA, cv2.INTER_LINEAR) > 0.5


def _iou(a, b):
    return float((a & b).sum() / (a | b).sum())


def test_body_renders_masks_keypoints_crops(mediapipe_python, rendered_body, tmp_path):
    subject, bcfg = rendered_body
    res = preprocess_album(_album(subject, tmp_path / "photos"), tmp_path / "pre",
                           PreprocessConfig(kind="body", resolution=256, fov_deg=bcfg.fov_y_deg), progress=False)
    assert [r.error for r in res] == [None, None, None]
    truth = load_subject(subject, splits=("train",))
    pre = load_preprocessed(tmp_path / "pre")
    assert json.loads((tmp_path / "pre" / "preprocess.json").read_text())["ok"] == ["0000", "0001", "0002"]
    for r, im in zip(res, pre["images"]):
        f = truth.train[int(r.name)]
        # the crop is kept in the intrinsics: K equals the true camera cropped the same way
        want = Cameras(K=torch.tensor(f.K), w2c=torch.tensor(f.w2c), width=f.width, height=f.height).crop(
            r.crop[0], r.crop[1], r.crop[2], r.crop[2], 256, 256)
        np.testing.assert_allclose(np.array(r.K), want.K[0].numpy(), rtol=1e-4, atol=1e-3)
        mask = im["mask"] > 0.5
        assert _iou(mask, _truth_mask_in_crop(f, r.crop, 256)) > 0.95
        assert np.all(im["rgb"][~(im["mask"] > 0.02)] > 0.99)  # composited on white
        kp = np.array(r.keypoints)
        assert kp.shape == (33, 3) and r.keypoint_layout == "mediapipe-pose-33"
        # the visible keypoints lie on the person
        vis = kp[:, 2] > 0.8
        u = np.clip(kp[vis, 0].astype(int), 0, 255)
        v = np.clip(kp[vis, 1].astype(int), 0, 255)
        near = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        assert near[v, u].mean() > 0.9
        assert r.people == 1 and len(r.world_landmarks) == 33
        assert r.focal_source.startswith("config fov_deg")


def test_hand_renders_and_left_hand_mirroring(mediapipe_python, rendered_hand, tmp_path):
    subject, bcfg = rendered_hand
    photos = _album(subject, tmp_path / "photos", n=2)
    PIL.Image.fromarray(_rgb(subject, 0)[:, ::-1]).save(photos / "0000_left.png")  # a left hand
    res = preprocess_album(photos, tmp_path / "pre", PreprocessConfig(kind="hand", resolution=256, fov_deg=bcfg.fov_y_deg),
                           progress=False)
    by = {r.name: r for r in res}
    assert all(r.ok for r in res), [r.error for r in res]
    assert not by["0000"].mirrored and not by["0001"].mirrored and by["0000_left"].mirrored
    truth = load_subject(subject, splits=("train",))
    for name in ("0000", "0001"):
        r = by[name]
        m = cv2.imread(str(tmp_path / "pre" / "images" / name / "mask.png"), 0) > 127
        assert _iou(m, _truth_mask_in_crop(truth.train[int(name)], r.crop, 256)) > 0.85
        assert np.array(r.keypoints).shape == (21, 3) and r.keypoint_layout == "mediapipe-hand-21"
    # the mirrored left hand is the right hand again: its keypoints land where the original's do
    a, b = np.array(by["0000"].keypoints)[:, :2], np.array(by["0000_left"].keypoints)[:, :2]
    assert np.linalg.norm(a - b, axis=1).mean() < 0.05 * 256


def test_astronaut_real_photo(mediapipe_python, tmp_path):
    from skimage import data

    photos = tmp_path / "photos"
    photos.mkdir()
    PIL.Image.fromarray(data.astronaut()).save(photos / "astronaut.png")
    # the whole body is not in the photo: the default refuses it, naming the file and the edge
    with pytest.raises(AlbumError, match=r"astronaut.png: subject cut off: the person touches the bottom edge"):
        preprocess_album(photos, tmp_path / "pre", PreprocessConfig(kind="body", resolution=256), progress=False)
    res = preprocess_album(photos, tmp_path / "pre", PreprocessConfig(kind="body", resolution=256, require_full_body=False),
                           progress=False)
    r = res[0]
    assert r.ok and r.people == 1
    assert r.focal_source.startswith("default 35 mm-equivalent")
    kp = np.array(r.keypoints)
    names = ("nose", "left_shoulder", "right_shoulder")
    from havefun.data.photos import POSE_LANDMARKS

    idx = [POSE_LANDMARKS.index(n) for n in names]
    assert np.all(kp[idx, 2] > 0.9)
    # her right shoulder (image left) is left of her left shoulder; the nose above both
    assert kp[idx[2], 0] < kp[idx[1], 0] and kp[idx[0], 1] < kp[idx[1], 1]
    mask = cv2.imread(str(tmp_path / "pre" / "images" / "astronaut" / "mask.png"), 0) > 127
    u, v = kp[idx, 0].astype(int), kp[idx, 1].astype(int)
    assert mask[v, u].all()  # the face and shoulders are inside the person mask
    assert 0.2 < mask.mean() < 0.8


def _bad_album(kind, subject, d):
    from skimage import data

    d.mkdir()
    good = _rgb(subject, 0)
    PIL.Image.fromarray(good).save(d / "good.png")
    (d / "broken.jpg").write_bytes(b"not a jpeg at all")
    raw = (d / "good.png").read_bytes()
    (d / "truncated.png").write_bytes(raw[: len(raw) // 2])
    (d / "empty.png").write_bytes(b"")
    PIL.Image.fromarray(data.coffee()).save(d / "nobody.png")
    small = np.full((480, 480, 3), 255, np.uint8)
    small[160:310, 160:310] = cv2.resize(good, (150, 150), interpolation=cv2.INTER_AREA)
    PIL.Image.fromarray(small).save(d / "small.png")
    if kind == "body":
        two = np.full((512, 768, 3), 200, np.uint8)
        a = cv2.resize(data.astronaut(), (256, 256), interpolation=cv2.INTER_AREA)
        two[128:384, :256] = a
        two[128:384, -256:] = a
        PIL.Image.fromarray(two).save(d / "two.png")
        PIL.Image.fromarray(data.astronaut()).save(d / "cut.png")
    else:
        PIL.Image.fromarray(np.concatenate([good, good[:, ::-1]], 1)).save(d / "two.png")
        PIL.Image.fromarray(np.ascontiguousarray(good[150:])).save(d / "cut.png")
    return d


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_every_bad_photo_gets_its_message_and_the_others_go_on(mediapipe_python, rendered_body, rendered_hand, kind, tmp_path):
    subject = (rendered_body if kind == "body" else rendered_hand)[0]
    d = _bad_album(kind, subject, tmp_path / "photos")
    cfg = PreprocessConfig(kind=kind, resolution=128, min_subject_px=200 if kind == "body" else 120)
    res = preprocess_album(d, tmp_path / "pre", cfg, progress=False)
    err = {r.file: r.error for r in res}
    who = "person" if kind == "body" else "hand"
    assert err["good.png"] is None
    assert err["broken.jpg"].startswith("unreadable photo")
    assert err["truncated.png"].startswith("unreadable photo") and "truncated" in err["truncated.png"]
    assert err["empty.png"].startswith("unreadable photo")
    assert err["nobody.png"].startswith(f"no {who} found")
    assert err["two.png"].startswith("several people found (2" if kind == "body" else "several hands found (2)")
    assert err["small.png"].startswith("subject too small: the " + who)
    assert err["cut.png"].startswith("subject cut off")
    summary = json.loads((tmp_path / "pre" / "preprocess.json").read_text())
    assert summary["ok"] == ["good"] and set(summary["failed"]) == set(err) - {"good.png"}
    assert (tmp_path / "pre" / "images" / "good" / "rgb.png").is_file()
    assert not (tmp_path / "pre" / "images" / "two").exists()


def test_album_level_errors(tmp_path):
    with pytest.raises(AlbumError, match="does not exist"):
        list_photos(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(AlbumError, match=r"holds no \.jpg/\.jpeg/\.png photo \(found: notes.txt\)"):
        list_photos(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.jpg").write_bytes(b"junk")
    with pytest.raises(AlbumError, match=r"only 0 of 1 photos are usable.*\n  a.jpg: unreadable photo"):
        preprocess_album(bad, tmp_path / "pre", PreprocessConfig(kind="body"), progress=False)
    # the report is written all the same
    assert json.loads((tmp_path / "pre" / "preprocess.json").read_text())["failed"]["a.jpg"].startswith("unreadable")
    with pytest.raises(ValueError, match="kind must be 'body' or 'hand', got 'person'"):
        PreprocessConfig(kind="person")
    with pytest.raises(ValueError, match="refine must be grabcut, guided or none"):
        PreprocessConfig(refine="magic")
    with pytest.raises(AlbumError, match="no preprocess.json"):
        load_preprocessed(tmp_path)


def test_exif_orientation_and_focal(tmp_path):
    img = np.zeros((60, 100, 3), np.uint8)
    img[:20, :30] = (255, 0, 0)  # a red block at the top left of the upright image
    # stored rotated, with Orientation 6 ("rotate 90° clockwise to view") and a 35 mm-equivalent focal
    stored = PIL.Image.fromarray(np.ascontiguousarray(np.rot90(img, 1)))  # 90° counter-clockwise
    exif = PIL.Image.Exif()
    exif[0x0112] = 6
    exif.get_ifd(0x8769)[41989] = 26
    stored.save(tmp_path / "p.jpg", quality=98, exif=exif.tobytes())
    rgb, f, src = read_photo(tmp_path / "p.jpg")
    assert rgb.shape == (60, 100, 3)
    assert rgb[5, 5, 0] > 200 and rgb[5, 5, 2] < 60 and rgb[50, 90].max() < 60
    assert src == "exif FocalLengthIn35mmFilm=26 mm"
    assert f == pytest.approx(26 / math.hypot(36, 24) * math.hypot(100, 60))
    # FocalLength x FocalPlaneXResolution (pixels per inch), rescaled from the EXIF image width
    e = PIL.Image.Exif()
    ifd = e.get_ifd(0x8769)
    ifd[37386], ifd[41486], ifd[41488], ifd[40962] = 4.0, 5000.0, 2, 200
    f2, src2 = focal_from_exif(e, 100, 60)
    assert f2 == pytest.approx(4.0 * 5000.0 / 25.4 * 100 / 200) and "FocalPlaneXResolution" in src2
    assert focal_from_exif(PIL.Image.Exif(), 100, 60) == (None, "")
    PIL.Image.fromarray(img).save(tmp_path / "q.png")
    assert read_photo(tmp_path / "q.png")[1] is None
    with pytest.raises(PhotoError, match=r"^x.png: unreadable photo"):
        (tmp_path / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n")
        read_photo(tmp_path / "x.png")
