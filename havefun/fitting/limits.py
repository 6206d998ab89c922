"""Joint limits and the pose prior of the fit (docs/PHOTOS.md, "What is fitted").

Each fitted bone gets a frame built from the rest skeleton itself (as the benchmark's pose sampler
does, :mod:`havefun.data.benchmark.poses`): ``d`` the bone's rest direction, ``h = bend_axis(d, t)`` the hinge
axis that bends it towards an anatomical direction ``t`` (forwards for a hip or a shoulder, backwards
for a knee, towards the palm for a finger), and ``n = h × d``. A bone's axis-angle pose ``θ`` (rest
world axes, the convention of :mod:`havefun.body`) is read in that frame as flexion ``θ·h``, twist
``θ·d`` and abduction ``θ·n``, and each is kept within a range: a squared hinge penalty on what lies
outside. So a knee or an elbow only flexes (the right way), fingers curl towards the palm, and no
bone twists far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from havefun.data.benchmark.poses import bend_axis, bone_direction

__all__ = ["BoneLimits", "body_limits", "hand_limits", "limit_penalty"]

X, Y, Z = np.eye(3)

# bone -> (towards t, flexion lo, hi, |twist| max, |abduction| max), radians
_BODY = {
    "spine05": (Z, -0.3, 0.5, 0.4, 0.3), "spine04": (Z, -0.3, 0.5, 0.4, 0.3), "spine03": (Z, -0.3, 0.5, 0.4, 0.3),
    "spine02": (Z, -0.3, 0.5, 0.4, 0.3), "spine01": (Z, -0.3, 0.5, 0.4, 0.3),
    "neck01": (Z, -0.5, 0.6, 0.7, 0.4), "neck02": (Z, -0.5, 0.6, 0.7, 0.4), "head": (Z, -0.6, 0.7, 0.8, 0.5),
    "clavicle": (Z, -0.35, 0.35, 0.3, 0.4),
    "upperarm01": (Z, -1.2, 2.6, 1.2, 2.4), "lowerarm01": (Z + 0.3 * Y, -0.1, 2.6, 1.4, 0.3),
    "wrist": (Z, -1.2, 1.2, 0.4, 0.6),
    "upperleg01": (Z, -0.6, 2.2, 0.8, 0.9), "lowerleg01": (-Z, -0.1, 2.5, 0.4, 0.15), "foot": (-Y, -0.8, 0.9, 0.4, 0.4),
}  # fmt: skip
_SIDED = ("clavicle", "upperarm01", "lowerarm01", "wrist", "upperleg01", "lowerleg01", "foot")


@dataclass
class BoneLimits:
    """Per fitted bone: index into the model's bones, its frame and ranges (tensors of the fit)."""

    bones: torch.Tensor  # int64 [F]
    frame: torch.Tensor  # float [F, 3, 3]: rows h (flexion), d (twist), n (abduction)
    lo: torch.Tensor  # float [F, 3]: lower bounds of (flexion, twist, abduction)
    hi: torch.Tensor  # float [F, 3]

    def to(self, device) -> "BoneLimits":
        return BoneLimits(self.bones.to(device), self.frame.to(device), self.lo.to(device), self.hi.to(device))


def _build(model, spec: dict[str, tuple], shape=None) -> BoneLimits:
    names = list(model.joint_names)
    parents = [int(p) for p in model.parents.tolist()]
    with torch.no_grad():
        j = model.rest_joints(shape)[0].detach().cpu().double().numpy()
    bones, frames, lo, hi = [], [], [], []
    for name, (t, flo, fhi, tw, ab) in spec.items():
        if name not in names:
            continue
        d = bone_direction(j, names, parents, name)
        try:
            h = bend_axis(d, np.asarray(t, dtype=np.float64))
        except ValueError:  # the bone runs along t: any perpendicular hinge
            h = bend_axis(d, X if abs(d @ X) < 0.9 else Y)
        n = np.cross(h, d)
        bones.append(names.index(name))
        frames.append(np.stack([h, d, n]))
        lo.append([flo, -tw, -ab])
        hi.append([fhi, tw, ab])
    f32 = torch.float32
    return BoneLimits(torch.tensor(bones, dtype=torch.int64), torch.tensor(np.stack(frames), dtype=f32),
                      torch.tensor(lo, dtype=f32), torch.tensor(hi, dtype=f32))


def body_limits(model, shape=None) -> BoneLimits:
    """Limits of the body bones the fit moves: spine, neck, head, clavicles, arms, wrists, legs, feet.

    Fingers, toes, eyes and the twist bones (``*02``) stay in the rest pose (the 33 pose keypoints
    do not see them)."""
    spec = {}
    for name, v in _BODY.items():
        if name in _SIDED:
            for side in ("L", "R"):
                spec[f"{name}.{side}"] = v
        else:
            spec[name] = v
    return _build(model, spec, shape)


def hand_limits(model, shape=None) -> BoneLimits:
    """Limits of the finger bones (the root carries the global rotation and is unlimited).

    Index..pinky: MCP flexion −0.35..1.6 rad, abduction ±0.35; PIP 0..2.0; DIP 0..1.5 (twist ±0.15).
    Thumb: CMC ±0.8 in every direction, MCP −0.3..1.0, IP −0.3..1.4. Flexion is towards the palm (+Z)."""
    palm = Z
    spec = {}
    for f in range(2, 6):
        spec[f"finger{f}-1.R"] = (palm, -0.35, 1.6, 0.15, 0.35)
        spec[f"finger{f}-2.R"] = (palm, -0.1, 2.0, 0.15, 0.1)
        spec[f"finger{f}-3.R"] = (palm, -0.1, 1.5, 0.15, 0.1)
    spec["finger1-1.R"] = (palm, -0.8, 0.8, 0.8, 0.8)
    spec["finger1-2.R"] = (palm, -0.3, 1.0, 0.3, 0.3)
    spec["finger1-3.R"] = (palm, -0.3, 1.4, 0.2, 0.2)
    return _build(model, spec, shape)


def limit_penalty(theta_f3: torch.Tensor, lim: BoneLimits) -> torch.Tensor:
    """Sum of squared excursions outside the ranges, per item: ``theta [B, F, 3] -> [B]``."""
    c = torch.einsum("fij,bfj->bfi", lim.frame, theta_f3)
    over = torch.relu(c - lim.hi) + torch.relu(lim.lo - c)
    return (over**2).sum((1, 2))
