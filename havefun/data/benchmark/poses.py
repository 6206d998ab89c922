"""Plausible random poses for the benchmark's training images (body and hand).

Poses follow :mod:`havefun.body` (axis-angle per bone in the rest-pose world axes, carried by the
parent). Every articulation is built from anatomical motions whose axes are derived from the rest
skeleton itself (the direction of the bone and a bending direction), so the sampler needs no
hand-tuned per-rig axes: e.g. an elbow flexes about ``d × t`` where ``d`` is the forearm's rest
direction and ``t`` the direction the hand should travel (forwards).

The rotations are composed on the model's canonical pose and its skeleton (the rest pose for Anny,
the A-pose for SMPL-X; :func:`compose_on_canonical`), and bones are named by their reference
(Anny) names, which every backend resolves through ``model.find_bone`` (e.g. ``upperarm01.L`` is
SMPL-X's ``left_shoulder``), so the same samplers pose Anny, SMPL-X and MANO alike.

Ranges are conservative joint limits, and the body samples start from a few archetypes (standing,
walking, reaching, waving, squatting, leaning, arms out, stepping) with jitter, so poses are varied yet plausible and
free of strong self-occlusion, as the paper's benchmark requires.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import roma
import torch

__all__ = ["PoseBuilder", "bone_direction", "bend_axis", "canonical_frames", "compose_on_canonical", "sample_body_pose", "sample_hand_pose", "sample_expression"]

X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])


def _child_of(names: list[str], parents: list[int], b: int) -> int | None:
    kids = [c for c, p in enumerate(parents) if p == b]
    if not kids:
        return None
    # prefer the child continuing the chain (same name stem)
    stem = names[b].rstrip("0123456789.LR-")
    for c in kids:
        if names[c].startswith(stem[:4]):
            return c
    return kids[0]


def bone_direction(joints: np.ndarray, names: list[str], parents: list[int], bone: str) -> np.ndarray:
    """Unit rest direction of ``bone`` (from its head to its child's head)."""
    b = names.index(bone)
    c = _child_of(names, parents, b)
    if c is None:
        p = parents[b]
        d = joints[b] - joints[p]
    else:
        d = joints[c] - joints[b]
    return d / max(np.linalg.norm(d), 1e-9)


def bend_axis(d: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """Rotation axis turning direction ``d`` towards ``toward`` (for a positive angle)."""
    t = toward - d * (d @ toward)
    a = np.cross(d, t)
    n = np.linalg.norm(a)
    if n < 1e-9:
        raise ValueError("bend_axis(): the bending direction is parallel to the bone")
    return a / n


def canonical_frames(model, shape=None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """The skeleton anatomical poses are built on: the model's canonical pose.

    Returns ``(joints [J, 3], A [J, 3, 3] | None, Dc [J, 3, 3] | None)`` (float64): the bone heads in the
    canonical pose, and for a non-zero canonical pose (SMPL-X's A-pose) each bone's accumulated
    canonical rotation ``A_b`` and its canonical pose rotation ``Dc_b`` (None for a zero canonical pose,
    Anny's: the canonical skeleton is the rest skeleton).
    """
    canon = model.canonical_pose().detach().cpu().double().numpy()
    if not np.any(canon):
        return model.rest_joints(shape)[0].detach().cpu().double().numpy(), None, None
    with torch.no_grad():
        _, joints = model.bone_transforms(model.canonical_pose()[None], shape=shape)
    parents = [int(p) for p in model.parents.tolist()]
    dc = np.stack([_rotvec_to_matrix(v) for v in canon])
    acc = np.empty_like(dc)
    for b, p in enumerate(parents):
        acc[b] = dc[b] if p < 0 else acc[p] @ dc[b]
    return joints[0].detach().cpu().double().numpy(), acc, dc


def compose_on_canonical(motion_rot: np.ndarray, parents: list[int], acc: np.ndarray | None, dc: np.ndarray | None) -> np.ndarray:
    """Pose rotations ``D [J, 3, 3]`` that apply ``motion_rot`` (rotations in the canonical pose's world
    axes, carried by the posed parent) on top of the canonical pose: ``D_b = A_pᵀ M_b A_p Dc_b``, so
    the posed world rotation of bone ``b`` is ``Gm_b · A_b`` (``Gm`` the motion's own chain). The
    identity for a zero canonical pose (``acc`` None)."""
    if acc is None:
        return motion_rot
    out = np.empty_like(motion_rot)
    for b, p in enumerate(parents):
        a_p = acc[p] if p >= 0 else np.eye(3)
        out[b] = a_p.T @ motion_rot[b] @ a_p @ dc[b]
    return out


class PoseBuilder:
    """Compose anatomical rotations into one pose ``[J, 3]`` of ``model`` (float64 numpy inside): the
    benchmark's pose samplers and the built-in motions (:mod:`havefun.motion.library`) both build
    their poses with it.

    ``rotate(bone, axis, angle)`` turns ``bone`` (and its subtree) about the world axis ``axis`` of
    the canonical pose (carried by the posed parent, the convention of docs/BODY_MODELS.md), composed
    after the rotations already on the bone; the result is composed on the model's canonical pose
    (:func:`havefun.data.benchmark.poses.compose_on_canonical`: the rest pose for Anny, SMPL-X's A-pose).
    Bones are named by the model's names or their reference (Anny) names (``model.find_bone``). ``bend(bone, toward, angle)`` turns the bone's rest
    direction towards ``toward``; ``twist(bone, angle)`` turns about the bone itself.
    """

    def __init__(self, model, shape=None, joints: Optional[np.ndarray] = None):
        self.names = list(model.joint_names)
        self.parents = [int(p) for p in model.parents.tolist()]
        self.lookup = model.bone_lookup() if hasattr(model, "bone_lookup") else {n: i for i, n in enumerate(self.names)}
        canon_joints, self._acc, self._dc = canonical_frames(model, shape)
        self.joints = canon_joints if joints is None else joints
        self.rot = np.tile(np.eye(3), (len(self.names), 1, 1))

    def reset(self) -> "PoseBuilder":
        self.rot[:] = np.eye(3)
        return self

    def has(self, bone: str) -> bool:
        return bone in self.lookup

    def index(self, bone: str) -> int:
        try:
            return self.lookup[bone]
        except KeyError:
            raise ValueError(f"PoseBuilder: the model has no bone {bone!r} (nor an alias of it)") from None

    def dir(self, bone: str) -> np.ndarray:
        return bone_direction(self.joints, self.names, self.parents, self.names[self.index(bone)])

    def head(self, bone: str) -> np.ndarray:
        return self.joints[self.index(bone)]

    def rotate(self, bone: str, axis: np.ndarray, angle: float) -> "PoseBuilder":
        b = self.index(bone)
        axis = np.asarray(axis, dtype=np.float64)
        axis = axis / max(np.linalg.norm(axis), 1e-12)
        r = roma.rotvec_to_rotmat(torch.from_numpy(axis * float(angle))).numpy()
        self.rot[b] = r @ self.rot[b]
        return self

    def bend(self, bone: str, toward: np.ndarray, angle: float, direction: Optional[np.ndarray] = None) -> "PoseBuilder":
        d = self.dir(bone) if direction is None else direction
        return self.rotate(bone, bend_axis(d, np.asarray(toward, dtype=np.float64)), angle)

    def twist(self, bone: str, angle: float) -> "PoseBuilder":
        """Turn about the bone's own direction, applied before its other rotations (so a twist bone
        folded into its parent by an alias, as SMPL-X's forearm twist, still twists the limb)."""
        b = self.index(bone)
        r = roma.rotvec_to_rotmat(torch.from_numpy(self.dir(bone) * float(angle))).numpy()
        self.rot[b] = self.rot[b] @ r
        return self

    def pose(self) -> torch.Tensor:
        """float32 ``[J, 3]`` axis-angle (the rotations composed on the canonical pose)."""
        return roma.rotmat_to_rotvec(torch.from_numpy(compose_on_canonical(self.rot, self.parents, self._acc, self._dc))).float()


def _rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    """float64 ``[3] -> [3, 3]`` (numpy in and out; ``roma.rotvec_to_rotmat``)."""
    return roma.rotvec_to_rotmat(torch.from_numpy(np.asarray(v, np.float64))).numpy()


def _matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """float64 ``[3, 3] -> [3]``, angle in ``[0, π]`` (numpy in and out; ``roma.rotmat_to_rotvec``)."""
    return roma.rotmat_to_rotvec(torch.from_numpy(np.asarray(R, np.float64))).numpy()


BODY_ARCHETYPES = ("stand", "walk", "reach", "wave", "squat", "lean", "arms_out", "step")


def sample_body_pose(model, rng: np.random.Generator, shape=None, archetype: str | None = None) -> tuple[torch.Tensor, str]:
    """A plausible random body pose ``[J, 3]`` (and the archetype it came from)."""
    pb = PoseBuilder(model, shape)
    arch = archetype or str(rng.choice(BODY_ARCHETYPES))
    if arch not in BODY_ARCHETYPES:
        raise ValueError(f"sample_body_pose(): unknown archetype {arch!r}; choose from {BODY_ARCHETYPES}")
    u = lambda a, b: float(rng.uniform(a, b))  # noqa: E731

    # arms: raise (abduct, towards +Y), swing forwards (+Z), elbows bend forwards/up
    arm = {}
    for side in ("L", "R"):
        arm[side] = [u(-0.35, 0.25), u(-0.2, 0.35), u(0.05, 0.5), u(-0.3, 0.3)]  # up, fwd, elbow, twist
    if arch == "walk" or arch == "step":
        s = u(0.25, 0.45)
        arm["L"][1], arm["R"][1] = s, -s * 0.8
    elif arch == "reach":
        side = "L" if rng.uniform() < 0.5 else "R"
        arm[side][0], arm[side][1], arm[side][2] = u(0.4, 1.0), u(0.5, 1.0), u(0.0, 0.3)
    elif arch == "wave":
        side = "L" if rng.uniform() < 0.5 else "R"
        arm[side][0], arm[side][1], arm[side][2] = u(0.7, 1.1), u(0.0, 0.3), u(1.2, 1.8)
    elif arch == "arms_out":
        for side in ("L", "R"):
            arm[side][0], arm[side][1], arm[side][2] = u(0.5, 0.85), u(-0.1, 0.3), u(0.0, 0.4)
    for side in ("L", "R"):
        up, fwd, elbow, twist = arm[side]
        pb.bend(f"upperarm01.{side}", Y, up)
        pb.bend(f"upperarm01.{side}", Z, fwd)
        pb.twist(f"upperarm02.{side}", twist)
        pb.bend(f"lowerarm01.{side}", Z + 0.3 * Y, elbow)
        pb.bend(f"wrist.{side}", Z, u(-0.3, 0.3))

    # legs: hips flex forwards (+Z), knees bend backwards (-Z), a little abduction
    legs = {s: [u(-0.1, 0.15), u(0.0, 0.15), u(0.0, 0.15)] for s in ("L", "R")}  # flex, knee, abduct
    if arch == "walk":
        s = u(0.3, 0.5)
        legs["L"][0], legs["R"][0] = s, -0.6 * s
        legs["L"][1], legs["R"][1] = u(0.05, 0.2), u(0.3, 0.6)
    elif arch == "step":
        side = "L" if rng.uniform() < 0.5 else "R"
        legs[side][0], legs[side][1] = u(0.6, 1.0), u(0.7, 1.1)
    elif arch == "squat":
        for side in ("L", "R"):
            legs[side][0], legs[side][1], legs[side][2] = u(0.6, 0.9), u(1.0, 1.4), u(0.1, 0.3)
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        flex, knee, abd = legs[side]
        pb.bend(f"upperleg01.{side}", Z, flex)
        pb.bend(f"upperleg01.{side}", np.array([sgn, 0.0, 0.0]), abd)
        pb.bend(f"lowerleg01.{side}", -Z, knee)
        pb.bend(f"foot.{side}", -Y, u(-0.1, 0.1) + 0.5 * knee - 0.5 * max(flex, 0.0) * (arch == "squat"))

    # torso and head
    lean = u(0.25, 0.45) if arch == "lean" else u(-0.05, 0.12)
    if arch == "squat":
        lean = u(0.3, 0.5)
    side_bend, twist = u(-0.12, 0.12), u(-0.3, 0.3)
    for bone in ("spine03", "spine02", "spine01"):
        if pb.has(bone):
            pb.rotate(bone, X, lean / 3)
            pb.rotate(bone, Z, side_bend / 3)
            pb.rotate(bone, Y, twist / 3)
    yaw, pitch, roll = u(-0.5, 0.5), u(-0.25, 0.3), u(-0.15, 0.15)
    for bone, share in (("neck01", 0.5), ("head", 0.5)):
        pb.rotate(bone, Y, yaw * share)
        pb.rotate(bone, X, pitch * share)
        pb.rotate(bone, Z, roll * share)
    return pb.pose(), arch


def sample_hand_pose(model, rng: np.random.Generator, palm_dir: torch.Tensor, shape=None) -> torch.Tensor:
    """A plausible hand pose ``[J, 3]``: finger curls and spreads, thumb motion, no strong self-occlusion.

    ``palm_dir [3]``: the direction the palm of the canonical hand faces (fingers curl towards it).
    Wrist turns come from the root rotation and the camera, which the caller samples.
    """
    pb = PoseBuilder(model, shape)
    palm = palm_dir.detach().cpu().double().numpy()
    u = lambda a, b: float(rng.uniform(a, b))  # noqa: E731
    style = str(rng.choice(["open", "relaxed", "point", "spread", "half"]))
    for f in range(1, 6):
        bones = [f"finger{f}-{k}.R" for k in (1, 2, 3)]
        if not all(pb.has(b) for b in bones):
            continue
        if style == "open":
            c = u(0.0, 0.15)
        elif style == "relaxed":
            c = u(0.15, 0.45)
        elif style == "point":
            c = u(0.0, 0.1) if f == 2 else u(0.3, 0.5)
        elif style == "spread":
            c = u(0.0, 0.1)
        else:
            c = u(0.2, 0.45)
        if f == 1:  # thumb: bend the two distal joints, move the base across the palm a little
            pb.bend(bones[1], palm, c * 0.6)
            pb.bend(bones[2], palm, c * 0.7)
            pb.bend(bones[0], palm, u(-0.1, 0.25))
            continue
        spread = (f - 3.5) * (u(0.08, 0.16) if style == "spread" else u(-0.03, 0.05))
        pb.rotate(bones[0], palm / np.linalg.norm(palm), spread)
        for k, amax in zip(bones, (1.2, 1.4, 0.9)):
            pb.bend(k, palm, c * amax)
    # wrist flexion / deviation (about the hand's own axes at the root)
    root = pb.names[0]
    d = pb.dir(root)
    pb.rotate(root, np.cross(palm, d) / max(np.linalg.norm(np.cross(palm, d)), 1e-9), u(-0.35, 0.35))
    pb.rotate(root, palm / np.linalg.norm(palm), u(-0.2, 0.2))
    return pb.pose()


def sample_expression(num_expr: int, rng: np.random.Generator, active: int = 4, scale: float = 0.6) -> torch.Tensor:
    """A sparse random facial expression ``[K]`` in ``[0, scale]`` (a few face units active)."""
    e = np.zeros(num_expr)
    if num_expr:
        idx = rng.choice(num_expr, size=min(active, num_expr), replace=False)
        e[idx] = rng.uniform(0.15, scale, size=len(idx))
    return torch.from_numpy(e).float()
