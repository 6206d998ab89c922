"""Small BVH files written by the tests: a 3-joint chain and a CMU-like skeleton (T-pose, Y up,
facing +Z, +X = the skeleton's left, units of about 5.6 cm like the CMU conversions)."""

from __future__ import annotations

import numpy as np

# (name, parent, offset, channels); parents before children
CMU_JOINTS = [
    ("Hips", None, (0.0, 0.0, 0.0), "Xposition Yposition Zposition Zrotation Yrotation Xrotation"),
    ("LHipJoint", "Hips", (0.0, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftUpLeg", "LHipJoint", (1.65, -0.35, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftLeg", "LeftUpLeg", (0.15, -7.2, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftFoot", "LeftLeg", (0.1, -7.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftToeBase", "LeftFoot", (0.0, -0.8, 2.2), "Zrotation Yrotation Xrotation"),
    ("RHipJoint", "Hips", (0.0, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightUpLeg", "RHipJoint", (-1.65, -0.35, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightLeg", "RightUpLeg", (-0.15, -7.2, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightFoot", "RightLeg", (-0.1, -7.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightToeBase", "RightFoot", (0.0, -0.8, 2.2), "Zrotation Yrotation Xrotation"),
    ("LowerBack", "Hips", (0.0, 0.4, 0.0), "Zrotation Yrotation Xrotation"),
    ("Spine", "LowerBack", (0.0, 2.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("Spine1", "Spine", (0.0, 2.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("Neck", "Spine1", (0.0, 2.4, 0.0), "Zrotation Yrotation Xrotation"),
    ("Neck1", "Neck", (0.0, 0.8, 0.0), "Zrotation Yrotation Xrotation"),
    ("Head", "Neck1", (0.0, 0.9, 0.2), "Zrotation Yrotation Xrotation"),
    ("LeftShoulder", "Spine1", (0.3, 1.9, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftArm", "LeftShoulder", (2.3, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftForeArm", "LeftArm", (5.0, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftHand", "LeftForeArm", (4.4, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LeftFingerBase", "LeftHand", (0.9, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("LThumb", "LeftHand", (0.5, 0.0, 0.5), "Zrotation Yrotation Xrotation"),
    ("RightShoulder", "Spine1", (-0.3, 1.9, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightArm", "RightShoulder", (-2.3, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightForeArm", "RightArm", (-5.0, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightHand", "RightForeArm", (-4.4, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RightFingerBase", "RightHand", (-0.9, 0.0, 0.0), "Zrotation Yrotation Xrotation"),
    ("RThumb", "RightHand", (-0.5, 0.0, 0.5), "Zrotation Yrotation Xrotation"),
]
END_SITES = {
    "LeftToeBase": (0.0, 0.0, 1.0),
    "RightToeBase": (0.0, 0.0, 1.0),
    "Head": (0.0, 1.8, 0.0),
    "LeftFingerBase": (0.8, 0.0, 0.0),
    "RightFingerBase": (-0.8, 0.0, 0.0),
    "LThumb": (0.6, 0.0, 0.3),
    "RThumb": (-0.6, 0.0, 0.3),
}


def bvh_text(joints, frames: np.ndarray, frame_time: float = 1 / 30, end_sites=None, rename=None) -> str:
    """BVH text of ``joints`` [(name, parent, offset, channels str)] with ``frames`` [N, C]."""
    end_sites = end_sites or {}
    rename = rename or (lambda n: n)
    kids: dict = {}
    for name, parent, _, _ in joints:
        kids.setdefault(parent, []).append(name)
    info = {j[0]: j for j in joints}
    out = ["HIERARCHY"]

    def emit(name, depth):
        _, parent, off, ch = info[name]
        ind = "  " * depth
        out.append(f"{ind}{'ROOT' if parent is None else 'JOINT'} {rename(name)}")
        out.append(f"{ind}{{")
        out.append(f"{ind}  OFFSET {off[0]:.5f} {off[1]:.5f} {off[2]:.5f}")
        out.append(f"{ind}  CHANNELS {len(ch.split())} {ch}")
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name in end_sites:
            e = end_sites[name]
            out.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {e[0]:.5f} {e[1]:.5f} {e[2]:.5f}", f"{ind}  }}"])
        out.append(f"{ind}}}")

    emit(kids[None][0], 0)
    out += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time:.6f}"]
    out += [" ".join(f"{v:.5f}" for v in row) for row in frames]
    return "\n".join(out) + "\n"


def channel_layout(joints) -> list[tuple[str, str]]:
    return [(name, c) for name, _, _, ch in joints for c in ch.split()]


def cmu_frames(n: int, values: dict | None = None, hips_height: float = 16.0) -> np.ndarray:
    """``[n, C]`` frames of the CMU-like skeleton: zeros except ``values[(joint, channel)] = [n]``
    and the hips' height (Yposition)."""
    layout = channel_layout(CMU_JOINTS)
    f = np.zeros((n, len(layout)))
    f[:, layout.index(("Hips", "Yposition"))] = hips_height
    for key, v in (values or {}).items():
        f[:, layout.index(key)] = v
    return f


def cmu_text(n: int = 2, values: dict | None = None, **kw) -> str:
    return bvh_text(CMU_JOINTS, cmu_frames(n, values), end_sites=END_SITES, **kw)
