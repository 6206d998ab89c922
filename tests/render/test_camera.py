"""Cameras: OpenCV frame, projection to clip space, view layouts, crops."""

import math

import pytest
import torch

from havefun.render.camera import (
    Cameras,
    cameras_from_spherical,
    fibonacci_sphere,
    intrinsics_from_fov,
    look_at,
    orbit_cameras,
    sphere_cameras,
)


def test_look_at_opencv_frame():
    # A camera on +Z looking at the origin: camera +Z = world -Z, camera +Y (down) = world -Y,
    # camera +X (image right) = world +X (a viewer facing the body sees its left on the right).
    w2c = look_at([0.0, 0.0, 3.0], [0.0, 0.0, 0.0])[0]
    R = w2c[:3, :3]
    torch.testing.assert_close(R[2], torch.tensor([0.0, 0.0, -1.0]))
    torch.testing.assert_close(R[1], torch.tensor([0.0, -1.0, 0.0]))
    torch.testing.assert_close(R[0], torch.tensor([1.0, 0.0, 0.0]))
    torch.testing.assert_close(torch.det(R), torch.tensor(1.0))
    origin_cam = (w2c @ torch.tensor([0.0, 0.0, 0.0, 1.0]))[:3]
    torch.testing.assert_close(origin_cam, torch.tensor([0.0, 0.0, 3.0]))


def test_look_at_straight_down_is_finite():
    w2c = look_at([0.0, 5.0, 0.0], [0.0, 0.0, 0.0])
    assert torch.isfinite(w2c).all()
    torch.testing.assert_close(torch.det(w2c[0, :3, :3]), torch.tensor(1.0))


def test_projection_matches_pixels_and_conventions():
    K = intrinsics_from_fov(40.0, 64, 48)
    cams = Cameras(K=K, w2c=look_at([0.3, 0.2, 2.5], [0.0, 0.1, 0.0]), width=64, height=48)
    pts = torch.randn(50, 3) * 0.3
    clip = cams.project(pts)
    ndc = clip[..., :2] / clip[..., 3:4]
    uv = cams.project_pixels(pts)
    # x_ndc = 2u/W - 1, y_ndc = 2v/H - 1 (rows follow NDC y downwards, docs/conventions.md)
    torch.testing.assert_close(ndc[..., 0], 2 * uv[..., 0] / 64 - 1, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ndc[..., 1], 2 * uv[..., 1] / 48 - 1, atol=1e-5, rtol=1e-5)
    # w is the camera depth, z/w maps [near, far] to [-1, 1]
    cam = cams.world_to_camera(pts)
    torch.testing.assert_close(clip[..., 3], cam[..., 2])
    for z, expect in ((cams.near, -1.0), (cams.far, 1.0)):
        p = torch.tensor([[0.0, 0.0, z, 1.0]]) @ cams.projection()[0].T
        assert abs(float(p[0, 2] / p[0, 3]) - expect) < 1e-4


def test_world_up_is_image_up():
    cams = cameras_from_spherical(90.0, 0.0, 3.0, width=32, height=32)
    uv = cams.project_pixels(torch.tensor([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]]))[0]
    assert uv[0, 1] < 16 < uv[1, 1]  # the higher point has the smaller row


def test_spherical_layouts():
    cams = orbit_cameras(8, 3.2, width=16, height=16)
    assert len(cams) == 8
    torch.testing.assert_close(cams.centers.norm(dim=-1), torch.full((8,), 3.2))
    torch.testing.assert_close(cams.centers[0], torch.tensor([0.0, 0.0, 3.2]), atol=1e-5, rtol=0)
    torch.testing.assert_close(cams.centers[2], torch.tensor([3.2, 0.0, 0.0]), atol=1e-5, rtol=0)  # azimuth 90 -> +X
    polar, azim = fibonacci_sphere(24, (30.0, 150.0))
    assert polar.shape == (24,) and polar.min() > 30 and polar.max() < 150
    # near-uniform: the directions spread over the band (no two closer than a few degrees)
    cams = sphere_cameras(24, 2.0, width=16, height=16)
    d = cams.centers / 2.0
    cos = (d @ d.T).fill_diagonal_(-1)
    assert math.degrees(math.acos(float(cos.max()))) > 15.0
    # every camera looks at the target
    fwd = cams.w2c[:, 2, :3]
    torch.testing.assert_close((fwd * -d).sum(-1), torch.ones(24), atol=1e-5, rtol=0)


def test_crop_keeps_points_on_same_content():
    cams = cameras_from_spherical(80.0, 20.0, 3.0, width=64, height=64)
    pts = torch.randn(10, 3) * 0.2
    uv = cams.project_pixels(pts)
    crop = cams.crop(10.0, 20.0, 32, 16, out_w=64, out_h=32)
    uv2 = crop.project_pixels(pts)
    torch.testing.assert_close(uv2[..., 0], (uv[..., 0] - 10.0) * 2.0, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(uv2[..., 1], (uv[..., 1] - 20.0) * 2.0, atol=1e-4, rtol=1e-4)
    assert crop.resolution == (32, 64)


def test_batching_and_errors():
    cams = orbit_cameras(4, 2.0, width=8, height=8)
    assert len(cams[1:3]) == 2 and len(cams[0]) == 1
    assert len(Cameras.cat([cams, cams[0]])) == 5
    with pytest.raises(ValueError, match="near < far"):
        Cameras(K=cams.K, w2c=cams.w2c, width=8, height=8, near=1.0, far=0.5)
    with pytest.raises(ValueError, match="K must be"):
        Cameras(K=torch.eye(4), w2c=cams.w2c, width=8, height=8)
    with pytest.raises(ValueError, match="points batch"):
        cams.project(torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="finite"):
        Cameras(K=torch.full((3, 3), float("nan")), w2c=torch.eye(4), width=8, height=8)
    with pytest.raises(ValueError, match="fov"):
        intrinsics_from_fov(0.0, 8, 8)
