"""Rotation utilities for motions: axis-angle / quaternion / matrix / Euler conversions and slerp.

Conventions (docs/conventions.md): rotations act on column vectors, axis-angle vectors have the
angle (radians) as their norm, quaternions are ``(x, y, z, w)`` (roma's order, and glTF's).
The conversions are roma's (checked arguments, and the canonical hemisphere below, added here);
slerp with per-element parameters, the sign helpers and :func:`align_vectors` are written here
(roma has no equivalent). Batched over leading dimensions, in the dtype of the input (use float64
where accuracy matters, e.g. when composing many rotations of a mocap skeleton).

Quaternions returned by :func:`rotvec_to_quat` and :func:`matrix_to_quat` are canonical (``w >= 0``),
so :func:`quat_to_rotvec` of them gives angles in ``[0, π]``.
"""

from __future__ import annotations

import roma
import torch

__all__ = [
    "rotvec_to_quat",
    "quat_to_rotvec",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "quat_multiply",
    "quat_conjugate",
    "quat_canonical",
    "quat_continuous",
    "slerp",
    "euler_to_matrix",
    "align_vectors",
]


def _check_last(fn: str, name: str, x, size: int) -> None:
    if not isinstance(x, torch.Tensor) or not x.is_floating_point() or x.ndim < 1 or x.shape[-1] != size:
        got = f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{fn}: {name} must be a float tensor of shape [..., {size}], got {got}")


def rotvec_to_quat(rotvec: torch.Tensor) -> torch.Tensor:
    """Axis-angle ``[..., 3]`` (radians) to unit quaternions ``[..., 4]`` (x, y, z, w), ``w >= 0``
    for angles ≤ π (``roma.rotvec_to_unitquat``)."""
    _check_last("rotvec_to_quat()", "rotvec", rotvec, 3)
    return roma.rotvec_to_unitquat(rotvec)


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """Flip quaternions ``[..., 4]`` to the hemisphere ``w >= 0`` (same rotation)."""
    _check_last("quat_canonical()", "q", q, 4)
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_to_rotvec(q: torch.Tensor) -> torch.Tensor:
    """Quaternions ``[..., 4]`` (x, y, z, w; normalised here) to axis-angle ``[..., 3]`` with angle in
    ``[0, π]`` (``roma.unitquat_to_rotvec``, shortest arc)."""
    _check_last("quat_to_rotvec()", "q", q, 4)
    return roma.unitquat_to_rotvec(q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12), shortest_arc=True)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternions ``[..., 4]`` (x, y, z, w; normalised here) to rotation matrices ``[..., 3, 3]``
    (``roma.unitquat_to_rotmat``)."""
    _check_last("quat_to_matrix()", "q", q, 4)
    return roma.unitquat_to_rotmat(q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12))


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` to canonical unit quaternions ``[..., 4]`` (x, y, z, w), ``w >= 0``
    (``roma.rotmat_to_unitquat``, numerically robust near π)."""
    if not isinstance(R, torch.Tensor) or R.ndim < 2 or R.shape[-2:] != (3, 3) or not R.is_floating_point():
        got = f"{R.dtype} {tuple(R.shape)}" if isinstance(R, torch.Tensor) else type(R).__name__
        raise ValueError(f"matrix_to_quat(): R must be a float tensor of shape [..., 3, 3], got {got}")
    return quat_canonical(roma.rotmat_to_unitquat(R))


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Axis-angle ``[..., 3]`` to rotation matrices ``[..., 3, 3]`` (``roma.rotvec_to_rotmat``)."""
    _check_last("rotvec_to_matrix()", "rotvec", rotvec, 3)
    return roma.rotvec_to_rotmat(rotvec)


def matrix_to_rotvec(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``[..., 3, 3]`` to axis-angle ``[..., 3]``, angle in ``[0, π]`` (``roma.rotmat_to_rotvec``)."""
    if not isinstance(R, torch.Tensor) or R.ndim < 2 or R.shape[-2:] != (3, 3) or not R.is_floating_point():
        got = f"{R.dtype} {tuple(R.shape)}" if isinstance(R, torch.Tensor) else type(R).__name__
        raise ValueError(f"matrix_to_rotvec(): R must be a float tensor of shape [..., 3, 3], got {got}")
    return roma.rotmat_to_rotvec(R)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of quaternions ``[..., 4]`` (x, y, z, w): the rotation ``b`` then ``a``
    (``roma.quat_product``)."""
    _check_last("quat_multiply()", "a", a, 4)
    _check_last("quat_multiply()", "b", b, 4)
    return roma.quat_product(a, b)


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (= inverse for unit quaternions) of ``q [..., 4]`` (``roma.quat_conjugation``)."""
    _check_last("quat_conjugate()", "q", q, 4)
    return roma.quat_conjugation(q)


def quat_continuous(q: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """Flip signs along ``dim`` (e.g. time) so consecutive quaternions have a non-negative dot product.

    The rotations are unchanged; sampled tracks then interpolate along the short arc (what glTF and
    three.js's linear quaternion interpolation expect).
    """
    _check_last("quat_continuous()", "q", q, 4)
    q = q.movedim(dim, 0).clone()
    for t in range(1, q.shape[0]):
        flip = (q[t] * q[t - 1]).sum(-1, keepdim=True) < 0
        q[t] = torch.where(flip, -q[t], q[t])
    return q.movedim(0, dim)


def slerp(q0: torch.Tensor, q1: torch.Tensor, u, shortest: bool = True) -> torch.Tensor:
    """Spherical linear interpolation of unit quaternions.

    ``slerp(q0, q1, u) = q0 (q0⁻¹ q1)^u``: constant angular velocity along the great arc,
    ``u = 0`` gives ``q0``, ``u = 1`` gives ``q1`` (up to sign with ``shortest``).

    Args:
        q0, q1: float ``[..., 4]`` unit quaternions (x, y, z, w), broadcastable.
        u: float tensor ``[...]`` (or a number) of interpolation parameters, broadcastable with
            the quaternions' leading dimensions; values outside [0, 1] extrapolate.
        shortest: take the shorter arc (flip ``q1`` when ``q0 · q1 < 0``), as animation needs.
    Returns:
        float ``[..., 4]`` unit quaternions. Nearly equal inputs fall back to a normalised lerp.
    """
    _check_last("slerp()", "q0", q0, 4)
    _check_last("slerp()", "q1", q1, 4)
    u = torch.as_tensor(u, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    if shortest:
        q1 = torch.where(dot < 0, -q1, q1)
        dot = dot.abs()
    dot = dot.clamp(-1.0, 1.0)
    omega = torch.acos(dot)
    sin_omega = torch.sin(omega)
    near = sin_omega < 1e-6
    safe = torch.where(near, torch.ones_like(sin_omega), sin_omega)
    w0 = torch.where(near, 1.0 - u, torch.sin((1.0 - u) * omega) / safe)
    w1 = torch.where(near, u, torch.sin(u * omega) / safe)
    q = w0 * q0 + w1 * q1
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def euler_to_matrix(angles: torch.Tensor, order: str, degrees: bool = False) -> torch.Tensor:
    """Intrinsic Euler angles to matrices: ``R = R_{order[0]}(a_0) R_{order[1]}(a_1) ...``.

    This is the BVH convention: channels listed as ``Zrotation Xrotation Yrotation`` give
    ``R = Rz · Rx · Ry`` (a child-local vector is turned by ``Ry`` first).

    Args:
        angles: float ``[..., n]`` with ``n = len(order)`` (1 to 3 angles; repeated axes allowed).
        order: axis letters, e.g. ``"ZXY"``.
        degrees: angles in degrees instead of radians.
    Returns:
        float ``[..., 3, 3]``.
    """
    order = order.upper()
    if not 1 <= len(order) <= 3 or any(a not in "XYZ" for a in order):
        raise ValueError(f"euler_to_matrix(): order must be 1 to 3 letters of 'XYZ', got {order!r}")
    _check_last("euler_to_matrix()", "angles", angles, len(order))
    return roma.euler_to_rotmat(order, angles, degrees=degrees)  # upper case: intrinsic


def align_vectors(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The minimal rotation matrix ``[..., 3, 3]`` turning direction ``a [..., 3]`` onto ``b [..., 3]``.

    Rotation about ``a × b`` by the angle between them (a swing, no twist). Antiparallel inputs
    turn by π about an axis perpendicular to ``a``.
    """
    _check_last("align_vectors()", "a", a, 3)
    _check_last("align_vectors()", "b", b, 3)
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    axis = torch.cross(a, b, dim=-1)
    s = axis.norm(dim=-1, keepdim=True)
    c = (a * b).sum(-1, keepdim=True)
    angle = torch.atan2(s, c)
    # antiparallel: any axis perpendicular to a
    helper = torch.where(a[..., :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype, device=a.device), torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype, device=a.device))
    perp = torch.cross(a, helper, dim=-1)
    perp = perp / perp.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    unit = torch.where(s > 1e-9, axis / s.clamp_min(1e-12), perp)
    return rotvec_to_matrix(unit * angle)
