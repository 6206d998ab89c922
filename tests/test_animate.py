"""The animate app (havefun.animate): driving a reconstructed avatar reproduces the optimizer's
render of its training images; the app's files (videos, contact sheet, GLB round trip, viewer,
animate.json); clean errors for bad inputs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

os.environ.setdefault("ANNY_CACHE_DIR", "/tmp/anny_cache")

from havefun.animate import AnimateConfig, animate, drivable_mesh, frame_motion  # noqa: E402
from havefun.avatar import Avatar  # noqa: E402
from havefun.body import load_model  # noqa: E402
from havefun.config import register_configs  # noqa: E402
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject  # noqa: E402
from havefun.data import load_subject  # noqa: E402
from havefun.render import render_mesh  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
CONFIGS = str(ROOT / "configs")
register_configs()

BAD_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 0 0
"""


def _small_bench(kind):
    return BenchmarkConfig(kind=kind, resolution=48, supersample=1, n_train=2, n_eval=2, texture_resolution=64, noise=NoiseConfig(level=0.0))


@pytest.fixture(scope="module")
def hand_run(tmp_path_factory):
    """A tiny hand subject reconstructed with the test preset (6 iterations): ``(run_dir, subject_dir)``."""
    from havefun.reconstruct import reconstruct

    root = tmp_path_factory.mktemp("animate")
    subject = generate_subject(load_model("hand"), "hand", 31, root / "hand", _small_bench("hand"))
    with initialize_config_dir(version_base="1.3", config_dir=CONFIGS):
        cfg = compose("reconstruct", overrides=[f"data.subject_dir={subject}", f"out_dir={root / 'run'}", "subject=hand",
                                                "preset=test", "data.shots=2", "progress=false"])
    return reconstruct(OmegaConf.to_object(cfg)), subject


def _compose_animate(*overrides):
    with initialize_config_dir(version_base="1.3", config_dir=CONFIGS):
        cfg = compose("animate", overrides=list(overrides))
    return OmegaConf.to_object(cfg)


def _check_drive_reproduces_render(avatar, subject_dir, n, device):
    """Drive the once-extracted canonical mesh with each training frame's pose (LBS only) and render
    it with the training camera and the texture field; compare with ``avatar.render`` (the
    optimizer's path, which extracts and skins afresh)."""
    batch = load_subject(subject_dir, splits=("train",)).batch("train", n=n, device=device)
    mesh = drivable_mesh(avatar)  # extracted + skinning transferred once
    assert mesh.verts.device.type == torch.device(device).type
    motion = frame_motion(avatar.model, batch["pose"], batch["transl"], batch["expression"], name="train")
    posed = mesh.drive(motion)
    assert posed.shape == (n, mesh.num_verts, 3)
    assert (posed - mesh.verts).norm(dim=-1).max() > 0.01  # the training poses really move the mesh
    for i in range(n):
        cam = batch["cameras"][i:i + 1]
        with torch.no_grad():
            ref = avatar.render(cam, batch["pose"][i:i + 1], batch["expression"][i:i + 1], batch["transl"][i:i + 1])
            got = render_mesh(posed[i], mesh.faces, cam, **mesh.render_kwargs())
            rest = render_mesh(mesh.verts, mesh.faces, cam, **mesh.render_kwargs())
        assert float(ref.mask.mean()) > 0.02  # the avatar is in view
        for key in ("rgb", "mask", "depth", "normal"):
            torch.testing.assert_close(getattr(got, key), getattr(ref, key), rtol=1e-5, atol=1e-5, msg=f"view {i} {key}")
        assert (rest.mask - ref.mask).abs().max() > 0.5  # the canonical pose does not (the comparison can fail)


@pytest.mark.parametrize("device", DEVICES)
def test_driving_with_training_pose_reproduces_optimizer_render(hand_run, device):
    run, subject = hand_run
    avatar = Avatar.load(run / "avatar.pt", device=device)
    assert avatar.method == "havefun"
    _check_drive_reproduces_render(avatar, subject, n=2, device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_driving_reproduces_render_body_with_expressions(tmp_path, device):
    """The same on the body (an untrained DMTet avatar of a body subject): expression blendshapes
    carried by the motion's expression track."""
    from havefun.avatar import AvatarConfig, TextureConfig

    model = load_model("body")
    cfg = _small_bench("body")
    cfg.n_train, cfg.n_eval = 1, 1
    subject = generate_subject(model, "body", 32, tmp_path / "body", cfg)
    batch = load_subject(subject, splits=("train",)).batch("train", n=1)
    assert batch["expression"].abs().max() > 0.05
    torch.manual_seed(0)
    model = load_model("body", device=device)
    avatar = Avatar(model, batch["shape"], AvatarConfig(grid="16", texture=TextureConfig(n_levels=4, max_res=64, log2_hashmap_size=12))).to(device)
    assert drivable_mesh(avatar).E is not None
    _check_drive_reproduces_render(avatar, subject, n=1, device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_app_writes_videos_sheet_export(hand_run, tmp_path, monkeypatch, device):
    import imageio.v2 as imageio
    import trimesh

    from havefun.export import accessor_data, find_three, read_glb, three_version

    run, _ = hand_run
    calls = {"extract": 0}
    real_extract = Avatar.extract

    def counting(self, *a, **k):
        calls["extract"] += 1
        return real_extract(self, *a, **k)

    monkeypatch.setattr(Avatar, "extract", counting)
    out = tmp_path / "anim"
    cfg = _compose_animate(f"run_dir={run}", "motions=[fist]", "resolution=48", "frame_step=6", "turntable_frames=6",
                           "texture_resolution=128", "sheet_columns=4", "sheet_tile=32", f"out_dir={out}", "export=true", f"device={device}")
    summary = animate(cfg)
    assert calls["extract"] == 1  # extracted (and skinned) once; every frame is LBS only

    saved = json.loads((out / "animate.json").read_text())
    assert saved["kind"] == "hand" and saved["method"] == "havefun" and saved["shots"] == 2 and saved["device"].startswith(device)
    assert [m["name"] for m in saved["motions"]] == ["fist"] and saved["motions"][0]["source"] == "builtin"
    n_frames = saved["motions"][0]["frames"]
    assert 5 <= n_frames <= 20 and saved["frames"] == n_frames
    assert saved["drive_fps"] > 0 and saved["render_fps"] > 0 and saved["motions"][0]["drive_fps"] > 0
    assert saved["mesh"]["verts"] == summary["mesh"]["verts"] and saved["mesh"]["joints"] == 21

    reader = imageio.get_reader(out / "fist.mp4", format="FFMPEG")
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == n_frames and frames[0].shape == (48, 48, 3)
    assert np.abs(frames[0].astype(int) - frames[n_frames // 2].astype(int)).max() > 40  # the hand moves
    assert (out / "turntable.mp4").is_file() and saved["turntable"]["frames"] == 6
    import imageio.v3 as iio

    sheet = iio.imread(out / "contact_sheet.png")
    assert sheet.shape == (32, 4 * 32, 3) and sheet.min() < 200  # one row, avatar pixels on white

    # GLB round trip (trimesh and our reader)
    avatar = Avatar.load(run / "avatar.pt")
    ref = avatar.extract()
    V = ref.verts.shape[0]
    assert saved["mesh"]["verts"] == V
    scene = trimesh.load(out / "avatar.glb", process=False)
    geoms = list(scene.geometry.values()) if hasattr(scene, "geometry") else [scene]
    assert len(geoms) == 1 and geoms[0].faces.shape[0] == ref.faces.shape[0]
    pos = np.asarray(geoms[0].vertices)
    # vertices are split on UV seams: welded back they are exactly the extracted mesh's
    assert np.unique(pos.round(6), axis=0).shape[0] == np.unique(ref.verts.detach().numpy().round(6), axis=0).shape[0]
    assert pos.shape[0] >= V
    d = torch.cdist(torch.as_tensor(pos, dtype=torch.float64), ref.verts.detach().double()).min(1).values
    assert float(d.max()) < 1e-6  # every GLB vertex is an extracted vertex
    doc, blob = read_glb(out / "avatar.glb")
    prim = doc["meshes"][0]["primitives"][0]
    joints = doc["skins"][0]["joints"]
    assert [doc["nodes"][j]["name"] for j in joints] == avatar.model.joint_names
    w = accessor_data(doc, blob, prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    assert accessor_data(doc, blob, prim["attributes"]["JOINTS_0"]).max() < len(joints)
    assert [a["name"] for a in doc["animations"]] == ["fist"] == saved["export"]["clips"]
    for ext in ("obj", "mtl", "png"):
        assert (out / f"avatar.{ext}").is_file()

    # the viewer: always written, with the three.js that ships in the package (no npm step)
    assert saved["export"]["viewer"]["written"] is True and saved["export"]["files"]["html"] == "avatar.html"
    assert saved["export"]["viewer"]["three"] == three_version(find_three()) != "unknown"
    html = (out / "avatar.html").read_text()
    assert "<html" in html.lower() and len(html) > (out / "avatar.glb").stat().st_size  # the GLB is embedded


def test_config_errors_at_compose_time():
    from hydra.errors import ConfigCompositionException
    from omegaconf.errors import ConfigKeyError, ValidationError

    with pytest.raises((ConfigCompositionException, ConfigKeyError), match="resolutoin"):
        _compose_animate("run_dir=x", "resolutoin=64")
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose_animate("run_dir=x", "resolution=big")


def test_bad_inputs_raise_clear_errors(hand_run, tmp_path):
    run, _ = hand_run
    with pytest.raises(FileNotFoundError, match="does not exist"):
        animate(AnimateConfig(run_dir=str(tmp_path / "nope")))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no avatar.pt in"):
        animate(AnimateConfig(run_dir=str(tmp_path / "empty")))
    with pytest.raises(ValueError, match=r"unknown motion\(s\) \['walk'\] for the hand avatar; available: count, fist, pinch, spread"):
        animate(AnimateConfig(run_dir=str(run), motions=["walk"], out_dir=str(tmp_path / "o")))
    bvh = tmp_path / "bad.bvh"
    bvh.write_text(BAD_BVH)
    with pytest.raises(ValueError, match=r"frame 1 \(line \d+\): expected 9 values"):
        animate(AnimateConfig(run_dir=str(run), motions=[], bvh=[str(bvh)], out_dir=str(tmp_path / "o")))
    with pytest.raises(FileNotFoundError, match="no such file"):
        animate(AnimateConfig(run_dir=str(run), motions=[], bvh=[str(tmp_path / "missing.bvh")], out_dir=str(tmp_path / "o")))
    with pytest.raises(ValueError, match="resolution must be a positive multiple of 16"):
        animate(AnimateConfig(run_dir=str(run), resolution=50))
    assert not (tmp_path / "o" / "animate.json").exists()


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "havefun.animate", *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)


def test_cli_errors_are_one_line_exit_1(hand_run, tmp_path):
    run, _ = hand_run
    bvh = tmp_path / "bad.bvh"
    bvh.write_text(BAD_BVH)
    cases = [
        ([f"run_dir={tmp_path / 'nope'}"], "does not exist"),
        ([f"run_dir={run}", "motions=[wave]"], "available: count, fist, pinch, spread"),
        ([f"run_dir={run}", "motions=[]", f"bvh=[{bvh}]", f"out_dir={tmp_path / 'o'}"], "frame 1"),
    ]
    for args, needle in cases:
        r = _cli(*args)
        assert r.returncode == 1, r.stderr[-2000:]
        assert "Traceback" not in r.stderr
        errs = [ln for ln in r.stderr.splitlines() if ln.startswith("animate: error:")]
        assert len(errs) == 1 and needle in errs[0], r.stderr[-2000:]
