"""Frames, MP4 videos (imageio-ffmpeg), turntables and contact sheets of a driven avatar (tiny sizes)."""

import numpy as np
import pytest
import torch

from havefun.motion import DrivableMesh, builtin_motion, contact_sheet, fit_cameras, render_motion, render_motion_video, render_turntable


def _color(p):
    return torch.stack([(p[:, 0] * 10).sin() * 0.5 + 0.5, (p[:, 1] * 10).cos() * 0.5 + 0.5, torch.full_like(p[:, 0], 0.3)], -1)


@pytest.fixture(scope="module")
def mesh(hand):
    return DrivableMesh.from_template(hand, color_fn=_color)


@pytest.fixture(scope="module")
def short_fist(hand):
    m = builtin_motion("fist", hand)
    idx = slice(0, m.num_frames, 6)
    from havefun.motion import Motion

    return Motion("fist", m.fps / 6, m.joint_names, m.poses[idx], m.transl[idx])


def test_fit_cameras_keeps_points_in_view(hand):
    verts, _ = hand.template()
    cams = fit_cameras(verts, [0.0, 90.0, 200.0], width=64, height=48)
    uv = cams.project_pixels(verts[None].expand(3, -1, -1))
    assert float(uv[..., 0].min()) >= 0 and float(uv[..., 0].max()) <= 64
    assert float(uv[..., 1].min()) >= 0 and float(uv[..., 1].max()) <= 48
    assert float(uv[..., 1].max() - uv[..., 1].min()) > 0.6 * 48  # and fills the frame


def test_render_motion_frames_change(mesh, short_fist):
    frames = render_motion(mesh, short_fist, resolution=64)
    assert frames.shape == (short_fist.num_frames, 64, 64, 3) and frames.dtype == np.uint8
    fg = (frames < 245).any(-1).mean(axis=(1, 2))
    assert float(fg.min()) > 0.05  # the hand is in every frame
    assert np.abs(frames[0].astype(int) - frames[len(frames) // 2].astype(int)).mean() > 2  # and moves


def test_render_on_device_matches_cpu(hand, short_fist, device):
    import copy

    model = hand if device.type == "cpu" else copy.deepcopy(hand).to(device)
    tex = torch.rand(16, 16, 3, generator=torch.Generator().manual_seed(0))
    cpu = render_motion(DrivableMesh.from_template(hand, texture=tex), short_fist.slice(0, 2), resolution=32)
    dev = render_motion(DrivableMesh.from_template(model, texture=tex), short_fist.slice(0, 2), resolution=32)
    assert np.abs(cpu.astype(int) - dev.astype(int)).max() <= 2


def test_motion_video_round_trip(tmp_path, mesh, short_fist):
    import imageio.v3 as iio

    p = render_motion_video(mesh, short_fist, tmp_path / "fist.mp4", resolution=64, orbit_deg=90)
    assert p.is_file() and p.stat().st_size > 1000
    video = np.stack(list(iio.imiter(p)))
    assert video.shape == (short_fist.num_frames, 64, 64, 3)
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no leftovers


def test_turntable_and_contact_sheet(tmp_path, mesh):
    frames = render_turntable(mesh, tmp_path / "turn.mp4", num_frames=4, resolution=48)
    assert frames.shape == (4, 48, 48, 3) and (tmp_path / "turn.mp4").is_file()
    assert np.abs(frames[0].astype(int) - frames[2].astype(int)).mean() > 2  # front and back differ
    sheet = contact_sheet({"turn": frames, "again": frames[:2]}, tmp_path / "sheet.png", columns=4, tile=32)
    assert sheet.shape == (64, 128, 3)
    import imageio.v3 as iio

    assert iio.imread(tmp_path / "sheet.png").shape == (64, 128, 3)
    with pytest.raises(ValueError, match="row 'x' must be frames"):
        contact_sheet({"x": frames[0]})
