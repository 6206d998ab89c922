"""Built-in keyframed motions for the body (walk, wave, squat, turn, talk) and the hand (count, fist,
pinch, spread).

Every motion is a short list of keyframes, each built from anatomical movements whose axes come
from the rest skeleton of the given model and shape (as :mod:`havefun.data.benchmark.poses` does, with its
``bone_direction`` / ``bend_axis``): an elbow flexes about ``d × t`` with ``d`` the forearm's rest
direction and ``t`` the direction the hand should travel, fingers curl towards the palm normal of
the rest hand, and so on. No per-rig hand-tuned axes, so the motions look right on any Anny shape
(and the hand motions drive either the standalone hand model or the body's hands). Bones are
named by their reference (Anny) names and the rotations are composed on the model's canonical
pose, so the same motions drive SMPL-X (from its A-pose; ``talk`` opens SMPL-X's jaw bone, its
expression PCA has no named face units) and MANO.

Keyframes are interpolated with per-bone quaternion slerp and linear translation / expression
(:func:`havefun.motion.interpolate_keyframes`). Body motions are grounded: the global
translation's vertical component keeps the lowest foot joint at its rest height.

>>> body = load_model("body")                               # doctest: +SKIP
>>> walk = builtin_motion("walk", body, fps=30)             # doctest: +SKIP
>>> walk.poses.shape                                        # doctest: +SKIP
torch.Size([61, 104, 3])
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np
import torch

from havefun.data.benchmark.poses import PoseBuilder, bend_axis, bone_direction
from havefun.motion.motion import Motion, interpolate_keyframes

__all__ = [
    "BODY_MOTIONS",
    "HAND_MOTIONS",
    "list_motions",
    "builtin_motion",
    "PoseBuilder",
    "palm_normal",
    "ground_motion",
    "walk",
    "wave",
    "squat",
    "turn",
    "talk",
    "count",
    "fist",
    "pinch",
    "spread",
]

X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])
Z = np.array([0.0, 0.0, 1.0])


def _smooth(x: float) -> float:
    """Smoothstep on [0, 1] (ease in/out)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _sample(model, shape, name, fps, key_times, make_key: Callable[[PoseBuilder, float], Optional[dict]], ground: bool):
    """Build one pose per key time with ``make_key(builder, t)`` (which may return ``{"expression": ...}``)."""
    pb = PoseBuilder(model, shape)
    poses, exprs = [], []
    for t in key_times:
        pb.reset()
        extra = make_key(pb, float(t)) or {}
        poses.append(pb.pose())
        exprs.append(extra.get("expression"))
    poses = torch.stack(poses)
    expr = None
    if any(e is not None for e in exprs) and model.num_expr:
        expr = torch.stack([e if e is not None else torch.zeros(model.num_expr) for e in exprs])
    motion = interpolate_keyframes(
        name,
        torch.as_tensor(key_times, dtype=torch.float64),
        model.joint_names,
        poses,
        fps=fps,
        expression=expr,
        expression_names=model.expression_names if expr is not None else (),
    )
    return ground_motion(motion, model, shape) if ground else motion


# ------------------------------------------------------------------------------------------ helpers
def palm_normal(joints: np.ndarray, names, side: str = "R") -> np.ndarray:
    """Unit normal out of the palm of the ``side`` hand ("R" or "L") of a rest skeleton.

    From the wrist→middle-knuckle direction ``f`` and the pinky→index-knuckle direction ``a``:
    ``a × f`` for a right hand, ``f × a`` for a left one (mirror images). For the hand model this is
    +Z (docs/BODY_MODELS.md); for the body's A-pose, the palms face the thighs. ``names`` is the list
    of bone names, or a ``{name: index}`` lookup (``model.bone_lookup()``, reference names included).
    """
    idx = names if isinstance(names, dict) else {n: i for i, n in enumerate(names)}
    need = [f"wrist.{side}", f"finger3-1.{side}", f"finger2-1.{side}", f"finger5-1.{side}"]
    miss = [n for n in need if n not in idx]
    if miss:
        raise ValueError(f"palm_normal(): the skeleton has no bones {miss}")
    f = joints[idx[need[1]]] - joints[idx[need[0]]]
    a = joints[idx[need[2]]] - joints[idx[need[3]]]
    n = np.cross(a, f) if side == "R" else np.cross(f, a)
    return n / max(np.linalg.norm(n), 1e-12)


def _ref_names(model) -> list[str]:
    return model.reference_names() if hasattr(model, "reference_names") else list(model.joint_names)


def _find(model, name: str) -> Optional[int]:
    if hasattr(model, "find_bone"):
        return model.find_bone(name)
    return model.joint_names.index(name) if name in model.joint_names else None


def ground_motion(motion: Motion, model, shape=None, bones: Optional[list[str]] = None) -> Motion:
    """Set the vertical translation so the lowest of ``bones`` (default: the feet and toes) stays at
    its height in the canonical pose in every frame (feet on the floor, no floating or sinking).
    ``bones`` are own or reference names."""
    if bones is None:
        idx = [b for b, n in enumerate(_ref_names(model)) if n.startswith("foot") or n.startswith("toe")]
    else:
        idx = [i for i in (_find(model, b) for b in bones) if i is not None]
    if not idx:
        return motion
    pose, transl, _ = motion.for_model(model)
    sh = None if shape is None else torch.as_tensor(shape, dtype=torch.float32, device=model.device).reshape(1, -1)
    with torch.no_grad():
        _, posed = model.bone_transforms(pose, shape=sh, transl=torch.zeros_like(transl))
        canon = model.canonical_pose()
        rest = model.rest_joints(sh) if not bool(canon.any()) else model.bone_transforms(canon[None], shape=sh)[1]
    floor_rest = rest[0, idx, 1].min()
    floor = posed[:, idx, 1].min(dim=1).values
    new_t = motion.transl.clone()
    new_t[:, 1] = (floor_rest - floor).cpu()
    return Motion(motion.name, motion.fps, motion.joint_names, motion.poses, new_t, motion.expression, motion.expression_names)


def _expr(model, **values) -> torch.Tensor:
    e = torch.zeros(model.num_expr)
    for k, v in values.items():
        if k in model.expression_names:
            e[model.expression_names.index(k)] = float(v)
    return e


def _require(model, kind: str, fn: str) -> None:
    need = ("upperleg01.L", "upperarm01.R", "spine01", "head")
    if kind == "body" and not all(_find(model, n) is not None for n in need):
        raise ValueError(f"{fn}: needs the body model (bones upperleg01.L, upperarm01.R, spine01, head or their aliases)")


def _hand_side(model, side: Optional[str]) -> str:
    if side is None:
        side = "R" if _find(model, "wrist.R") is not None else "L"
    if side not in ("L", "R") or _find(model, f"wrist.{side}") is None:
        raise ValueError(f"hand motions: side must be 'L' or 'R' with bone wrist.{side} in the model, got {side!r}")
    return side


# ------------------------------------------------------------------------------------------ body
def _arm_down(pb: PoseBuilder, side: str, amount: float) -> None:
    """Lower the arm from the canonical A-pose (towards -Y) by ``amount`` rad."""
    pb.bend(f"upperarm01.{side}", -Y, amount)


def walk(model, shape=None, fps: float = 30.0, cycles: int = 2, period: float = 1.1, stride: float = 0.42) -> Motion:
    """Walking in place: hips flex/extend in antiphase, knees bend in the swing, arms swing
    opposite to the legs, a little pelvis/torso counter-rotation. ``cycles`` gait cycles of
    ``period`` seconds (loops seamlessly), ``stride`` = peak hip flexion (rad)."""
    _require(model, "body", "walk()")
    keys_per_cycle = 12
    times = np.arange(cycles * keys_per_cycle + 1) * (period / keys_per_cycle)

    def key(pb: PoseBuilder, t: float):
        ph = 2 * math.pi * t / period
        for side, sgn in (("L", 1.0), ("R", -1.0)):
            s = math.sin(ph) * sgn  # > 0: this leg forward
            c = math.cos(ph) * sgn
            flex = 0.1 + stride * s
            knee = 0.12 + 0.75 * max(0.0, c) ** 2 + 0.1 * max(0.0, -s)
            pb.bend(f"upperleg01.{side}", Z, flex)
            pb.bend(f"lowerleg01.{side}", -Z, knee)
            pb.bend(f"foot.{side}", -Y, 0.15 * max(0.0, -s) - 0.1 * max(0.0, c))
            # arms: opposite to the leg of the same side
            _arm_down(pb, side, 0.62)
            pb.bend(f"upperarm01.{side}", Z, -0.35 * s)
            pb.bend(f"lowerarm01.{side}", Z + 0.3 * Y, 0.3 + 0.2 * max(0.0, -s))
        for bone in ("spine03", "spine02", "spine01"):
            pb.rotate(bone, Y, -0.05 * math.sin(ph))
            pb.rotate(bone, X, 0.02)
        pb.rotate("root", Y, 0.06 * math.sin(ph))
        pb.rotate("head", X, 0.03 * math.sin(2 * ph))

    return _sample(model, shape, "walk", fps, times, key, ground=True)


def wave(model, shape=None, fps: float = 30.0, waves: int = 3) -> Motion:
    """Raise the right arm, wave the forearm ``waves`` times, lower it. The left arm hangs."""
    _require(model, "body", "wave()")
    rise, w_period = 0.6, 0.5
    times = [0.0, 0.3, rise] + [rise + (k + 0.5) * w_period / 2 for k in range(2 * waves)]
    end = times[-1] + 0.3
    times += [end, end + 0.4]

    def key(pb: PoseBuilder, t: float):
        up = _smooth(t / rise) if t <= end else 1.0 - _smooth((t - end) / 0.4)
        k = 0 if t <= rise or t >= end else int(round((t - rise) / (w_period / 2) - 0.5))
        swing = 0.0 if t <= rise or t >= end else (0.38 if k % 2 == 0 else -0.38)
        _arm_down(pb, "L", 0.55)
        pb.bend("lowerarm01.L", Z + 0.3 * Y, 0.15)
        _arm_down(pb, "R", 0.55 * (1.0 - up))
        pb.bend("upperarm01.R", Y, 0.95 * up)  # upper arm a little above the horizontal
        pb.bend("upperarm01.R", Z, 0.3 * up)
        pb.bend("lowerarm01.R", Y + 0.25 * Z, 1.35 * up)  # forearm up
        pb.rotate("lowerarm01.R", Z, swing * up)
        pb.bend("wrist.R", -X, 0.15 * swing * up)
        pb.rotate("head", Y, -0.15 * up)
        pb.rotate("head", Z, -0.05 * up)
        pb.rotate("spine01", Z, -0.04 * up)

    return _sample(model, shape, "wave", fps, times, key, ground=True)


def squat(model, shape=None, fps: float = 30.0, depth: float = 1.0, repeats: int = 1) -> Motion:
    """Squat down and up (``depth`` 1 = deep squat: hips 1.35 rad, knees 2.0 rad), feet flat on
    the floor, torso leaning forward and arms reaching forward for balance."""
    _require(model, "body", "squat()")
    cycle = 2.4
    phases = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.4]

    times = [c * cycle + p for c in range(repeats) for p in phases[:-1]] + [repeats * cycle]

    def key(pb: PoseBuilder, t: float):
        p = t % cycle if t < repeats * cycle else cycle
        a = _smooth(p / 1.0) if p <= 1.2 else 1.0 - _smooth((p - 1.4) / 1.0)
        a *= depth
        hip, knee = 1.35 * a, 2.0 * a
        for side, sgn in (("L", 1.0), ("R", -1.0)):
            pb.bend(f"upperleg01.{side}", Z, hip)
            pb.bend(f"upperleg01.{side}", np.array([sgn, 0.0, 0.0]), 0.2 * a)
            pb.bend(f"lowerleg01.{side}", -Z, knee)
            pb.bend(f"foot.{side}", -Y, hip - knee)  # dorsiflex: keep the sole level
            _arm_down(pb, side, 0.2 * (1 - a))
            pb.bend(f"upperarm01.{side}", Z, 1.25 * a)
            pb.bend(f"upperarm01.{side}", Y, 0.45 * a)
            pb.bend(f"lowerarm01.{side}", Z + 0.3 * Y, 0.2 * a)
        for bone in ("spine03", "spine02", "spine01"):
            pb.rotate(bone, X, 0.18 * a)
        pb.rotate("neck01", X, -0.2 * a)
        pb.rotate("head", X, -0.15 * a)

    return _sample(model, shape, "squat", fps, times, key, ground=True)


def turn(model, shape=None, fps: float = 30.0, angle: float = 1.4) -> Motion:
    """Turn ``angle`` rad to the left (about +Y), back, to the right, back; the head leads and the
    hips twist in small steps."""
    _require(model, "body", "turn()")
    times = np.linspace(0.0, 4.0, 17)

    def yaw_at(t: float) -> float:
        seg = [(0.0, 0.0), (1.0, 1.0), (1.4, 1.0), (2.0, 0.0), (3.0, -1.0), (3.4, -1.0), (4.0, 0.0)]
        for (t0, y0), (t1, y1) in zip(seg[:-1], seg[1:]):
            if t <= t1:
                return angle * (y0 + (y1 - y0) * _smooth((t - t0) / (t1 - t0)))
        return 0.0

    def key(pb: PoseBuilder, t: float):
        yaw = yaw_at(t)
        lead = yaw_at(min(t + 0.25, 4.0)) - yaw
        pb.rotate("root", Y, yaw)
        pb.rotate("neck01", Y, 0.6 * lead)
        pb.rotate("head", Y, 0.6 * lead)
        step = abs(math.sin(2 * math.pi * t / 0.5)) * min(1.0, abs(lead) * 4)
        for side, sgn in (("L", 1.0), ("R", -1.0)):
            _arm_down(pb, side, 0.55)
            pb.bend(f"lowerarm01.{side}", Z + 0.3 * Y, 0.2)
            ph = 0.0 if (side == "L") == (int(t / 0.25) % 2 == 0) else 1.0
            pb.bend(f"upperleg01.{side}", Z, 0.25 * step * ph)
            pb.bend(f"lowerleg01.{side}", -Z, 0.45 * step * ph)
        pb.rotate("spine02", Y, 0.15 * lead)

    return _sample(model, shape, "turn", fps, times, key, ground=True)


def talk(model, shape=None, fps: float = 30.0, duration: float = 4.0, seed: int = 0) -> Motion:
    """Talking: syllable-rate jaw and lip motion through the 52 face units (jawOpen, mouthFunnel,
    mouthSmile*, ...), blinks, brow raises, head nods and hand gestures. Models without these face
    units but with a ``jaw`` bone (SMPL-X) open the jaw bone instead (about +X, up to 0.35 rad)."""
    _require(model, "body", "talk()")
    rng = np.random.default_rng(seed)
    step = 0.1
    times = np.arange(int(round(duration / step)) + 1) * step
    syll = rng.uniform(0.15, 0.6, size=len(times))
    funnel = rng.uniform(0, 1, size=len(times)) < 0.2
    blinks = [0.9, 2.4, 3.6]

    def key(pb: PoseBuilder, t: float):
        k = int(round(t / step))
        envelope = 0.5 + 0.5 * math.sin(2 * math.pi * t / 1.7) ** 2
        closed = k % 2 == 0 or t < 0.2 or t > duration - 0.2
        jaw = 0.0 if closed else syll[k] * envelope
        blink = max((max(0.0, 1.0 - abs(t - b) / 0.1) for b in blinks), default=0.0)
        e = _expr(
            model,
            jawOpen=jaw,
            mouthFunnel=0.5 * jaw if funnel[k] else 0.0,
            mouthLowerDownLeft=0.4 * jaw,
            mouthLowerDownRight=0.4 * jaw,
            mouthSmileLeft=0.35 + 0.1 * math.sin(t),
            mouthSmileRight=0.35 + 0.1 * math.sin(t + 0.5),
            mouthClose=0.1 if closed else 0.0,
            browInnerUp=0.3 * max(0.0, math.sin(2 * math.pi * t / 2.0)),
            browOuterUpLeft=0.2 * max(0.0, math.sin(2 * math.pi * t / 2.0)),
            browOuterUpRight=0.2 * max(0.0, math.sin(2 * math.pi * t / 2.0)),
            eyeBlinkLeft=blink,
            eyeBlinkRight=blink,
            cheekSquintLeft=0.15,
            cheekSquintRight=0.15,
        )
        if "jawOpen" not in model.expression_names and pb.has("jaw"):
            pb.rotate("jaw", X, 0.35 * jaw / 0.6)
        pb.rotate("neck01", X, 0.05 * math.sin(2 * math.pi * t / 0.9))
        pb.rotate("head", X, 0.06 * math.sin(2 * math.pi * t / 0.9 + 0.4))
        pb.rotate("head", Y, 0.12 * math.sin(2 * math.pi * t / 2.3))
        pb.rotate("head", Z, 0.04 * math.sin(2 * math.pi * t / 3.1))
        g = 0.5 + 0.5 * math.sin(2 * math.pi * t / 1.3)
        for side, ph in (("L", 0.0), ("R", 1.1)):
            gs = 0.5 + 0.5 * math.sin(2 * math.pi * t / 1.3 + ph)
            _arm_down(pb, side, 0.5)
            pb.bend(f"upperarm01.{side}", Z, 0.3 + 0.1 * gs)
            pb.bend(f"lowerarm01.{side}", Y + 0.6 * Z, 0.9 + 0.4 * gs)
            pb.twist(f"lowerarm02.{side}", (0.5 if side == "L" else -0.5) * g)
        return {"expression": e}

    return _sample(model, shape, "talk", fps, times, key, ground=True)


# ------------------------------------------------------------------------------------------ hands
class _Hand:
    """Finger movements of one hand of a model (the hand model, or the body's L/R hand)."""

    def __init__(self, pb: PoseBuilder, side: str):
        self.pb, self.side = pb, side
        self.palm = palm_normal(pb.joints, pb.lookup, side)
        self.knuckle = {f: pb.head(f"finger{f}-1.{side}") for f in range(2, 6)}

    def b(self, f: int, k: int) -> str:
        return f"finger{f}-{k}.{self.side}"

    def curl(self, f: int, amount: float) -> None:
        """Flex finger f (2..5: index..pinky) by ``amount`` (1 = a full fist)."""
        for k, amax in zip((1, 2, 3), (1.45, 1.6, 1.05)):
            self.pb.bend(self.b(f, k), self.palm, amount * amax)

    def spread(self, f: int, angle: float) -> None:
        """Abduct finger f away from the middle finger (f = 3 moves towards the ring finger)."""
        ref = self.knuckle[f] - self.knuckle[3] if f != 3 else self.knuckle[3] - self.knuckle[4]
        self.pb.bend(self.b(f, 1), ref, angle)

    def thumb(self, across: float, bend: float, reach: float = 0.0) -> None:
        """Thumb: ``across`` swings the base towards the palm / little finger (opposition),
        ``bend`` flexes the two distal joints, ``reach`` swings the base towards the fingertips."""
        self.pb.bend(self.b(1, 1), self.palm, across * 0.5)
        self.pb.bend(self.b(1, 1), self.knuckle[5] - self.knuckle[2], across * 0.35)
        if reach:
            self.pb.bend(self.b(1, 1), self.knuckle[3] - self.pb.head(f"wrist.{self.side}"), reach * 0.5)
        self.pb.bend(self.b(1, 2), self.palm, bend * 0.7)
        self.pb.bend(self.b(1, 3), self.palm, bend * 0.9)


def _hand_keys(model, shape, side, name, fps, keys: list[tuple[float, dict]]) -> Motion:
    """``keys`` = [(time, {"curl": [c2..c5], "spread": s, "thumb": (across, bend)}), ...]."""
    side = _hand_side(model, side)
    times = [t for t, _ in keys]
    spec = dict(keys)

    def key(pb: PoseBuilder, t: float):
        h = _Hand(pb, side)
        s = spec[t]
        for f, c in zip(range(2, 6), s.get("curl", (0, 0, 0, 0))):
            h.curl(f, c)
        sp = s.get("spread", 0.0)
        if sp:
            for f, w in zip(range(2, 6), (1.0, 0.1, 0.7, 1.3)):
                h.spread(f, sp * w)
        h.thumb(*s.get("thumb", (0.0, 0.0)))

    return _sample(model, shape, name, fps, times, key, ground=False)


_FIST = {"curl": (1.0, 1.0, 1.0, 1.0), "thumb": (0.9, 0.9)}
_OPEN = {"curl": (0.0, 0.0, 0.0, 0.0), "thumb": (0.0, 0.0)}


def fist(model, shape=None, fps: float = 30.0, side: Optional[str] = None) -> Motion:
    """Open hand → fist → hold → open."""
    return _hand_keys(model, shape, side, "fist", fps, [(0.0, _OPEN), (0.8, _FIST), (1.4, _FIST), (2.2, _OPEN)])


def count(model, shape=None, fps: float = 30.0, side: Optional[str] = None) -> Motion:
    """Counting to five from a fist: index, middle, ring, pinky, then the thumb extend in turn."""
    keys = [(0.0, _FIST), (0.4, _FIST)]
    curls = [1.0, 1.0, 1.0, 1.0]
    t = 0.4
    for f in range(4):
        curls = list(curls)
        curls[f] = 0.0
        t += 0.5
        keys.append((t, {"curl": tuple(curls), "thumb": (0.9, 0.9)}))
        t += 0.25
        keys.append((t, {"curl": tuple(curls), "thumb": (0.9, 0.9)}))
    t += 0.5
    keys.append((t, {"curl": (0, 0, 0, 0), "thumb": (0.0, 0.0), "spread": 0.12}))
    t += 0.5
    keys.append((t, {"curl": (0, 0, 0, 0), "thumb": (0.0, 0.0), "spread": 0.12}))
    return _hand_keys(model, shape, side, "count", fps, keys)


def spread(model, shape=None, fps: float = 30.0, side: Optional[str] = None, angle: float = 0.3) -> Motion:
    """Fingers spread apart (``angle`` rad for the index) and back together, twice."""
    sp = {"curl": (0, 0, 0, 0), "spread": angle, "thumb": (-0.3, 0.0)}
    tog = {"curl": (0.05, 0.05, 0.05, 0.05), "spread": -0.25 * angle, "thumb": (0.1, 0.1)}
    return _hand_keys(model, shape, side, "spread", fps, [(0.0, _OPEN), (0.6, sp), (1.2, tog), (1.8, sp), (2.4, _OPEN)])


def _fingertip(model, pb: PoseBuilder, bone: str, shape=None) -> np.ndarray:
    """Rest position of the tip of a distal phalanx: the vertex bound mostly to ``bone`` that lies
    farthest along the bone's direction."""
    b = pb.index(bone)
    with torch.no_grad():
        verts = model.rest_vertices(shape)[0].double().cpu().numpy()
    w = model.skin_weights[:, b].cpu().numpy()
    sel = verts[w > 0.5]
    if sel.shape[0] == 0:
        p = pb.parents[b]
        return pb.joints[b] + pb.dir(bone) * np.linalg.norm(pb.joints[b] - pb.joints[p])
    return sel[np.argmax((sel - pb.joints[b]) @ pb.dir(bone))]


def _pinch_params(model, shape, side: str, gap: float = 0.008) -> tuple[float, ...]:
    """(index curl, thumb across, thumb bend, thumb reach) bringing the thumb and index fingertips
    to ``gap`` metres apart: a two-round random search over batched forward kinematics."""
    pb = PoseBuilder(model, shape)
    h = _Hand(pb, side)
    bones = [pb.index(f"finger2-3.{side}"), pb.index(f"finger1-3.{side}")]
    tips = [torch.tensor([*_fingertip(model, pb, model.joint_names[b], shape), 1.0], dtype=torch.float64) for b in bones]
    sh = None if shape is None else torch.as_tensor(shape, dtype=torch.float32, device=model.device).reshape(1, -1)
    rng = np.random.default_rng(0)
    lo, hi = np.array([0.2, 0.0, 0.0, -0.6]), np.array([1.0, 1.6, 1.2, 1.0])
    best, best_cost = None, np.inf
    for rnd in range(3):
        cand = rng.uniform(lo, hi, size=(192, 4))
        if best is not None:
            cand[0] = best
        poses = []
        for c, a, b, e in cand:
            pb.reset()
            h.curl(2, c)
            h.thumb(a, b, e)
            poses.append(pb.pose())
        with torch.no_grad():
            T, _ = model.bone_transforms(torch.stack(poses).to(model.device), shape=sh)
        T = T.double().cpu()
        p = [(T[:, bi] @ tip)[:, :3] for bi, tip in zip(bones, tips)]
        cost = ((p[0] - p[1]).norm(dim=-1) - gap).abs().numpy() + 0.01 * cand[:, 0]  # prefer little curl
        k = int(cost.argmin())
        if cost[k] < best_cost:
            best, best_cost = cand[k], float(cost[k])
        span = (hi - lo) * 0.25 ** (rnd + 1)
        lo, hi = np.maximum(best - span, [0.0, -0.2, 0.0, -1.0]), np.minimum(best + span, [1.2, 1.8, 1.4, 1.2])
    return tuple(float(x) for x in best)


def pinch(model, shape=None, fps: float = 30.0, side: Optional[str] = None) -> Motion:
    """Thumb and index fingertips meet (a precision pinch), twice; the other fingers curl a little.

    The pinch pose is found per model and shape by a small search on the fingertip distance
    (fingertips = the mesh vertices at the ends of the distal phalanges).
    """
    side = _hand_side(model, side)
    c, a, b, e = _pinch_params(model, shape, side)
    p = {"curl": (c, 0.25, 0.35, 0.45), "thumb": (a, b, e)}
    half = {"curl": (0.5 * c, 0.15, 0.2, 0.25), "thumb": (0.5 * a, 0.5 * b, 0.5 * e)}
    return _hand_keys(model, shape, side, "pinch", fps, [(0.0, _OPEN), (0.7, p), (1.1, p), (1.6, half), (2.1, p), (2.5, p), (3.2, _OPEN)])


# ------------------------------------------------------------------------------------------ registry
BODY_MOTIONS = {"walk": walk, "wave": wave, "squat": squat, "turn": turn, "talk": talk}
HAND_MOTIONS = {"count": count, "fist": fist, "pinch": pinch, "spread": spread}


def list_motions(kind: str) -> tuple[str, ...]:
    """Names of the built-in motions for ``"body"`` (body and hand motions: the body has hands)
    or ``"hand"``."""
    if kind == "body":
        return tuple(BODY_MOTIONS) + tuple(HAND_MOTIONS)
    if kind == "hand":
        return tuple(HAND_MOTIONS)
    raise ValueError(f"list_motions(): kind must be 'body' or 'hand', got {kind!r}")


def builtin_motion(name: str, model, shape=None, fps: float = 30.0, **kwargs) -> Motion:
    """The built-in motion ``name`` for ``model`` (and identity ``shape`` [S], default shape if None).

    Body motions need the body model; hand motions run on the hand model or on one of the body's
    hands (``side="L"|"R"``, default the right one). Extra keyword arguments go to the motion's
    function (e.g. ``cycles=`` for walk).
    """
    kind = getattr(model, "kind", "body")
    table = {**BODY_MOTIONS, **HAND_MOTIONS} if kind == "body" else HAND_MOTIONS
    if name not in table:
        raise ValueError(f"builtin_motion(): unknown motion {name!r} for the {kind} model; choose from {sorted(table)}")
    if shape is not None:
        shape = torch.as_tensor(shape, dtype=torch.float32, device=model.device).reshape(1, -1)
    return table[name](model, shape, fps=fps, **kwargs)
