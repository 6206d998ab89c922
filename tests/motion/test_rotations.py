"""Rotation utilities: conversions, slerp (against roma and its defining properties), Euler (BVH)."""

import math

import numpy as np
import pytest
import roma
import torch

from havefun.motion.rotations import (
    align_vectors,
    euler_to_matrix,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_continuous,
    quat_multiply,
    quat_conjugate,
    quat_to_matrix,
    quat_to_rotvec,
    rotvec_to_matrix,
    rotvec_to_quat,
    slerp,
)


def _random_rotvec(n, gen, max_angle=math.pi * 0.999):
    axis = torch.randn(n, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    return axis * torch.rand(n, 1, generator=gen, dtype=torch.float64) * max_angle


def test_conversions_match_roma_and_round_trip():
    gen = torch.Generator().manual_seed(0)
    rv = _random_rotvec(200, gen)
    rv[:3] = torch.tensor([[0.0, 0, 0], [1e-9, 0, 0], [0, 0, 1e-5]], dtype=torch.float64)
    q = rotvec_to_quat(rv)
    torch.testing.assert_close(quat_to_matrix(q), roma.rotvec_to_rotmat(rv))
    torch.testing.assert_close(quat_to_rotvec(q), rv)
    torch.testing.assert_close(matrix_to_rotvec(rotvec_to_matrix(rv)), rv, atol=1e-9, rtol=1e-7)
    R = roma.rotvec_to_rotmat(rv)
    qm = matrix_to_quat(R)
    assert bool((qm[:, 3] >= 0).all())
    torch.testing.assert_close(quat_to_matrix(qm), R)
    # angles stay in [0, pi] even for a quaternion on the w < 0 hemisphere
    assert float(quat_to_rotvec(-q).norm(dim=-1).max()) <= math.pi + 1e-12


def test_near_pi_matrix_to_quat():
    rv = torch.tensor([[math.pi - 1e-7, 0, 0], [0, 0, math.pi], [2.0, 2.0, 0.0]], dtype=torch.float64)
    R = roma.rotvec_to_rotmat(rv)
    torch.testing.assert_close(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-7, rtol=0)


def test_slerp_matches_roma():
    gen = torch.Generator().manual_seed(1)
    q0 = roma.random_unitquat(50, dtype=torch.float64)
    q1 = roma.random_unitquat(50, dtype=torch.float64)
    u = torch.rand(50, generator=gen, dtype=torch.float64)
    ours = slerp(q0, q1, u)
    ref = torch.stack([roma.utils.unitquat_slerp(q0[i], q1[i], u[i : i + 1], shortest_arc=True)[0] for i in range(50)])
    # same rotation (quaternions up to sign)
    torch.testing.assert_close(quat_to_matrix(ours), quat_to_matrix(ref))


def test_slerp_properties():
    gen = torch.Generator().manual_seed(2)
    q0 = rotvec_to_quat(_random_rotvec(64, gen))
    q1 = rotvec_to_quat(_random_rotvec(64, gen))
    torch.testing.assert_close(slerp(q0, q1, 0.0), q0)
    torch.testing.assert_close(quat_to_matrix(slerp(q0, q1, 1.0)), quat_to_matrix(q1))
    # constant angular velocity: the angle from q0 grows linearly with u (short arc)
    rel = quat_multiply(quat_conjugate(q0), q1)
    total = quat_to_rotvec(rel).norm(dim=-1)
    for u in (0.25, 0.5, 0.8):
        part = quat_to_rotvec(quat_multiply(quat_conjugate(q0), slerp(q0, q1, u))).norm(dim=-1)
        torch.testing.assert_close(part, u * total)
    # shortest arc: total <= pi
    assert float(total.max()) <= math.pi + 1e-9
    # nearly identical inputs: finite, unit
    near = slerp(q0, q0 + 1e-9, 0.3)
    assert torch.isfinite(near).all()
    torch.testing.assert_close(near.norm(dim=-1), torch.ones(64, dtype=torch.float64))


def test_slerp_about_fixed_axis():
    # rotating about Z by 0 and 1.2 rad: the halfway point is 0.6 rad about Z
    q0 = rotvec_to_quat(torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64))
    q1 = rotvec_to_quat(torch.tensor([0.0, 0.0, 1.2], dtype=torch.float64))
    torch.testing.assert_close(quat_to_rotvec(slerp(q0, q1, 0.5)), torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64))


def test_quat_continuous():
    q = rotvec_to_quat(torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0], [0.0, 0.0, 2.9]], dtype=torch.float64))
    c = quat_continuous(q)
    assert bool(((c[1:] * c[:-1]).sum(-1) >= 0).all())
    torch.testing.assert_close(quat_to_matrix(c), quat_to_matrix(q))


@pytest.mark.parametrize("order", ["XYZ", "ZXY", "ZYX", "YXZ", "XZ", "Y"])
def test_euler_matches_scipy(order):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    ang = rng.uniform(-170, 170, size=(20, len(order)))
    ours = euler_to_matrix(torch.from_numpy(ang), order, degrees=True).numpy()
    ref = Rotation.from_euler(order.upper(), ang, degrees=True).as_matrix()  # upper case = intrinsic
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_euler_errors():
    with pytest.raises(ValueError, match="order must be 1 to 3 letters"):
        euler_to_matrix(torch.zeros(1, 3), "XYW")
    with pytest.raises(ValueError, match=r"angles must be a float tensor of shape \[\.\.\., 2\]"):
        euler_to_matrix(torch.zeros(1, 3), "XY")


def test_align_vectors():
    gen = torch.Generator().manual_seed(4)
    a = torch.randn(30, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(30, 3, generator=gen, dtype=torch.float64)
    b[0] = -a[0]  # antiparallel
    b[1] = a[1] * 2  # parallel
    R = align_vectors(a, b)
    out = (R @ a[..., None])[..., 0]
    torch.testing.assert_close(out / out.norm(dim=-1, keepdim=True), b / b.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(R[1], torch.eye(3, dtype=torch.float64))
    # minimal: the rotation axis is perpendicular to both
    axis = matrix_to_rotvec(R[2:])
    torch.testing.assert_close((axis * a[2:]).sum(-1), torch.zeros(28, dtype=torch.float64), atol=1e-9, rtol=0)


def test_input_errors():
    with pytest.raises(ValueError, match=r"rotvec_to_quat\(\): rotvec must be a float tensor of shape \[\.\.\., 3\]"):
        rotvec_to_quat(torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"slerp\(\): q1 must be"):
        slerp(torch.zeros(4), torch.zeros(3), 0.5)
