"""The subject dataset format: writer -> loader round trip, every validation rule, batching, atomicity, CLI."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from havefun.data import (
    DatasetError,
    Frame,
    SubjectMeta,
    View,
    decode_normal,
    encode_normal,
    frames_to_batch,
    load_frame,
    load_subject,
    write_frame,
    write_subject,
)
from havefun.data.format import writer
from havefun.data.format.validate import main as validate_main

J, S, KX, H, W = 4, 3, 2, 16, 16
REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------------------- fixtures
def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _normals(rng, h, w) -> np.ndarray:
    n = rng.normal(size=(h, w, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[:3] = 0.0  # a background band
    return n


def make_frame(rng, h=H, w=W, *, normal=True, depth=True, depth_kind="metric", j=J, k=KX) -> Frame:
    w2c = np.eye(4)
    w2c[:3, :3] = _rotation(rng)
    w2c[:3, 3] = [0.1, -0.2, 3.0]
    return Frame(
        K=[[1.2 * w, 0.0, w / 2], [0.0, 1.2 * w, h / 2], [0.0, 0.0, 1.0]],
        w2c=w2c,
        pose=rng.normal(size=(j, 3)) * 0.4,
        transl=rng.normal(size=3) * 0.1,
        expression=rng.uniform(size=k),
        rgb=rng.uniform(size=(h, w, 3)),
        mask=rng.uniform(size=(h, w, 1)),
        normal=_normals(rng, h, w) if normal else None,
        depth=rng.uniform(1.0, 4.0, size=(h, w, 1)) if depth else None,
        depth_kind=depth_kind if depth else None,
        view=View(polar=90.0, azimuth=float(rng.uniform(-180, 180)), radius=3.2),
    )


def make_meta(rng, **kw) -> SubjectMeta:
    args = dict(kind="body", model="anny-body", num_joints=J, num_shape=S, num_expr=KX, shape=rng.uniform(size=S),
                source="test", seed=7, notes="synthetic", noise={"pose_deg": 5.0, "normal_deg": 10.0})
    args.update(kw)
    return SubjectMeta(**args)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A valid subject on disk (3 train frames with normal+depth, 2 eval frames without) and its frames."""
    rng = np.random.default_rng(0)
    meta = make_meta(rng)
    train = [make_frame(rng) for _ in range(3)]
    evals = [make_frame(rng, normal=False, depth=False) for _ in range(2)]
    root = tmp_path_factory.mktemp("clean") / "subj"
    write_subject(root, meta, train, evals)
    return root, meta, train, evals


@pytest.fixture
def subj(clean, tmp_path) -> Path:
    """A fresh copy of the clean subject to corrupt."""
    dst = tmp_path / "subj"
    shutil.copytree(clean[0], dst)
    return dst


def edit_json(path: Path, fn) -> None:
    obj = json.loads(path.read_text())
    fn(obj)
    path.write_text(json.dumps(obj))  # json.dumps writes NaN / Infinity tokens as Python's json reads them


def put(obj, key, value):
    obj[key] = value


def png(path: Path, arr: np.ndarray) -> None:
    a = arr[..., ::-1] if arr.ndim == 3 and arr.shape[2] == 3 else arr
    if arr.ndim == 3 and arr.shape[2] == 4:
        a = arr[..., [2, 1, 0, 3]]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a))
    assert ok
    path.write_bytes(buf.tobytes())


def u8(*shape) -> np.ndarray:
    return np.random.default_rng(1).integers(0, 256, size=shape, dtype=np.uint8)


# ----------------------------------------------------------------------------------------- round trip
def test_round_trip_is_exact_within_quantisation(clean):
    root, meta, train, evals = clean
    s = load_subject(root)
    assert s.name == "subj" and s.meta.kind == "body" and s.meta.model == "anny-body"
    assert (s.meta.num_joints, s.meta.num_shape, s.meta.num_expr) == (J, S, KX)
    np.testing.assert_array_equal(s.meta.shape, meta.shape)
    assert s.meta.seed == 7 and s.meta.noise == {"pose_deg": 5.0, "normal_deg": 10.0} and s.meta.source == "test"
    assert [len(s.train), len(s.eval)] == [3, 2] and s.num_available == {"train": 3, "eval": 2}
    for split, ref in (("train", train), ("eval", evals)):
        for i, (a, b) in enumerate(zip(s.splits[split], ref)):
            assert a.name == f"{split}/{i:04d}"
            assert (a.width, a.height) == (W, H)
            for f in ("K", "w2c", "pose", "transl", "expression"):
                got, want = getattr(a, f), getattr(b, f)
                assert got.dtype == np.float32
                np.testing.assert_array_equal(got, want, err_msg=f)  # JSON keeps float32 exactly
            assert a.rgb.shape == (H, W, 3) and a.rgb.dtype == np.float32
            np.testing.assert_allclose(a.rgb, b.rgb, atol=0.5 / 255 + 1e-6)
            assert a.mask.shape == (H, W, 1)
            np.testing.assert_allclose(a.mask, b.mask, atol=0.5 / 255 + 1e-6)
            assert (a.view.polar, a.view.radius) == (90.0, 3.2)
            assert a.view.azimuth == pytest.approx(b.view.azimuth, rel=1e-6)
            if b.normal is None:
                assert a.normal is None and a.depth is None and a.depth_kind is None
            else:
                assert a.normal.shape == (H, W, 3)
                np.testing.assert_allclose(a.normal, b.normal, atol=1e-4)
                np.testing.assert_array_equal(a.normal[:3], 0.0)
                np.testing.assert_array_equal(a.depth, b.depth.astype(np.float32))
                assert a.depth_kind == "metric"
                assert a.files == {"rgb": "rgb.png", "mask": "mask.png", "normal": "normal.png", "depth": "depth.npy"}


def test_frame_json_is_human_readable(clean):
    text = (clean[0] / "train" / "0000" / "frame.json").read_text()
    obj = json.loads(text)
    assert list(obj)[:7] == ["width", "height", "K", "w2c", "pose", "transl", "expression"]
    assert obj["image"] == "rgb.png" and obj["depth_kind"] == "metric" and obj["normal_space"] == "world"
    assert '"radius": 3.2' in text  # float32 values are written in their shortest form
    assert len(text.splitlines()) < 40  # matrix rows on one line each


def test_normal_codec_round_trip():
    rng = np.random.default_rng(3)
    n = _normals(rng, 8, 8)
    enc = encode_normal(n)
    assert enc.dtype == np.uint16 and (enc[:3] == 0).all() and (enc[3:].max(axis=-1) > 0).all()
    np.testing.assert_allclose(decode_normal(enc), n, atol=2e-5)
    np.testing.assert_allclose(decode_normal(np.round((n[3:] + 1) / 2 * 255).astype(np.uint8)), n[3:], atol=1.01 / 255)


def test_hand_subject_without_expression_and_16bit_rgb(tmp_path):
    rng = np.random.default_rng(4)
    meta = make_meta(rng, kind="hand", model="anny-hand", num_joints=21, num_expr=0)
    root = write_subject(tmp_path / "hand", meta, [make_frame(rng, j=21, k=0, normal=False, depth=False)])
    edit_json(root / "train/0000/frame.json", lambda o: o.pop("expression"))
    rgb16 = np.random.default_rng(5).integers(0, 65536, size=(H, W, 3), dtype=np.uint16)
    png(root / "train/0000/rgb.png", rgb16)
    s = load_subject(root)
    assert s.meta.kind == "hand" and s.train[0].expression.shape == (0,) and s.eval == []
    np.testing.assert_allclose(s.train[0].rgb, rgb16 / 65535.0, atol=1e-6)


def test_jpeg_image_is_accepted(subj):
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[:] = [200, 100, 30]  # flat colour: JPEG keeps it, and a channel swap would show
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
    (subj / "train/0000/rgb.jpg").write_bytes(buf.tobytes())
    (subj / "train/0000/rgb.png").unlink()
    _set("train/0000/frame.json", "image", "rgb.jpg")(subj)
    fr = load_subject(subj).train[0]
    assert fr.files["rgb"] == "rgb.jpg" and np.abs(fr.rgb * 255 - rgb).max() < 3.0
    assert load_subject(subj, load_images=False).train[0].width == W


def test_camera_space_normals_are_rotated_to_world(subj):
    fr = load_subject(subj).train[0]
    R = fr.w2c[:3, :3].astype(np.float64)
    n_cam = fr.normal.astype(np.float64) @ R.T  # n_cam = R n_world
    png(subj / "train/0000/normal.png", encode_normal(n_cam))
    edit_json(subj / "train/0000/frame.json", lambda o: put(o, "normal_space", "camera"))
    np.testing.assert_allclose(load_subject(subj).train[0].normal, fr.normal, atol=1e-4)


def test_depth_png_with_scale(subj):
    mm = np.random.default_rng(6).integers(500, 4000, size=(H, W), dtype=np.uint16)
    png(subj / "train/0000/depth.png", mm)
    edit_json(subj / "train/0000/frame.json", lambda o: o.update(depth="depth.png", depth_scale=0.001))
    np.testing.assert_allclose(load_subject(subj).train[0].depth[..., 0], mm * 0.001, rtol=1e-6)


def test_relative_depth_may_be_negative(subj):
    np.save(subj / "train/0000/depth.npy", np.random.default_rng(7).normal(size=(H, W)).astype(np.float32))
    edit_json(subj / "train/0000/frame.json", lambda o: put(o, "depth_kind", "relative"))
    assert load_subject(subj).train[0].depth_kind == "relative"


# ----------------------------------------------------------------------------------------- every bad input
def _rm(rel):
    return lambda root: (root / rel).unlink()


def _json(rel, fn):
    return lambda root: edit_json(root / rel, fn)


def _set(rel, key, value):
    return _json(rel, lambda o: put(o, key, value))


def _item(rel, key, idx, value):
    def fn(o):
        a = o[key]
        for i in idx[:-1]:
            a = a[i]
        a[idx[-1]] = value

    return _json(rel, fn)


def _bytes(rel, fn):
    return lambda root: (root / rel).write_bytes(fn((root / rel).read_bytes()))


def _png(rel, arr):
    return lambda root: png(root / rel, arr)


def _npy(rel, arr):
    return lambda root: np.save(root / rel, arr)


def _flip_bytes(b: bytes) -> bytes:
    b = bytearray(b)
    b[60] ^= 0xFF
    return bytes(b)


def _rename(a, b):
    return lambda root: os.rename(root / a, root / b)


def _scale_rot(o):
    o["w2c"][0][0] *= 1.1


def _reflect(o):
    o["w2c"][0][:3] = [-x for x in o["w2c"][0][:3]]


F1, F1J = "train/0001", "train/0001/frame.json"
CASES = [
    # missing files
    ("missing subject.json", _rm("subject.json"), r"^  subject\.json: missing file$"),
    ("missing frame.json", _rm(F1J), r"train/0001/frame\.json: missing file"),
    ("missing rgb.png", _rm(f"{F1}/rgb.png"), r"train/0001/rgb\.png: missing file"),
    ("missing mask.png", _rm(f"{F1}/mask.png"), r"train/0001/mask\.png: missing file"),
    ("missing normal.png", _rm(f"{F1}/normal.png"), r"train/0001/normal\.png: missing file"),
    ("missing depth.npy", _rm(f"{F1}/depth.npy"), r"train/0001/depth\.npy: missing file"),
    # unreadable images
    ("truncated rgb", _bytes(f"{F1}/rgb.png", lambda b: b[: len(b) // 2]), r"train/0001/rgb\.png: truncated PNG"),
    ("corrupt rgb", _bytes(f"{F1}/rgb.png", _flip_bytes), r"train/0001/rgb\.png: corrupt PNG \(CRC mismatch"),
    ("not a png", _bytes(f"{F1}/mask.png", lambda b: b"hello"), r"train/0001/mask\.png: not a PNG file"),
    ("empty png", _bytes(f"{F1}/rgb.png", lambda b: b""), r"train/0001/rgb\.png: empty file"),
    ("grayscale rgb", _png(f"{F1}/rgb.png", u8(H, W)), r"train/0001/rgb\.png: rgb\.png is grayscale"),
    ("rgba rgb", _png(f"{F1}/rgb.png", u8(H, W, 4)), r"train/0001/rgb\.png: rgb\.png has an alpha channel \(RGBA\)"),
    ("rgb mask", _png(f"{F1}/mask.png", u8(H, W, 3)), r"train/0001/mask\.png: mask\.png must be single-channel"),
    ("unreadable npy", _bytes(f"{F1}/depth.npy", lambda b: b[:20]), r"train/0001/depth\.npy: unreadable \.npy"),
    ("int npy", _npy(f"{F1}/depth.npy", np.ones((H, W), np.int32)), r"depth\.npy: depth must be a float array"),
    # sizes
    ("mask size", _png(f"{F1}/mask.png", u8(12, W)), r"train/0001/mask\.png: mask\.png is 16x12 \(WxH\) but rgb\.png is 16x16"),
    ("normal size", _png(f"{F1}/normal.png", np.full((H, 12, 3), [32768, 32768, 65535], np.uint16)),
     r"train/0001/normal\.png: normal\.png is 12x16 \(WxH\) but rgb\.png is 16x16"),
    ("depth size", _npy(f"{F1}/depth.npy", np.ones((H + 1, W), np.float32)), r"train/0001/depth\.npy: depth\.npy is 16x17"),
    ("width mismatch", _set(F1J, "width", 20), r"train/0001/frame\.json: width/height 20x16 do not match the 16x16 image rgb\.png"),
    ("height not int", _set(F1J, "height", 16.5), r"train/0001/frame\.json: width and height must be positive integers"),
    # map contents
    ("normal not unit", _png(f"{F1}/normal.png", np.full((H, W, 3), 45000, np.uint16)),
     r"train/0001/normal\.png: normal\.png has 256 foreground pixel\(s\) that are not unit normals"),
    ("depth nan", _npy(f"{F1}/depth.npy", np.full((H, W), np.nan, np.float32)), r"train/0001/depth\.npy: depth\.npy has NaN"),
    ("depth negative", _npy(f"{F1}/depth.npy", -np.ones((H, W), np.float32)), r"depth\.npy: depth\.npy is metric depth and must be >= 0"),
    ("depth_kind missing", _json(F1J, lambda o: o.pop("depth_kind")), r"frame\.json: depth_kind must be one of \['metric', 'relative'\]"),
    ("depth_kind bad", _set(F1J, "depth_kind", "disparity"), r"frame\.json: depth_kind must be one of .* got 'disparity'"),
    ("depth png without scale", lambda r: (_png(f"{F1}/depth.png", np.ones((H, W), np.uint16))(r), _set(F1J, "depth", "depth.png")(r)),
     r"frame\.json: a PNG depth map needs 'depth_scale'"),
    # intrinsics
    ("K not 3x3", _set(F1J, "K", [[10.0, 0.0], [0.0, 10.0]]), r"train/0001/frame\.json: K must be a 3x3 matrix, got shape \[2, 2\]"),
    ("K focal", _item(F1J, "K", (0, 0), -5.0), r"frame\.json: K must have positive focal lengths .* fx=-5"),
    ("K principal point", _item(F1J, "K", (0, 2), 500.0), r"frame\.json: principal point \(500, 8\) is far outside the 16x16 image"),
    ("K bottom row", _item(F1J, "K", (2, 2), 2.0), r"frame\.json: K must be \[\[fx, s, cx\], \[0, fy, cy\], \[0, 0, 1\]\]"),
    ("K nan", _item(F1J, "K", (1, 1), float("nan")), r"frame\.json: K has NaN at 1 entry \(first at index \[1, 1\]\)"),
    # extrinsics
    ("w2c not 4x4", _json(F1J, lambda o: put(o, "w2c", o["w2c"][:3])), r"frame\.json: w2c must be a 4x4 matrix, got shape \[3, 4\]"),
    ("w2c not orthonormal", _json(F1J, _scale_rot), r"frame\.json: w2c rotation is not orthonormal"),
    ("w2c reflection", _json(F1J, _reflect), r"frame\.json: w2c rotation is a reflection \(det = -1"),
    ("w2c last row", _item(F1J, "w2c", (3, 0), 0.5), r"frame\.json: w2c last row must be \[0, 0, 0, 1\]"),
    ("w2c inf", _item(F1J, "w2c", (0, 3), float("inf")), r"frame\.json: w2c has inf"),
    # body-model parameters
    ("pose wrong J", _json(F1J, lambda o: put(o, "pose", o["pose"][:3])),
     r"train/0001/frame\.json: pose must be \[J, 3\] axis-angle with J=4, got shape \[3, 3\]"),
    ("pose nan", _item(F1J, "pose", (2, 1), float("nan")), r"frame\.json: pose has NaN at 1 entry \(first at index \[2, 1\]\)"),
    ("pose out of range", _item(F1J, "pose", (1,), [5.0, 0.0, 0.0]),
     r"frame\.json: pose axis-angle norm out of range at 1 joint\(s\) \(first: joint 1, \|pose\[1\]\| = 5\.000 rad"),
    ("pose strings", _set(F1J, "pose", "zero"), r"frame\.json: pose must be a \(nested\) list of numbers"),
    ("pose ragged", _set(F1J, "pose", [[0.0, 0.0, 0.0], [0.0, 0.0]]), r"frame\.json: pose is a ragged nested list"),
    ("pose null", _item(F1J, "pose", (0, 0), None), r"frame\.json: pose must be a \(nested\) list of numbers"),
    ("transl inf", _item(F1J, "transl", (1,), float("-inf")), r"frame\.json: transl has inf"),
    ("transl millimetres", _set(F1J, "transl", [0.0, 1500.0, 0.0]), r"frame\.json: transl norm 1500 m exceeds 100 m"),
    ("expression length", _set(F1J, "expression", [0.1, 0.2, 0.3]),
     r"frame\.json: expression must be \[K\] with K=num_expr=2, got shape \[3\]"),
    ("expression range", _item(F1J, "expression", (1,), 1.7),
     r"frame\.json: expression coefficients of model 'anny-body' must lie in \[0, 1\], 1 value\(s\) outside \(first: index 1 = 1\.7\)"),
    ("shape length", _json("subject.json", lambda o: put(o, "shape", o["shape"][:2])),
     r"^  subject\.json: shape has 2 values, expected num_shape=3$"),
    ("shape range", _item("subject.json", "shape", (0,), 1.5),
     r"subject\.json: shape parameters of model 'anny-body' must lie in \[0, 1\], 1 value\(s\) outside \(first: index 0 = 1\.5\)"),
    ("shape nan", _item("subject.json", "shape", (2,), float("nan")), r"subject\.json: shape has NaN"),
    ("custom shape range", lambda r: (_set("subject.json", "shape_range", [2.0, 3.0])(r)),
     r"subject\.json: shape parameters \(shape_range\) must lie in \[2, 3\], 3 value\(s\) outside"),
    ("noise nan", _set("subject.json", "noise", {"pose_deg": float("nan")}), r"subject\.json: noise: non-finite number nan at pose_deg"),
    # subject.json
    ("unknown kind", _set("subject.json", "kind", "tail"), r"subject\.json: unknown kind 'tail'; expected one of \['body', 'hand'\]"),
    ("kind vs model", _set("subject.json", "kind", "hand"), r"subject\.json: model 'anny-body' is a body model but kind is 'hand'"),
    ("format newer", _set("subject.json", "format_version", 2),
     r"subject\.json: format_version 2 is newer than this loader supports \(1\)"),
    ("format not int", _set("subject.json", "format_version", "1"), r"subject\.json: format_version must be an integer"),
    ("num_joints zero", _set("subject.json", "num_joints", 0), r"subject\.json: num_joints must be an integer >= 1, got 0"),
    ("model id", _set("subject.json", "model", "Anny Body"), r"subject\.json: model must be a backend id"),
    ("shape_names length", _set("subject.json", "shape_names", ["a"]), r"subject\.json: shape_names has 1 entries, expected num_shape=3"),
    # JSON structure
    ("invalid json", lambda r: (r / F1J).write_text('{"width": 16,'), r"train/0001/frame\.json: invalid JSON: .* at line 1"),
    ("json not object", lambda r: (r / "subject.json").write_text("[1, 2]"), r"subject\.json: must hold a JSON object, got list"),
    ("unknown key", _set(F1J, "expresion", [0.0, 0.0]), r"frame\.json: unknown key\(s\) 'expresion'"),
    ("missing key", _json(F1J, lambda o: o.pop("K")), r"train/0001/frame\.json: missing key 'K'$"),
    ("image path escape", _set(F1J, "image", "../0000/rgb.png"), r"frame\.json: image must be a file name inside the frame folder"),
    ("image extension", _set(F1J, "mask", "mask.jpg"), r"frame\.json: mask file 'mask\.jpg' must end in one of \.png"),
    ("view polar", _set(F1J, "view", {"polar": 200.0, "azimuth": 0.0, "radius": 3.0}), r"frame\.json: view needs polar in \[0, 180\]"),
    ("view keys", _set(F1J, "view", {"polar": 90.0}), r"frame\.json: view must be"),
    ("keypoint confidence", _set(F1J, "keypoints", [[1.0, 2.0, 3.0]]), r"frame\.json: keypoint confidences"),
    # folders
    ("empty split", lambda r: [shutil.rmtree(p) for p in (r / "eval").iterdir()], r"^  eval/: empty split: no frame folders"),
    ("gap in frames", _rename("train/0001", "train/0003"),
     r"train/: frame folders are not contiguous: missing 0001 \(found 0000, 0002, 0003\)"),
    ("bad frame folder", _rename("train/0002", "train/2"), r"train/2: unexpected folder \(frame folders are named 0000, 0001"),
]


@pytest.mark.parametrize("corrupt, pattern", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_each_bad_input_is_reported_with_its_file(subj, corrupt, pattern):
    corrupt(subj)
    with pytest.raises(DatasetError, match=f"(?m){pattern}") as ei:
        load_subject(subj)
    err = ei.value
    assert isinstance(err, ValueError)
    assert str(subj) in str(err).splitlines()[0]
    # One corruption, one problem: nothing else gets blamed (and nothing is reported twice).
    assert len(err.problems) == 1, str(err)


def test_all_problems_of_a_subject_are_reported_together(subj):
    _png("train/0000/mask.png", u8(12, W))(subj)
    _item("train/0002/frame.json", "pose", (0, 0), float("nan"))(subj)
    _set("subject.json", "kind", "tail")(subj)
    _rm("eval/0001/rgb.png")(subj)
    with pytest.raises(DatasetError) as ei:
        load_subject(subj)
    where = [w for w, _ in ei.value.problems]
    assert sorted(where) == sorted(["subject.json", "train/0000/mask.png", "train/0002/frame.json", "eval/0001/rgb.png"])
    assert "(4 problems)" in str(ei.value)


def test_missing_subject_folder(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_subject(tmp_path / "nope")


# ----------------------------------------------------------------------------------------- shots / splits
def test_shots(clean):
    root = clean[0]
    s = load_subject(root, shots=2)
    assert [f.name for f in s.train] == ["train/0000", "train/0001"] and s.num_available["train"] == 3
    assert [f.name for f in s.shots(1)] == ["train/0000"]
    with pytest.raises(DatasetError, match=r"train/: subject subj has only 2 training images, 3 shots requested"):
        s.shots(3)
    with pytest.raises(DatasetError, match=r"train/: subject subj has only 3 training images, 8 shots requested"):
        load_subject(root, shots=8)
    with pytest.raises(ValueError, match=r"load_subject\(\): shots must be a positive int or None, got 0"):
        load_subject(root, shots=0)
    with pytest.raises(ValueError, match=r"Subject\.shots\(\): n must be a positive int"):
        s.shots(0)


def test_frames_beyond_the_shots_are_not_read(subj):
    _rm("train/0002/rgb.png")(subj)
    assert len(load_subject(subj, shots=2).train) == 2
    with pytest.raises(DatasetError, match=r"train/0002/rgb\.png: missing file"):
        load_subject(subj)


def test_splits(subj):
    shutil.rmtree(subj / "eval")
    s = load_subject(subj)  # a real-photo subject has no evaluation views
    assert list(s.splits) == ["train"] and s.eval == []
    with pytest.raises(DatasetError, match=r"(?m)^  eval/: missing split folder$"):
        load_subject(subj, splits=("train", "eval"))
    assert list(load_subject(subj, splits=["train"]).splits) == ["train"]
    with pytest.raises(ValueError, match="split names must be lowercase identifiers"):
        load_subject(subj, splits=["../x"])
    with pytest.raises(TypeError, match="splits must be a sequence"):
        load_subject(subj, splits="train")


def test_headers_only_still_checks_sizes_and_truncation(subj):
    s = load_subject(subj, load_images=False)
    fr = s.train[0]
    assert fr.rgb is None and fr.mask is None and fr.normal is None and fr.depth is None
    assert (fr.width, fr.height) == (W, H) and fr.depth_kind == "metric" and "normal" in fr.files
    _png("train/0001/mask.png", u8(12, W))(subj)
    _bytes("train/0002/rgb.png", lambda b: b[:-30])(subj)
    _png("eval/0000/rgb.png", u8(H, W, 4))(subj)
    with pytest.raises(DatasetError) as ei:
        load_subject(subj, load_images=False)
    msg = str(ei.value)
    assert "train/0001/mask.png: mask.png is 16x12 (WxH) but rgb.png is 16x16" in msg
    assert "train/0002/rgb.png: truncated PNG" in msg
    assert "eval/0000/rgb.png: rgb.png has an alpha channel" in msg


def test_load_frame_alone(clean):
    fr = load_frame(clean[0] / "train" / "0001", clean[1])
    assert fr.name == "train/0001" and fr.rgb.shape == (H, W, 3)


# ----------------------------------------------------------------------------------------- batching
def test_frames_to_batch_shapes(clean):
    from havefun.render.camera import Cameras

    s = load_subject(clean[0])
    frames = s.train[:2] + s.eval[:1]  # two with normal+depth, one without
    b = frames_to_batch(frames)
    N = 3
    assert b["rgb"].shape == (N, H, W, 3) and b["mask"].shape == (N, H, W, 1)
    assert b["normal"].shape == (N, H, W, 3) and b["depth"].shape == (N, H, W, 1)
    assert b["has_normal"].tolist() == [True, True, False] and b["has_depth"].tolist() == [True, True, False]
    assert (b["normal"][2] == 0).all() and b["depth_kind"] == "metric"
    assert b["K"].shape == (N, 3, 3) and b["w2c"].shape == (N, 4, 4)
    assert b["pose"].shape == (N, J, 3) and b["transl"].shape == (N, 3) and b["expression"].shape == (N, KX)
    assert b["view"].shape == (N, 3) and b["keypoints"] is None
    assert all(t.dtype == torch.float32 for k, t in b.items() if k in ("rgb", "mask", "normal", "depth", "K", "w2c", "pose"))
    cams = b["cameras"]
    assert isinstance(cams, Cameras) and len(cams) == N and (cams.width, cams.height) == (W, H)
    torch.testing.assert_close(cams.w2c, b["w2c"])
    torch.testing.assert_close(b["pose"][1], torch.from_numpy(s.train[1].pose))
    assert b["names"] == ["train/0000", "train/0001", "eval/0000"]
    eb = frames_to_batch(s.eval)
    assert eb["normal"] is None and eb["depth"] is None and eb["depth_kind"] is None
    sb = s.batch("train", n=2)
    assert sb["rgb"].shape[0] == 2 and sb["shape"].shape == (S,)


def test_frames_may_differ_in_size_but_batch_needs_one(tmp_path):
    rng = np.random.default_rng(8)
    root = write_subject(tmp_path / "s", make_meta(rng), [make_frame(rng), make_frame(rng, h=12, w=20)])
    s = load_subject(root)
    assert [f.rgb.shape for f in s.train] == [(16, 16, 3), (12, 20, 3)]
    with pytest.raises(ValueError, match=r"frames_to_batch\(\): frames must share one image size .* 16x16 \(train/0000\) and 20x12 \(train/0001\)"):
        frames_to_batch(s.train)


def test_frames_to_batch_errors(clean):
    s = load_subject(clean[0], load_images=False)
    with pytest.raises(ValueError, match=r"frames_to_batch\(\): frame train/0000 has no images; load with load_images=True"):
        frames_to_batch(s.train)
    with pytest.raises(ValueError, match="frames is empty"):
        frames_to_batch([])
    full = load_subject(clean[0])
    full.train[1].depth_kind = "relative"
    with pytest.raises(ValueError, match=r"frames mix depth kinds \['metric', 'relative'\]"):
        frames_to_batch(full.train)


# ----------------------------------------------------------------------------------------- writer
def test_writer_refuses_invalid_input(tmp_path):
    rng = np.random.default_rng(9)
    meta = make_meta(rng)
    bad = make_frame(rng)
    bad.pose = bad.pose[:2]
    nomask = make_frame(rng)
    nomask.mask = None
    dst = tmp_path / "s"
    with pytest.raises(DatasetError, match=r"(?m)^  train\[1\]: pose must be \[J, 3\] axis-angle with J=4") as ei:
        write_subject(dst, meta, [make_frame(rng), bad], [nomask])
    assert "eval[0]: mask is required" in str(ei.value)
    assert str(ei.value).startswith(f"write_subject(): refusing to write an invalid subject to {dst}")
    with pytest.raises(DatasetError, match=r"meta: unknown kind 'tail'"):
        write_subject(dst, make_meta(rng, kind="tail"), [make_frame(rng)])
    with pytest.raises(DatasetError, match=r"train_frames: the train split must have at least one frame"):
        write_subject(dst, meta, [])
    assert not dst.exists()


def test_writer_accepts_torch_and_2d_maps_and_catches_8bit_values(tmp_path):
    rng = np.random.default_rng(12)
    fr = make_frame(rng, depth=False)
    fr = Frame(K=torch.from_numpy(fr.K), w2c=fr.w2c, pose=torch.from_numpy(fr.pose), transl=fr.transl.tolist(),
               expression=fr.expression, rgb=torch.from_numpy(fr.rgb), mask=fr.mask[..., 0], normal=fr.normal)
    assert fr.mask.shape == (H, W, 1) and fr.rgb.dtype == np.float32 and (fr.width, fr.height) == (W, H)
    root = write_subject(tmp_path / "s", make_meta(rng), [fr])
    np.testing.assert_allclose(load_subject(root).train[0].mask, fr.mask, atol=0.5 / 255 + 1e-6)
    fr.rgb = fr.rgb * 255
    with pytest.raises(DatasetError, match=r"train\[0\]: rgb values must lie in \[0, 1\], .* \(divide 8-bit images by 255\)"):
        write_subject(tmp_path / "t", make_meta(rng), [fr])


def test_writer_crash_leaves_nothing(clean, tmp_path, monkeypatch):
    rng = np.random.default_rng(10)
    meta, frames = make_meta(rng), [make_frame(rng) for _ in range(3)]
    calls = {"n": 0}
    real = writer._write_png

    def flaky(path, arr):
        calls["n"] += 1
        if calls["n"] == 5:
            raise RuntimeError("disk full")
        real(path, arr)

    monkeypatch.setattr(writer, "_write_png", flaky)
    dst = tmp_path / "out" / "s"
    with pytest.raises(RuntimeError, match="disk full"):
        write_subject(dst, meta, frames)
    assert not dst.exists() and list((tmp_path / "out").iterdir()) == []
    # Overwriting an existing subject: a crash leaves the old one intact.
    old = tmp_path / "out" / "old"
    shutil.copytree(clean[0], old)
    calls["n"] = 0
    with pytest.raises(RuntimeError, match="disk full"):
        write_subject(old, meta, frames, overwrite=True)
    assert len(load_subject(old).train) == 3 and sorted(p.name for p in old.parent.iterdir()) == ["old"]
    # Same for a single frame.
    calls["n"] = 3
    with pytest.raises(RuntimeError, match="disk full"):
        write_frame(tmp_path / "out" / "f", frames[0])
    assert not (tmp_path / "out" / "f").exists()


def test_writer_overwrite_flag(clean, tmp_path):
    rng = np.random.default_rng(11)
    dst = tmp_path / "s"
    shutil.copytree(clean[0], dst)
    meta, fr = make_meta(rng), make_frame(rng)
    with pytest.raises(FileExistsError, match="pass overwrite=True"):
        write_subject(dst, meta, [fr])
    write_subject(dst, meta, [fr], overwrite=True)
    s = load_subject(dst)
    assert len(s.train) == 1 and s.eval == []
    write_frame(dst / "train" / "0001", make_frame(rng), meta)
    assert len(load_subject(dst).train) == 2


# ----------------------------------------------------------------------------------------- CLI
def test_cli_ok_and_problems(subj, capsys):
    assert validate_main([str(subj), "--shots", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"OK {subj}: body (anny-body, J=4, S=3, K=2)")
    assert "train: 2 of 3 frames 16x16 [normal 2/2, depth 2/2 metric]" in out and "eval: 2 frames" in out
    assert validate_main([str(subj), "--shots", "5"]) == 1
    err = capsys.readouterr().err
    assert "train/: subject subj has only 3 training images, 5 shots requested" in err


def test_cli_module_exits_1_without_traceback(subj):
    _png("train/0001/mask.png", u8(12, W))(subj)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "havefun.data.format.validate", str(subj), "--headers-only"],
                       capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert "train/0001/mask.png: mask.png is 16x12 (WxH) but rgb.png is 16x16" in r.stderr
