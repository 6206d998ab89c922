"""The map from MediaPipe's 2D keypoints to points of the Anny body / hand (docs/PHOTOS.md).

Each MediaPipe landmark is a point of the posed model: a **joint** (a bone head of the rig, e.g.
``left_elbow -> lowerarm01.L``) or a **surface** point (the mean of a few template vertices, e.g.
the nose tip, the heels), chosen once from the default-shape rest template by geometric rules that
hold for any shape (the topology is fixed). Every keypoint has a weight (its trust in the fit):
joints that MediaPipe and the rig define alike weigh 1, points defined differently (hips: MediaPipe
follows COCO-style hip annotations, the rig the hip joint centres) weigh less.

    kmap = keypoint_map(model, "mediapipe-pose-33")
    kp_b_p_3 = kmap(posed_vertices_b_v_3, posed_joints_b_j_3)   # [B, 33, 3] world points

Pose landmarks (33): face points (nose, eyes, ears, mouth corners) are surface points of the head;
shoulders, elbows, wrists, hips, knees, ankles are the heads of ``upperarm01``, ``lowerarm01``,
``wrist``, ``upperleg01``, ``lowerleg01``, ``foot``; the hand points are knuckles (``finger5-1``,
``finger2-1``, ``finger1-3``); heels and toe tips are foot surface points. Hand landmarks (21): the
wrist, the thumb's ``finger1-1..3`` heads (CMC, MCP, IP), the four fingers' ``finger{2..5}-1..3``
heads (MCP, PIP, DIP), and each fingertip as the farthest surface point along its distal bone.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from havefun.data.photos.landmarks import HAND_LANDMARKS, POSE_LANDMARKS

__all__ = ["KeypointMap", "keypoint_map", "LAYOUTS", "MIRROR_POSE"]

LAYOUTS = {"mediapipe-pose-33": POSE_LANDMARKS, "mediapipe-hand-21": HAND_LANDMARKS}
MIRROR_POSE = tuple(
    POSE_LANDMARKS.index(n.replace("left", "RIGHT").replace("right", "left").replace("RIGHT", "right")) for n in POSE_LANDMARKS
)
"""Index permutation swapping the person's left and right in the pose layout."""

# pose landmark -> joint name (".{L,R}" added from the landmark's side) and weight
_POSE_JOINTS = {
    "shoulder": ("upperarm01", 1.0), "elbow": ("lowerarm01", 1.0), "wrist": ("wrist", 1.0),
    "hip": ("upperleg01", 0.7), "knee": ("lowerleg01", 1.0), "ankle": ("foot", 1.0),
    "pinky": ("finger5-1", 0.3), "index": ("finger2-1", 0.3), "thumb": ("finger1-3", 0.3),
}  # fmt: skip
_HAND_FINGERS = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}
_HAND_JOINT_SUFFIX = {"cmc": 1, "mcp": 2, "ip": 3}  # thumb
_FINGER_SUFFIX = {"mcp": 1, "pip": 2, "dip": 3}


@dataclass
class KeypointMap:
    """Keypoints of a layout as points of the posed model.

    Attributes:
        layout: e.g. ``"mediapipe-pose-33"``.
        names: the P landmark names.
        joint: int64 ``[P, N]`` the joints averaged for a joint keypoint (padded by repeats), or -1
            (all of the row) for a surface point.
        vert_idx: int64 ``[P, M]`` template vertices averaged for surface points (padded by repeats).
        weight: float32 ``[P]`` each keypoint's weight in the fit (0 = unused).
        definition: per keypoint a short human-readable definition (docs, reports).
    """

    layout: str
    names: tuple
    joint: torch.Tensor
    vert_idx: torch.Tensor
    weight: torch.Tensor
    definition: list

    def __call__(self, verts: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """World keypoints ``[B, P, 3]`` from posed ``verts [B, V, 3]`` and ``joints [B, J, 3]``."""
        surf = verts[:, self.vert_idx.to(verts.device)].mean(2)  # [B, P, 3]
        j = self.joint.to(verts.device)
        jt = joints[:, j.clamp_min(0)].mean(2)  # [B, P, 3]
        return torch.where((j[:, 0] >= 0)[None, :, None], jt, surf)

    def to(self, device) -> "KeypointMap":
        return KeypointMap(self.layout, self.names, self.joint.to(device), self.vert_idx.to(device), self.weight.to(device), self.definition)


def _region(model, prefixes, side=None, thr=0.5):
    cols = [b for b, n in enumerate(model.joint_names) if n.startswith(prefixes) and (side is None or n.endswith("." + side))]
    w = model.skin_weights[:, cols].sum(1)
    return torch.nonzero(w > thr).flatten()


def _part(model, name):
    k = model.part_names.index(name)
    return torch.nonzero(model.part_labels == k).flatten()


def _pose_map(model) -> KeypointMap:
    names = model.joint_names
    with torch.no_grad():
        v = model.rest_vertices()[0]
        j = model.rest_joints()[0]
    head = _part(model, "head")
    hv = v[head]
    P = len(POSE_LANDMARKS)
    joint = torch.full((P, 1), -1, dtype=torch.int64)
    verts = [[0]] * P
    weight = torch.ones(P)
    defs = [""] * P

    def surf(i, idx, w, d):
        verts[i] = [int(x) for x in idx]
        weight[i] = w
        defs[i] = d

    nose = head[hv[:, 2].argmax()]
    surf(0, [nose], 0.8, "head surface: most forward vertex (nose tip)")
    eye_idx = {}
    for side, sg, lm in (("L", 1.0, "left"), ("R", -1.0, "right")):
        ef = _part(model, f"eye_front.{side}")
        ev = v[ef]
        centre_d = (ev - ev.mean(0)).norm(dim=1)
        pupil = ef[centre_d.argsort()[:4]]
        eye_idx[side] = pupil
        i = POSE_LANDMARKS.index(f"{lm}_eye")
        surf(i, pupil, 0.6, f"eye_front.{side}: 4 vertices nearest its centre (pupil)")
        inner = ef[(ev[:, 0] * sg).argmin()]
        outer = ef[(ev[:, 0] * sg).argmax()]
        surf(POSE_LANDMARKS.index(f"{lm}_eye_inner"), [inner], 0.3, f"eye_front.{side}: innermost vertex")
        surf(POSE_LANDMARKS.index(f"{lm}_eye_outer"), [outer], 0.3, f"eye_front.{side}: outermost vertex")
        eye_y = float(ev[:, 1].mean())
        band = head[(hv[:, 1] > eye_y - 0.05) & (hv[:, 1] < eye_y + 0.0)]
        ear = band[(v[band, 0] * sg).argmax()]
        surf(POSE_LANDMARKS.index(f"{lm}_ear"), [ear], 0.5, "head surface: outermost vertex 0-5 cm below the eyes (ear)")
    # mouth corners: the vertices the smile units move most, one per side
    if model.num_expr:
        smile = [model.expression_names.index(n) for n in ("mouthSmileLeft", "mouthSmileRight") if n in model.expression_names]
        disp = model.expr_dirs[:, :, smile].norm(dim=1).sum(1) if smile else torch.zeros(model.num_verts)
        for lm, sg in (("left", 1.0), ("right", -1.0)):
            cand = head[(hv[:, 0] * sg) > 0.005]
            corner = cand[disp[cand].argmax()]
            surf(POSE_LANDMARKS.index(f"mouth_{lm}"), [corner], 0.5, "head surface: the vertex mouthSmile* moves most (mouth corner)")
    else:  # pragma: no cover - the Anny body has its face units
        for lm in ("left", "right"):
            weight[POSE_LANDMARKS.index(f"mouth_{lm}")] = 0.0
    for lm, side in (("left", "L"), ("right", "R")):
        for key, (bone, w) in _POSE_JOINTS.items():
            i = POSE_LANDMARKS.index(f"{lm}_{key}")
            joint[i, 0] = names.index(f"{bone}.{side}")
            weight[i] = w
            defs[i] = f"joint {bone}.{side} (bone head)"
        foot = _part(model, f"foot.{side}")
        fv = v[foot]
        low = foot[fv[:, 1] < fv[:, 1].min() + 0.04]
        heel = low[v[low, 2].argmin()]
        toe = foot[fv[:, 2].argmax()]
        surf(POSE_LANDMARKS.index(f"{lm}_heel"), [heel], 0.7, f"foot.{side} surface: rearmost vertex within 4 cm of the sole")
        surf(POSE_LANDMARKS.index(f"{lm}_foot_index"), [toe], 0.7, f"foot.{side} surface: foremost vertex (toe tip)")
    m = max(len(x) for x in verts)
    vi = torch.tensor([x + [x[-1]] * (m - len(x)) for x in verts], dtype=torch.int64)
    return KeypointMap("mediapipe-pose-33", POSE_LANDMARKS, joint, vi, weight, defs)


def _hand_map(model) -> KeypointMap:
    names = model.joint_names
    with torch.no_grad():
        v = model.rest_vertices()[0]
        j = model.rest_joints()[0]
    P = len(HAND_LANDMARKS)
    joint = torch.full((P, 4), -1, dtype=torch.int64)
    verts = [[0]] * P
    weight = torch.ones(P)
    defs = [""] * P
    # MediaPipe's wrist sits at the heel of the palm, ~3 cm distal of the rig's wrist.R head: the
    # carpometacarpal joints, i.e. the mean of the metacarpal bone heads
    joint[0] = torch.tensor([names.index(f"metacarpal{k}.R") for k in (1, 2, 3, 4)])
    defs[0] = "mean of the joints metacarpal1..4.R (bone heads: the base of the palm)"
    for i, lm in enumerate(HAND_LANDMARKS[1:], start=1):
        finger, part = lm.split("_")
        f = _HAND_FINGERS[finger]
        if part == "tip":
            b = names.index(f"finger{f}-3.R")
            dom = torch.nonzero(model.skin_weights[:, b] > 0.5).flatten()
            axis = model.bone_axes[b][:, 1]
            along = (v[dom] - j[b]) @ axis
            tip = dom[along.argsort(descending=True)[:3]]
            verts[i] = [int(x) for x in tip]
            weight[i] = 0.8
            defs[i] = f"finger{f}-3.R surface: the 3 vertices farthest along the bone (fingertip)"
        else:
            k = (_HAND_JOINT_SUFFIX if f == 1 else _FINGER_SUFFIX)[part]
            joint[i] = names.index(f"finger{f}-{k}.R")
            defs[i] = f"joint finger{f}-{k}.R (bone head)"
    m = max(len(x) for x in verts)
    vi = torch.tensor([x + [x[-1]] * (m - len(x)) for x in verts], dtype=torch.int64)
    return KeypointMap("mediapipe-hand-21", HAND_LANDMARKS, joint, vi, weight, defs)


def keypoint_map(model, layout: str) -> KeypointMap:
    """The :class:`KeypointMap` of ``layout`` on ``model`` (a :class:`havefun.body.ParametricModel`).

    Raises:
        ValueError: unknown layout, or a layout of the other kind (pose on the hand model, ...).
    """
    if layout not in LAYOUTS:
        raise ValueError(f"keypoint_map(): layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    want = "body" if layout == "mediapipe-pose-33" else "hand"
    if model.kind != want:
        raise ValueError(f"keypoint_map(): layout {layout!r} needs the {want} model, got the {model.kind} model")
    km = (_pose_map if want == "body" else _hand_map)(model)
    return km.to("cpu")
