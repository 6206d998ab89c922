"""Driving a canonical (avatar) mesh with a motion: per frame, linear blend skinning only.

The avatar's drivable mesh is what reconstruction hands over: canonical vertices, faces, skinning
weights ``W`` transferred once from the template, expression blendshapes ``E`` (body), the
parametric model and the identity's shape, and a colour source (a texture-field callable or a UV
texture): :class:`havefun.geometry.drivable.DrivableMesh` (re-exported here), the one object the
avatar, the animate app, the video renderer and the exporters take. Frames are posed by
:func:`havefun.geometry.drivable.pose_mesh`, the avatar's own posing.
"""

from __future__ import annotations

from typing import Optional

import torch

from havefun.body import canonical_to_pose
from havefun.geometry.drivable import DrivableMesh, _desc, evaluate_color_fn, pose_mesh, shape_batch
from havefun.motion.motion import Motion

__all__ = ["DrivableMesh", "drive", "motion_transforms", "evaluate_color_fn"]


def motion_transforms(model, shape, motion: Motion, frames: Optional[slice] = None):
    """Bone transforms ``[T, J, 4, 4]`` carrying the canonical pose to each frame of ``motion``
    (``G(θ_t) G(θ_c)^-1`` with the motion's translation), and the expressions ``[T, K]`` or None."""
    fn = "motion_transforms()"
    pose, transl, expr = motion.for_model(model)
    if frames is not None:
        pose, transl = pose[frames], transl[frames]
        expr = None if expr is None else expr[frames]
    sh = shape_batch(fn, model, shape)
    with torch.no_grad():
        T = canonical_to_pose(model, pose, shape=sh, transl=transl)
    return T, expr


def drive(
    verts: torch.Tensor,
    W: torch.Tensor,
    model,
    shape,
    motion: Motion,
    E: Optional[torch.Tensor] = None,
    *,
    batch_size: int = 32,
) -> torch.Tensor:
    """Pose the canonical mesh for every frame of ``motion`` by LBS (paper Eq. 8).

    ``ṽ_t = Σ_b W_vb T_b(t) (v + E_v ψ_t)``, ``T_b(t) = G_b(θ_t) G_b(θ_c)^-1`` from the model's forward
    kinematics with the identity's ``shape`` and the motion's translation. The skinning
    (``W``, ``E``) is computed once by the caller; this is one matmul per frame batch.

    Args:
        verts: float ``[V, 3]`` canonical-pose vertices (metres), on any device.
        W: float ``[V, J]`` skinning weights (rows sum to 1), same device.
        model: the parametric model (``havefun.body.load_model``), on the same device.
        shape: float ``[S]`` (or ``[1, S]``) identity shape, or None for the model's default.
        motion: the :class:`Motion` (its bones are matched to the model's by name).
        E: optional float ``[V, 3, K]`` expression blendshapes; used when the motion has expressions.
        batch_size: frames per LBS batch (bounds memory: ``batch · V · 12`` floats).
    Returns:
        float32 ``[T, V, 3]`` posed vertices on ``verts.device`` (no gradient).
    """
    fn = "drive()"
    if not isinstance(verts, torch.Tensor) or verts.ndim != 2 or verts.shape[1] != 3 or not verts.is_floating_point():
        raise ValueError(f"{fn}: verts must be a float tensor [V, 3], got {_desc(verts)}")
    n_v = verts.shape[0]
    if not isinstance(W, torch.Tensor) or tuple(W.shape) != (n_v, model.num_joints):
        raise ValueError(f"{fn}: W must be a float tensor [V={n_v}, J={model.num_joints}], got {_desc(W)}")
    if E is not None and (not isinstance(E, torch.Tensor) or E.ndim != 3 or tuple(E.shape[:2]) != (n_v, 3)):
        raise ValueError(f"{fn}: E must be a float tensor [V={n_v}, 3, K], got {_desc(E)}")
    if not isinstance(motion, Motion):
        raise TypeError(f"{fn}: motion must be a havefun.motion.Motion, got {type(motion).__name__}")
    for name, t in (("W", W), ("E", E)):
        if t is not None and t.device != verts.device:
            raise ValueError(f"{fn}: {name} is on {t.device} but verts is on {verts.device}")
    if model.device != verts.device:
        raise ValueError(f"{fn}: the model is on {model.device} but verts is on {verts.device}; use model.to(verts.device)")
    if batch_size < 1:
        raise ValueError(f"{fn}: batch_size must be >= 1, got {batch_size}")
    v = verts.detach().float()
    w = W.detach().float()
    use_e = E is not None and E.shape[2] > 0 and motion.expression is not None
    if use_e and E.shape[2] != model.num_expr:
        raise ValueError(f"{fn}: E has K={E.shape[2]} blendshapes but the model has {model.num_expr} expressions")
    out = torch.empty((motion.num_frames, n_v, 3), dtype=torch.float32, device=verts.device)
    with torch.no_grad():
        for s in range(0, motion.num_frames, batch_size):
            sl = slice(s, min(s + batch_size, motion.num_frames))
            T, expr = motion_transforms(model, shape, motion, sl)
            out[sl] = pose_mesh(v, w, transforms=T, E=E.detach().float() if use_e else None, expression=expr)
    return out
