"""The Motion container and keyframe interpolation."""

import math

import pytest
import torch

from havefun.motion import Motion, check_pose_validity, interpolate_keyframes
from havefun.motion.rotations import quat_to_matrix, rotvec_to_matrix, rotvec_to_quat, slerp


def _motion(T=5, J=3, K=0, name="m"):
    gen = torch.Generator().manual_seed(0)
    expr = torch.rand(T, K, generator=gen) if K else None
    return Motion(name, 30.0, [f"b{j}" for j in range(J)], torch.randn(T, J, 3, generator=gen) * 0.3, torch.randn(T, 3, generator=gen),
                  expr, [f"e{k}" for k in range(K)] if K else [])


def test_validation_errors():
    with pytest.raises(ValueError, match=r"poses must be a float tensor \[T >= 1, J=2, 3\]"):
        Motion("m", 30, ["a", "b"], torch.zeros(4, 3, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"transl must be a float tensor \[T=4, 3\]"):
        Motion("m", 30, ["a"], torch.zeros(4, 1, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="fps must be a positive number"):
        Motion("m", 0, ["a"], torch.zeros(4, 1, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match="duplicates"):
        Motion("m", 30, ["a", "a"], torch.zeros(4, 2, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match=r"expression must be a float tensor \[T=4, K=2\]"):
        Motion("m", 30, ["a"], torch.zeros(4, 1, 3), torch.zeros(4, 3), torch.zeros(4, 3), ["x", "y"])
    bad = torch.zeros(4, 1, 3)
    bad[2, 0, 1] = float("nan")
    with pytest.raises(ValueError, match="poses has NaN/Inf values \\(first at frame 2\\)"):
        Motion("m", 30, ["a"], bad, torch.zeros(4, 3))


def test_times_duration_slice():
    m = _motion(T=7)
    assert m.num_frames == 7 and m.duration == pytest.approx(6 / 30)
    torch.testing.assert_close(m.times, torch.arange(7) / 30.0)
    s = m.slice(2, 5)
    assert s.num_frames == 3
    torch.testing.assert_close(s.poses, m.poses[2:5])


def test_keyframes_hit_keys_and_slerp_between():
    gen = torch.Generator().manual_seed(1)
    keys = torch.randn(3, 2, 3, generator=gen) * 0.8
    times = [0.0, 0.5, 1.0]
    transl = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]])
    expr = torch.tensor([[0.0], [1.0], [0.5]])
    m = interpolate_keyframes("k", times, ["a", "b"], keys, fps=10, transl=transl, expression=expr, expression_names=["jawOpen"])
    assert m.num_frames == 11
    for f, k in ((0, 0), (5, 1), (10, 2)):  # frames on keys reproduce them
        torch.testing.assert_close(rotvec_to_matrix(m.poses[f].double()), rotvec_to_matrix(keys[k].double()), atol=1e-6, rtol=0)
        torch.testing.assert_close(m.transl[f], transl[k])
    # frame 2 (t = 0.2) is slerp(k0, k1, 0.4); translation and expression are linear
    q = slerp(rotvec_to_quat(keys[0].double()), rotvec_to_quat(keys[1].double()), 0.4)
    torch.testing.assert_close(rotvec_to_matrix(m.poses[2].double()), quat_to_matrix(q), atol=1e-6, rtol=0)
    torch.testing.assert_close(m.transl[2], torch.tensor([0.4, 0.0, 0.0]))
    torch.testing.assert_close(m.expression[7], torch.tensor([0.8]))
    assert float(m.poses.norm(dim=-1).max()) <= math.pi


def test_keyframe_errors():
    with pytest.raises(ValueError, match="strictly increasing"):
        interpolate_keyframes("k", [0.0, 0.0], ["a"], torch.zeros(2, 1, 3))
    with pytest.raises(ValueError, match=r"poses must be a float tensor \[N=2, J=1, 3\]"):
        interpolate_keyframes("k", [0.0, 1.0], ["a"], torch.zeros(3, 1, 3))


def test_resample_keeps_duration_and_endpoints():
    m = _motion(T=31)
    r = m.resample(60)
    assert r.num_frames == 61 and r.duration == pytest.approx(m.duration)
    torch.testing.assert_close(rotvec_to_matrix(r.poses[-1].double()), rotvec_to_matrix(m.poses[-1].double()), atol=1e-6, rtol=0)
    torch.testing.assert_close(r.transl[::2], m.transl, atol=1e-6, rtol=0)


def test_save_load_round_trip(tmp_path):
    m = _motion(T=4, K=2)
    p = m.save(tmp_path / "m.npz")
    m2 = Motion.load(p)
    assert (m2.name, m2.fps, m2.joint_names, m2.expression_names) == (m.name, m.fps, m.joint_names, m.expression_names)
    torch.testing.assert_close(m2.poses, m.poses)
    torch.testing.assert_close(m2.expression, m.expression)


def test_for_model_reorders_by_name(hand):
    names = list(reversed(hand.joint_names[1:5]))
    poses = torch.arange(4 * 3, dtype=torch.float32).reshape(1, 4, 3).repeat(2, 1, 1) * 0.01
    m = Motion("x", 30, names, poses, torch.zeros(2, 3))
    pose, transl, expr = m.for_model(hand)
    assert pose.shape == (2, hand.num_joints, 3) and expr is None
    for k, n in enumerate(names):
        torch.testing.assert_close(pose[:, hand.joint_names.index(n)], poses[:, k])
    assert float(pose[:, 0].abs().max()) == 0.0  # unnamed bones rest
    with pytest.raises(ValueError, match=r"bones \['nope'\] are not bones of the hand model"):
        Motion("x", 30, ["nope"], torch.zeros(1, 1, 3), torch.zeros(1, 3)).for_model(hand)
    pose, _, _ = Motion("x", 30, ["nope"], torch.zeros(1, 1, 3), torch.zeros(1, 3)).for_model(hand, strict=False)
    assert pose.shape == (1, hand.num_joints, 3)


def test_check_pose_validity():
    m = _motion()
    check_pose_validity(m)
    p = m.poses.clone()
    p[1, 2] = torch.tensor([0.0, 0.0, 3.2])
    with pytest.raises(ValueError, match="frame 1 bone 'b2' has angle 3.2000 >= π"):
        check_pose_validity(Motion("m", 30, m.joint_names, p, m.transl))
