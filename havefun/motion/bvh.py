"""BVH motion capture files: parsing, forward kinematics, and retargeting to the Anny (or SMPL-X) rig.

**Parsing** (:func:`parse_bvh`, :func:`load_bvh`): the HIERARCHY (ROOT / JOINT / End Site blocks
with OFFSET and CHANNELS, channels in any order and number: ``Xposition Yposition Zposition
Xrotation Yrotation Zrotation``, case-insensitive) and the MOTION block (``Frames:``,
``Frame Time:``, one line of values per frame). Rotation channels are Euler angles in degrees,
composed in the order listed (``Zrotation Xrotation Yrotation`` -> ``R = Rz Rx Ry``, the BVH
convention). Position channels are absolute local positions (they replace the joint's OFFSET
components, as Blender reads them); only the root's are used for retargeting. Every problem raises
:class:`BVHError` naming the line, the joint, the channel or the frame.

**Retargeting** (:func:`retarget_bvh`, :func:`load_bvh_motion`): a :class:`JointMap` pairs BVH
joints with Anny bones by name (maps for the CMU and Mixamo namings ship as ``JOINT_MAPS``;
``"auto"`` picks the best match). Rotations are transferred as **world-space deltas relative to
each skeleton's rest orientation**:

* the BVH rest pose is its zero-rotation pose (the OFFSETs, usually a T-pose), so the world
  rotation of BVH joint ``a`` at frame ``t``, ``Δ_a(t) = G_a(t)`` (product of the local rotations
  down the chain), is already a delta from rest, expressed in world axes (turned into our axes by
  ``axes``: +Y up, facing +Z);
* Anny's rest pose differs (an A-pose): for each mapped limb bone ``b`` a rest alignment ``C_b``
  is the minimal rotation turning Anny's rest bone direction (from the bone's head to the head of
  the next mapped bone) onto the BVH rest direction of the same segment. Trunk joints (hips,
  spine, neck, head) are not aligned (``C_b = I``): both rigs stand upright, and aligning Anny's
  S-shaped spine to a mocap rig's straight one would only stiffen it;
* the world rotation of Anny bone ``b`` is ``Q_b(t) = Δ_a(t) · C_b``; unmapped Anny bones follow
  their parent (``Q_b = Q_parent``, zero local rotation), and the pose (axis-angle in the rest
  world axes, carried by the parent, docs/BODY_MODELS.md) is ``D_b = Q_parent(b)^T Q_b``.

So a BVH in its rest pose puts Anny in the BVH's rest pose (limbs), and every mapped limb segment
of Anny points exactly where the BVH segment points, in every frame. The root translation is the
BVH root's displacement from the first frame (or from its rest OFFSET), scaled by the ratio of the
leg lengths (hip-knee-ankle) of the two skeletons, so the feet travel the right distance for
Anny's size.

The joint maps name Anny bones; a rig with reference aliases (SMPL-X, ``model.bone_aliases``)
resolves them to its own joints (``upperarm01.L`` -> ``left_shoulder``), and map entries it has no
counterpart for (``neck03``, ``pelvis.L``) drive nothing.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
import torch

from havefun.motion.motion import Motion
from havefun.motion.rotations import align_vectors, euler_to_matrix, matrix_to_rotvec

__all__ = [
    "BVHError",
    "BVHJoint",
    "BVH",
    "parse_bvh",
    "load_bvh",
    "JointMap",
    "CMU_MAP",
    "MIXAMO_MAP",
    "JOINT_MAPS",
    "select_joint_map",
    "retarget_bvh",
    "load_bvh_motion",
]

log = logging.getLogger(__name__)

CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANON = {c.lower(): c for c in CHANNELS}


class BVHError(ValueError):
    """A malformed BVH file, or one that does not fit the joint map."""


@dataclass
class BVHJoint:
    """One joint of the BVH hierarchy.

    Attributes:
        name: joint name as in the file; parent: index of the parent joint (-1 for the root).
        offset: float64 ``[3]`` rest offset from the parent (file units).
        channels: channel names, canonical spelling, in file order.
        end_site: offset ``[3]`` of an ``End Site`` child, or None.
        line: line number of its ROOT/JOINT keyword.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_site: Optional[np.ndarray] = None
    line: int = 0


@dataclass
class BVH:
    """A parsed BVH file: ``joints`` (parents before children), ``frame_time`` (s) and
    ``values`` float64 ``[N, C]`` (C = total channels, in joint then channel order)."""

    joints: list[BVHJoint]
    frame_time: float
    values: np.ndarray
    source: str = "<string>"
    _offsets: list[int] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self._offsets, c = [], 0
        for j in self.joints:
            self._offsets.append(c)
            c += len(j.channels)
        if self.values.ndim != 2 or self.values.shape[1] != c:
            raise BVHError(f"{self.source}: motion values must be [frames, {c}], got {self.values.shape}")

    # ------------------------------------------------------------------ sizes
    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> list[int]:
        return [j.parent for j in self.joints]

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BVHError(f"{self.source}: no joint named {name!r}; joints are {self.names}") from None

    def channel_values(self, joint: int, channel: str) -> Optional[np.ndarray]:
        """``[N]`` values of one channel of one joint, or None if the joint lacks it."""
        j = self.joints[joint]
        if channel not in j.channels:
            return None
        return self.values[:, self._offsets[joint] + j.channels.index(channel)]

    # ------------------------------------------------------------------ kinematics
    def local_rotations(self) -> np.ndarray:
        """float64 ``[N, J, 3, 3]`` local rotation of every joint (identity without rotation channels)."""
        N, J = self.num_frames, len(self.joints)
        out = np.tile(np.eye(3), (N, J, 1, 1))
        for ji, j in enumerate(self.joints):
            rot = [(k, c[0]) for k, c in enumerate(j.channels) if c.endswith("rotation")]
            if not rot:
                continue
            cols = [self._offsets[ji] + k for k, _ in rot]
            order = "".join(a for _, a in rot)
            ang = torch.from_numpy(self.values[:, cols])
            out[:, ji] = euler_to_matrix(ang, order, degrees=True).numpy()
        return out

    def local_translations(self) -> np.ndarray:
        """float64 ``[N, J, 3]``: each joint's OFFSET, with position channels replacing components."""
        N = self.num_frames
        out = np.tile(np.stack([j.offset for j in self.joints])[None], (N, 1, 1)).astype(np.float64)
        for ji, j in enumerate(self.joints):
            for axis, ch in enumerate(("Xposition", "Yposition", "Zposition")):
                v = self.channel_values(ji, ch)
                if v is not None:
                    out[:, ji, axis] = v
        return out

    def global_rotations(self) -> np.ndarray:
        """float64 ``[N, J, 3, 3]`` world rotation of each joint (= its delta from the rest pose)."""
        loc = self.local_rotations()
        out = np.empty_like(loc)
        for ji, j in enumerate(self.joints):
            out[:, ji] = loc[:, ji] if j.parent < 0 else out[:, j.parent] @ loc[:, ji]
        return out

    def global_positions(self) -> np.ndarray:
        """float64 ``[N, J, 3]`` world joint positions (forward kinematics, file units)."""
        loc_r, loc_t = self.local_rotations(), self.local_translations()
        rot, pos = np.empty_like(loc_r), np.empty_like(loc_t)
        for ji, j in enumerate(self.joints):
            if j.parent < 0:
                rot[:, ji], pos[:, ji] = loc_r[:, ji], loc_t[:, ji]
            else:
                p = j.parent
                rot[:, ji] = rot[:, p] @ loc_r[:, ji]
                pos[:, ji] = pos[:, p] + np.einsum("nij,nj->ni", rot[:, p], loc_t[:, ji])
        return pos

    def rest_positions(self) -> np.ndarray:
        """float64 ``[J, 3]`` joint positions of the rest (zero-rotation, OFFSET) pose."""
        out = np.zeros((len(self.joints), 3))
        for ji, j in enumerate(self.joints):
            out[ji] = j.offset if j.parent < 0 else out[j.parent] + j.offset
        return out

    # ------------------------------------------------------------------ writing
    def to_text(self) -> str:
        """The file as BVH text (the hierarchy and every frame)."""
        kids: dict[int, list[int]] = {}
        for ji, j in enumerate(self.joints):
            kids.setdefault(j.parent, []).append(ji)
        lines = ["HIERARCHY"]

        def emit(ji: int, depth: int) -> None:
            j, ind = self.joints[ji], "\t" * depth
            lines.append(f"{ind}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
            lines.append(f"{ind}{{")
            lines.append(f"{ind}\tOFFSET {' '.join(f'{v:.6f}' for v in j.offset)}")
            lines.append(f"{ind}\tCHANNELS {len(j.channels)} {' '.join(j.channels)}".rstrip())
            for c in kids.get(ji, []):
                emit(c, depth + 1)
            if j.end_site is not None:
                lines.extend([f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {' '.join(f'{v:.6f}' for v in j.end_site)}", f"{ind}\t}}"])
            lines.append(f"{ind}}}")

        for r in kids.get(-1, []):
            emit(r, 0)
        lines += ["MOTION", f"Frames: {self.num_frames}", f"Frame Time: {self.frame_time:.8f}"]
        lines += [" ".join(f"{v:.6f}" for v in row) for row in self.values]
        return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------ parsing
def _is_number(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def parse_bvh(text: str, source: str = "<string>") -> BVH:
    """Parse BVH ``text``; ``source`` names it in error messages. Raises :class:`BVHError`."""
    if not isinstance(text, str):
        raise TypeError(f"parse_bvh(): text must be a str, got {type(text).__name__}")
    lines = text.splitlines()
    toks: list[tuple[str, int]] = []
    motion_line = None
    for ln, line in enumerate(lines, 1):
        words = line.replace("{", " { ").replace("}", " } ").split()
        if words and words[0].upper() == "MOTION":
            motion_line = ln
            break
        toks += [(w, ln) for w in words]
    pos = 0

    def err(msg: str, ln: Optional[int] = None) -> BVHError:
        ln = ln if ln is not None else (toks[pos][1] if pos < len(toks) else len(lines))
        return BVHError(f"{source}: line {ln}: {msg}")

    def take(expect: Optional[str] = None) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            raise err(f"unexpected end of the HIERARCHY section{f' (expected {expect!r})' if expect else ''}")
        t = toks[pos]
        if expect is not None and t[0].upper() != expect.upper():
            raise err(f"expected {expect!r}, got {t[0]!r}", t[1])
        pos += 1
        return t

    def numbers(n: int, what: str, joint: str) -> np.ndarray:
        vals = []
        for _ in range(n):
            t, ln = take()
            if not _is_number(t):
                raise err(f"joint {joint!r}: {what} needs {n} numbers, got {t!r}", ln)
            vals.append(float(t))
        v = np.array(vals, dtype=np.float64)
        if not np.isfinite(v).all():
            raise err(f"joint {joint!r}: {what} has a non-finite value {vals}")
        return v

    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise err("a BVH file starts with HIERARCHY", toks[0][1] if toks else 1)
    take("HIERARCHY")
    joints: list[BVHJoint] = []

    def parse_joint(parent: int, keyword_line: int) -> None:
        nonlocal pos
        name_toks = []
        while pos < len(toks) and toks[pos][1] == keyword_line and toks[pos][0] != "{":
            name_toks.append(take()[0])
        if not name_toks:
            raise err("ROOT/JOINT needs a name", keyword_line)
        name = " ".join(name_toks)
        if any(j.name == name for j in joints):
            raise err(f"duplicate joint name {name!r}", keyword_line)
        take("{")
        take("OFFSET")
        offset = numbers(3, "OFFSET", name)
        t, ln = take("CHANNELS")
        t, ln = take()
        if not t.isdigit():
            raise err(f"joint {name!r}: CHANNELS needs a channel count, got {t!r}", ln)
        n = int(t)
        channels = []
        for _ in range(n):
            c, cln = take()
            if c.lower() not in _CANON:
                raise err(
                    f"joint {name!r}: unknown channel {c!r} (expected {n} of {', '.join(CHANNELS)})", cln
                )
            channels.append(_CANON[c.lower()])
        if len(set(channels)) != len(channels):
            raise err(f"joint {name!r}: repeated channel in {channels}", ln)
        me = len(joints)
        joints.append(BVHJoint(name=name, parent=parent, offset=offset, channels=channels, line=keyword_line))
        while True:
            t, ln = take()
            tu = t.upper()
            if tu == "}":
                return
            if tu == "JOINT":
                parse_joint(me, ln)
            elif tu == "END":
                take("Site")
                take("{")
                take("OFFSET")
                joints[me].end_site = numbers(3, "End Site OFFSET", name)
                take("}")
            else:
                raise err(f"joint {name!r}: expected JOINT, End Site or '}}', got {t!r}", ln)

    t, ln = take("ROOT")
    parse_joint(-1, ln)
    if pos < len(toks):
        raise err(f"unexpected {toks[pos][0]!r} after the root joint (one ROOT per file is supported)")
    if motion_line is None:
        raise BVHError(f"{source}: no MOTION section")
    n_ch = sum(len(j.channels) for j in joints)

    # MOTION
    rest = [(ln, lines[ln - 1].strip()) for ln in range(motion_line + 1, len(lines) + 1)]
    rest = [(ln, s) for ln, s in rest if s]
    if len(rest) < 2:
        raise BVHError(f"{source}: line {motion_line}: MOTION needs 'Frames:' and 'Frame Time:' lines")
    (ln_f, s_f), (ln_t, s_t) = rest[0], rest[1]
    m = re.fullmatch(r"frames\s*:?\s*(\S+)", s_f, flags=re.IGNORECASE)
    if not m or not m.group(1).isdigit():
        raise BVHError(f"{source}: line {ln_f}: expected 'Frames: <count>', got {s_f!r}")
    n_frames = int(m.group(1))
    m = re.fullmatch(r"frame\s+time\s*:?\s*(\S+)", s_t, flags=re.IGNORECASE)
    if not m or not _is_number(m.group(1)) or not (float(m.group(1)) > 0 and math.isfinite(float(m.group(1)))):
        raise BVHError(f"{source}: line {ln_t}: expected 'Frame Time: <seconds > 0>', got {s_t!r}")
    frame_time = float(m.group(1))
    frame_lines = rest[2:]
    if len(frame_lines) != n_frames:
        raise BVHError(f"{source}: 'Frames: {n_frames}' (line {ln_f}) but the file has {len(frame_lines)} frame lines")
    if n_frames == 0:
        raise BVHError(f"{source}: the file has no frames")
    owner = [(j.name, c) for j in joints for c in j.channels]
    values = np.empty((n_frames, n_ch), dtype=np.float64)
    for f, (ln, s) in enumerate(frame_lines):
        words = s.split()
        if len(words) != n_ch:
            raise BVHError(
                f"{source}: frame {f} (line {ln}): expected {n_ch} values ({len(joints)} joints' channels), got {len(words)}"
            )
        try:
            row = [float(w) for w in words]
        except ValueError:
            bad = next(k for k, w in enumerate(words) if not _is_number(w))
            raise BVHError(
                f"{source}: frame {f} (line {ln}): value {words[bad]!r} of joint {owner[bad][0]!r} channel {owner[bad][1]!r} is not a number"
            ) from None
        values[f] = row
        if not np.isfinite(values[f]).all():
            bad = int(np.nonzero(~np.isfinite(values[f]))[0][0])
            raise BVHError(
                f"{source}: frame {f} (line {ln}): joint {owner[bad][0]!r} channel {owner[bad][1]!r} is {words[bad]} (NaN/Inf)"
            )
    return BVH(joints=joints, frame_time=frame_time, values=values, source=source)


def load_bvh(path) -> BVH:
    """Read and parse the BVH file at ``path``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_bvh(): no such file {path}")
    return parse_bvh(path.read_text(encoding="utf-8", errors="replace"), source=str(path))


# ------------------------------------------------------------------------------------------ joint maps
@dataclass(frozen=True)
class JointMap:
    """Pairs BVH joint names with Anny bones.

    Attributes:
        name: the map's name.
        bones: ``{bvh_joint: (anny_bone, ...)}`` (one BVH joint may drive several Anny bones, e.g.
            all five toes).
        optional: BVH joints that may be missing from a file (fingers, toes, extra neck joints).
        unaligned: BVH joints whose rest orientation is not aligned to Anny's (the trunk; the BVH
            root never is); see the module docstring.
        markers: joint names (or a ``prefix:`` namespace) typical of this naming, used by
            ``joint_map="auto"`` to tell similar namings apart.
    Names are matched case-insensitively, after removing a namespace prefix (``mixamorig:Hips``).
    """

    name: str
    bones: dict
    optional: frozenset = frozenset()
    unaligned: frozenset = frozenset()
    markers: frozenset = frozenset()

    @staticmethod
    def from_dict(mapping: dict, name: str = "custom", optional=(), unaligned=()) -> "JointMap":
        bones = {k: (v,) if isinstance(v, str) else tuple(v) for k, v in mapping.items()}
        return JointMap(name, bones, frozenset(optional), frozenset(unaligned))


def _side_map(side_l: str, side_r: str, pairs: dict) -> dict:
    out = {}
    for k, v in pairs.items():
        vs = (v,) if isinstance(v, str) else tuple(v)
        for bvh_side, anny_side in ((side_l, "L"), (side_r, "R")):
            out[k.replace("{S}", bvh_side).replace("{s}", bvh_side[0])] = tuple(b.replace("{A}", anny_side) for b in vs)
    return out


_TOES = tuple(f"toe{i}-1.{{A}}" for i in range(1, 6))
_TRUNK = {"Hips": ("root",), "Neck": ("neck01",), "Head": ("head",)}
# the limbs both mocap skeletons name alike ({S}: the BVH side prefix, {A}: Anny's side suffix)
_LIMBS = {
    "{S}Shoulder": "clavicle.{A}",
    "{S}Arm": "upperarm01.{A}",
    "{S}ForeArm": "lowerarm01.{A}",
    "{S}Hand": "wrist.{A}",
    "{S}UpLeg": "upperleg01.{A}",
    "{S}Leg": "lowerleg01.{A}",
    "{S}Foot": "foot.{A}",
    "{S}ToeBase": _TOES,
}

CMU_MAP = JointMap(
    "cmu",
    {
        **_TRUNK,
        "LowerBack": ("spine04",),
        "Spine": ("spine02",),
        "Spine1": ("spine01",),
        "Neck1": ("neck03",),
        **_side_map(
            "Left",
            "Right",
            _LIMBS,
        ),
        "LHipJoint": ("pelvis.L",),
        "RHipJoint": ("pelvis.R",),
        "LThumb": ("finger1-1.L",),
        "RThumb": ("finger1-1.R",),
    },
    optional=frozenset({"Neck1", "LHipJoint", "RHipJoint", "LThumb", "RThumb", "LeftToeBase", "RightToeBase", "LowerBack", "Spine1"}),
    unaligned=frozenset({"Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LHipJoint", "RHipJoint"}),
    markers=frozenset({"LowerBack", "LHipJoint", "RHipJoint", "Neck1", "LThumb", "RThumb", "LeftFingerBase"}),
)

_MIXAMO_FINGERS = {}
for _f, _n in enumerate(("Thumb", "Index", "Middle", "Ring", "Pinky"), 1):
    for _k in (1, 2, 3):
        _MIXAMO_FINGERS[f"{{S}}Hand{_n}{_k}"] = f"finger{_f}-{_k}.{{A}}"

MIXAMO_MAP = JointMap(
    "mixamo",
    {
        **_TRUNK,
        "Spine": ("spine04",),
        "Spine1": ("spine02",),
        "Spine2": ("spine01",),
        **_side_map(
            "Left",
            "Right",
            {**_LIMBS, **_MIXAMO_FINGERS},
        ),
    },
    optional=frozenset(
        {"Spine1", "Spine2", "LeftToeBase", "RightToeBase"}
        | {k.replace("{S}", s) for k in _MIXAMO_FINGERS for s in ("Left", "Right")}
    ),
    unaligned=frozenset({"Hips", "Spine", "Spine1", "Spine2", "Neck", "Head"}),
    markers=frozenset({"mixamorig:", "Spine2", "HeadTop_End", "LeftHandIndex1", "LeftToe_End", "LeftHandThumb1"}),
)

#: the shipped maps ("cmu": CMU mocap / cgspeed BVH naming; "mixamo": Mixamo, with or without the
#: ``mixamorig:`` prefix)
JOINT_MAPS = {"cmu": CMU_MAP, "mixamo": MIXAMO_MAP}


def _norm(name: str) -> str:
    return name.split(":")[-1].split("|")[-1].strip().lower()


def _resolve(bvh: BVH, jmap: JointMap) -> tuple[dict[int, tuple[str, ...]], list[str]]:
    """``({bvh joint index: anny bones}, missing required BVH names)``."""
    by_norm: dict[str, int] = {}
    for i, n in enumerate(bvh.names):
        by_norm.setdefault(_norm(n), i)
    found, missing = {}, []
    for name, bones in jmap.bones.items():
        i = by_norm.get(_norm(name))
        if i is None:
            if name not in jmap.optional:
                missing.append(name)
        else:
            found[i] = bones
    return found, missing


def select_joint_map(bvh: BVH, joint_map: Union[str, JointMap, dict] = "auto") -> JointMap:
    """The :class:`JointMap` to use for ``bvh``: a given map (or a plain ``{bvh: anny}`` dict), a
    shipped map by name, or with ``"auto"`` the shipped map with no missing required joint, then
    the most of its marker joints (names typical of the naming), then the most matched joints."""
    if isinstance(joint_map, JointMap):
        return joint_map
    if isinstance(joint_map, dict):
        return JointMap.from_dict(joint_map)
    if joint_map != "auto":
        if joint_map not in JOINT_MAPS:
            raise ValueError(f"select_joint_map(): unknown joint map {joint_map!r}; choose 'auto', one of {sorted(JOINT_MAPS)}, or pass a JointMap/dict")
        return JOINT_MAPS[joint_map]
    norms = {_norm(n) for n in bvh.names}
    prefixes = {n.split(":")[0].lower() + ":" for n in bvh.names if ":" in n}
    scored = []
    for m in JOINT_MAPS.values():
        found, missing = _resolve(bvh, m)
        marks = sum(1 for k in m.markers if (k.lower() in prefixes if k.endswith(":") else _norm(k) in norms))
        scored.append((len(missing) == 0, marks, len(found), m, missing))
    scored.sort(key=lambda s: s[:3], reverse=True)
    ok, _, _, best, missing = scored[0]
    if not ok:
        raise BVHError(
            f"{bvh.source}: no shipped joint map fits this skeleton; the closest, {best.name!r}, misses joints {missing}. "
            f"The file's joints are {bvh.names}; pass joint_map={{bvh_joint: anny_bone, ...}}"
        )
    return best


# ------------------------------------------------------------------------------------------ retargeting
_AXES = {
    "y_up": np.eye(3),  # BVH +Y up, facing +Z: our frame
    "z_up": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),  # Z up, facing -Y (Blender): Rx(-90°)
}


def _children(parents: Sequence[int], i: int) -> list[int]:
    return [c for c, p in enumerate(parents) if p == i]


def _subtree(parents: Sequence[int], i: int) -> list[int]:
    out, stack = [], [i]
    while stack:
        k = stack.pop(0)
        out.append(k)
        stack += _children(parents, k)
    return out


def _has_side(name: str) -> bool:
    n = _norm(name)
    return n.startswith(("left", "right", "l_", "r_")) or bool(re.match(r"^[lr][A-Z]", name.split(":")[-1])) or n.endswith((".l", ".r", "_l", "_r"))


def _aim_child(bvh: BVH, a: int, mapped: dict[int, tuple[str, ...]]) -> Optional[int]:
    """The child joint of ``a`` that continues its segment (None: use the End Site / no child)."""
    kids = _children(bvh.parents, a)
    if len(kids) <= 1:
        return kids[0] if kids else None
    with_mapped = [c for c in kids if any(k in mapped for k in _subtree(bvh.parents, c))] or kids
    cands = [c for c in with_mapped if "thumb" not in _norm(bvh.names[c])] or with_mapped
    if not _has_side(bvh.names[a]):
        central = [c for c in cands if not _has_side(bvh.names[c])]
        cands = central or cands
    return cands[0]


def _leg_length(points: np.ndarray, idx: Sequence[Optional[int]]) -> Optional[float]:
    if any(i is None for i in idx):
        return None
    return float(sum(np.linalg.norm(points[idx[k + 1]] - points[idx[k]]) for k in range(len(idx) - 1)))


def retarget_bvh(
    bvh: BVH,
    model,
    shape=None,
    *,
    joint_map: Union[str, JointMap, dict] = "auto",
    axes: Union[str, np.ndarray] = "y_up",
    scale: Optional[float] = None,
    origin: str = "first_frame",
    fps: Optional[float] = None,
    name: Optional[str] = None,
) -> Motion:
    """Retarget a parsed BVH to the Anny ``model`` (see the module docstring for the method).

    Args:
        bvh: the parsed file.
        model: the body (or hand) model; shape: the identity's shape ``[S]`` (rest joints, leg length).
        joint_map: ``"auto"``, ``"cmu"``, ``"mixamo"``, a :class:`JointMap` or ``{bvh: anny}``.
        axes: the BVH world frame: ``"y_up"`` (+Y up, facing +Z, ours and most BVH files),
            ``"z_up"`` (+Z up, facing -Y) or a 3×3 matrix taking BVH coordinates to ours.
        scale: factor from BVH units to metres for the root translation (default: Anny's leg
            length over the BVH's, hip-knee-ankle; the skeletons' heights when there are no legs).
        origin: ``"first_frame"`` (the motion starts at Anny's rest position) or ``"rest"`` (root
            displacement measured from the BVH root's rest OFFSET).
        fps: resample to this frame rate (default: the file's, ``1 / Frame Time``).
        name: motion name (default: the file's stem).
    Returns:
        a :class:`Motion` with the model's bones.
    Raises:
        BVHError: a mapped joint is missing from the file, or the map names an Anny bone the model
            lacks.
    """
    fn = "retarget_bvh()"
    jmap = select_joint_map(bvh, joint_map)
    mapped, missing = _resolve(bvh, jmap)
    if missing:
        need = {m: jmap.bones[m] for m in missing}
        raise BVHError(
            f"{bvh.source}: joint map {jmap.name!r} needs BVH joint(s) {missing} (for Anny bones {need}) but the file lacks them; "
            f"its joints are {bvh.names}"
        )
    names = list(model.joint_names)
    # own names and reference (Anny) aliases: the maps name Anny bones, SMPL-X resolves them to its joints
    aidx = model.bone_lookup() if hasattr(model, "bone_lookup") else {n: i for i, n in enumerate(names)}
    aliased = bool(getattr(model, "bone_aliases", None))
    unmatched = []
    for bi, bones in mapped.items():
        for b in bones:
            if b not in aidx:
                if aliased:  # an Anny bone this rig lacks (e.g. SMPL-X has no neck03 or pelvis.L): drives nothing
                    unmatched.append(b)
                    continue
                raise BVHError(
                    f"{fn}: joint map {jmap.name!r} maps BVH joint {bvh.names[bi]!r} to Anny bone {b!r}, which the "
                    f"{getattr(model, 'kind', '?')} model does not have"
                )
    if unmatched:
        log.info("retarget_bvh(): the %s model has no counterpart of the Anny bones %s; their BVH joints drive nothing",
                 getattr(model, "model_id", "?"), sorted(set(unmatched)))
    if isinstance(axes, str):
        if axes not in _AXES:
            raise ValueError(f"{fn}: axes must be one of {sorted(_AXES)} or a 3x3 matrix, got {axes!r}")
        A = _AXES[axes]
    else:
        A = np.asarray(axes, dtype=np.float64)
        if A.shape != (3, 3) or not np.allclose(A @ A.T, np.eye(3), atol=1e-6) or np.linalg.det(A) < 0:
            raise ValueError(f"{fn}: axes must be a 3x3 rotation matrix, got {A.tolist()}")
    if origin not in ("first_frame", "rest"):
        raise ValueError(f"{fn}: origin must be 'first_frame' or 'rest', got {origin!r}")

    sh = None if shape is None else torch.as_tensor(shape, dtype=torch.float32, device=model.device).reshape(1, -1)
    with torch.no_grad():
        h = model.rest_joints(sh)[0].double().cpu().numpy()  # [J, 3]
    bone_axes = getattr(model, "bone_axes", None)
    parents_a = [int(p) for p in model.parents.tolist()]
    rest_b = bvh.rest_positions() @ A.T  # [Jb, 3] our axes, file units

    def is_desc(b: int, anc: int) -> bool:
        while b >= 0:
            if b == anc:
                return True
            b = parents_a[b]
        return False

    # rest alignment C_b of each mapped Anny bone
    align: dict[int, np.ndarray] = {}  # anny bone -> C [3, 3]
    source: dict[int, int] = {}  # anny bone -> bvh joint
    for a, bones in mapped.items():
        for bname in bones:
            if bname not in aidx:
                continue
            b = aidx[bname]
            if source.get(b) == a:  # several reference bones of one rig bone (SMPL-X's toes): once
                continue
            if b in source:
                raise BVHError(f"{fn}: Anny bone {bname!r} is mapped from two BVH joints ({bvh.names[source[b]]!r}, {bvh.names[a]!r})")
            source[b] = a
            if bvh.joints[a].parent < 0 or _norm(bvh.names[a]) in {_norm(u) for u in jmap.unaligned}:  # root / trunk
                align[b] = np.eye(3)
                continue
            c = _aim_child(bvh, a, mapped)
            d_bvh = d_anny = None
            if c is not None:
                d_bvh = rest_b[c] - rest_b[a]
                for k in _subtree(bvh.parents, c):
                    if k in mapped:
                        cands = [aidx[x] for x in mapped[k] if x in aidx and is_desc(aidx[x], b) and aidx[x] != b]
                        if cands:
                            d_anny = h[cands[0]] - h[b]
                        break
            elif bvh.joints[a].end_site is not None:
                d_bvh = A @ bvh.joints[a].end_site
            if d_anny is None and bone_axes is not None:
                d_anny = bone_axes[b, :, 1].double().cpu().numpy()
            if d_bvh is None or d_anny is None or np.linalg.norm(d_bvh) < 1e-9 or np.linalg.norm(d_anny) < 1e-9:
                align[b] = np.eye(3)
            else:
                align[b] = align_vectors(torch.from_numpy(d_anny), torch.from_numpy(d_bvh)).numpy()

    # world deltas of the BVH joints, in our axes
    G = bvh.global_rotations()  # [N, Jb, 3, 3]
    G = A[None, None] @ G @ A.T[None, None]
    N = bvh.num_frames
    Q = np.tile(np.eye(3), (N, len(names), 1, 1))
    D = np.tile(np.eye(3), (N, len(names), 1, 1))
    for b in range(len(names)):
        p = parents_a[b]
        if b in source:
            Q[:, b] = G[:, source[b]] @ align[b]
            D[:, b] = Q[:, b] if p < 0 else np.swapaxes(Q[:, p], -1, -2) @ Q[:, b]
        else:
            Q[:, b] = Q[:, p] if p >= 0 else np.eye(3)
    pose = matrix_to_rotvec(torch.from_numpy(D)).float()

    # root translation
    root = 0
    if not any(bvh.joints[root].channels[k].endswith("position") for k in range(len(bvh.joints[root].channels))):
        transl = torch.zeros(N, 3)
    else:
        if scale is None:
            for side in ("L", "R"):
                chain = [f"upperleg01.{side}", f"lowerleg01.{side}", f"foot.{side}"]
                if all(c in aidx for c in chain):
                    la = _leg_length(h, [aidx[c] for c in chain])
                    lb = _leg_length(rest_b, [source.get(aidx[c]) for c in chain])
                    if la and lb:
                        scale = la / lb
                        break
            if scale is None:
                ends = [rest_b[i] + (A @ j.end_site if j.end_site is not None else 0) for i, j in enumerate(bvh.joints)]
                hb = float(np.ptp(np.concatenate([rest_b, np.stack(ends)])[:, 1]))
                ha = float(np.ptp(h[:, 1]))
                scale = ha / hb if hb > 1e-9 else 1.0
                log.info("retarget_bvh(): no leg chain mapped; root translation scaled by the skeleton heights (%.4g)", scale)
        P = bvh.global_positions()[:, root] @ A.T
        ref = P[0] if origin == "first_frame" else rest_b[root]
        transl = torch.from_numpy((P - ref) * float(scale)).float()
    motion = Motion(name or Path(bvh.source).stem or "bvh", bvh.fps, names, pose, transl)
    if fps is not None and abs(fps - motion.fps) > 1e-9:
        motion = motion.resample(fps)
    return motion


def load_bvh_motion(path, model, shape=None, **kwargs) -> Motion:
    """:func:`load_bvh` then :func:`retarget_bvh` (keyword arguments as there)."""
    return retarget_bvh(load_bvh(path), model, shape, **kwargs)
