"""The built-in motions: valid poses for the model, and each does what its name says."""

import math

import numpy as np
import pytest
import torch

from havefun.motion import BODY_MOTIONS, HAND_MOTIONS, builtin_motion, check_pose_validity, list_motions, palm_normal
from havefun.motion.library import PoseBuilder, _fingertip

FEET = lambda model: [i for i, n in enumerate(model.joint_names) if n.startswith(("foot", "toe"))]  # noqa: E731


@pytest.fixture(scope="module")
def body_motions(body):
    return {n: builtin_motion(n, body) for n in BODY_MOTIONS}


@pytest.fixture(scope="module")
def hand_motions(hand):
    return {n: builtin_motion(n, hand) for n in HAND_MOTIONS}


def _joints(model, motion, shape=None):
    pose, transl, _ = motion.for_model(model)
    with torch.no_grad():
        _, j = model.bone_transforms(pose, shape=shape, transl=transl)
    return j


def _idx(model, name):
    return model.joint_names.index(name)


def test_list_and_errors(body, hand):
    assert set(list_motions("body")) == set(BODY_MOTIONS) | set(HAND_MOTIONS)
    assert list_motions("hand") == tuple(HAND_MOTIONS)
    with pytest.raises(ValueError, match=r"unknown motion 'moonwalk' for the body model; choose from"):
        builtin_motion("moonwalk", body)
    with pytest.raises(ValueError, match="unknown motion 'walk' for the hand model"):
        builtin_motion("walk", hand)
    with pytest.raises(ValueError, match="side must be 'L' or 'R'"):
        builtin_motion("fist", hand, side="L")


@pytest.mark.parametrize("kind", ["body", "hand"])
def test_motions_are_valid_poses(kind, body, hand, body_motions, hand_motions):
    model = body if kind == "body" else hand
    motions = body_motions if kind == "body" else hand_motions
    for name, m in motions.items():
        check_pose_validity(m, model)  # finite, |axis-angle| < pi, bones of the model
        assert m.name == name and m.num_frames >= 30 and m.fps == 30.0
        assert float(m.poses.norm(dim=-1).max()) < math.pi - 0.1
        assert torch.isfinite(m.transl).all()
        assert float(m.poses.abs().max()) > 0.1, f"{name} does not move"
        j = _joints(model, m)
        assert torch.isfinite(j).all()


def test_body_motions_stay_on_the_floor(body, body_motions):
    feet = FEET(body)
    rest_floor = float(body.rest_joints()[0, feet, 1].min())
    for name, m in body_motions.items():
        floor = _joints(body, m)[:, feet, 1].min(dim=1).values
        torch.testing.assert_close(floor, torch.full_like(floor, rest_floor), atol=1e-4, rtol=0, msg=f"{name} floats or sinks")


def test_walk_alternates_and_loops(body, body_motions):
    m = body_motions["walk"]
    torch.testing.assert_close(m.poses[0], m.poses[-1], atol=1e-5, rtol=0)
    j = _joints(body, m)
    fl, fr = _idx(body, "foot.L"), _idx(body, "foot.R")
    quarter = round(1.1 / 4 * m.fps)  # sin(phase) = 1: the left leg forward
    three_q = round(3 * 1.1 / 4 * m.fps)
    assert float(j[quarter, fl, 2] - j[quarter, fr, 2]) > 0.15
    assert float(j[three_q, fr, 2] - j[three_q, fl, 2]) > 0.15
    # arms swing opposite to the legs: the right wrist is forward when the left foot is
    wl, wr = _idx(body, "wrist.L"), _idx(body, "wrist.R")
    assert float(j[quarter, wr, 2] - j[quarter, wl, 2]) > 0.1


def test_wave_raises_and_waves_the_right_hand(body, body_motions):
    m = body_motions["wave"]
    j = _joints(body, m)
    w, sh, head = _idx(body, "wrist.R"), _idx(body, "upperarm01.R"), _idx(body, "head")
    mid = slice(int(0.7 * m.fps), int(1.9 * m.fps))
    assert float(j[mid, w, 1].min() - j[mid, sh, 1].max()) > 0.12  # hand above the shoulder
    assert float(j[mid, w, 0].std()) > 0.02  # waving side to side
    assert float(j[0, w, 1]) < float(j[0, sh, 1])  # starts and ends down
    assert float(j[-1, w, 1]) < float(j[-1, sh, 1])
    wl = _idx(body, "wrist.L")
    assert float(j[:, wl, 1].max()) < float(j[0, sh, 1])  # the left hand stays down


def test_squat_goes_down_and_up(body, body_motions):
    m = body_motions["squat"]
    j = _joints(body, m)
    pelvis = j[:, 0, 1]
    assert float(pelvis[0] - pelvis.min()) > 0.3
    assert abs(float(pelvis[-1] - pelvis[0])) < 1e-4
    # the soles stay level: the feet's world rotation barely tilts their up axis
    pose, transl, _ = m.for_model(body)
    T, _ = body.bone_transforms(pose)
    for side in ("L", "R"):
        up = T[:, _idx(body, f"foot.{side}"), :3, 1]  # R @ (0, 1, 0)
        tilt = torch.rad2deg(torch.acos(up[:, 1].clamp(-1, 1)))
        assert float(tilt.max()) < 10.0


def test_turn_yaws_both_ways(body, body_motions):
    root_yaw = body_motions["turn"].poses[:, 0, 1]
    assert float(root_yaw.max()) == pytest.approx(1.4, abs=0.02)
    assert float(root_yaw.min()) == pytest.approx(-1.4, abs=0.02)


def test_talk_moves_the_face(body, body_motions):
    m = body_motions["talk"]
    assert m.expression is not None and m.expression_names == body.expression_names
    jaw = m.expression[:, body.expression_names.index("jawOpen")]
    assert float(jaw.max()) > 0.2 and float(jaw.min()) == 0.0
    blink = m.expression[:, body.expression_names.index("eyeBlinkLeft")]
    assert float(blink.max()) > 0.9
    assert float(m.expression.min()) >= 0.0 and float(m.expression.max()) <= 1.0


def _tip_dist(model, motion, a, b, side="R"):
    pb = PoseBuilder(model)
    bones = [pb.index(f"{a}.{side}"), pb.index(f"{b}.{side}")]
    tips = [torch.tensor([*_fingertip(model, pb, model.joint_names[k]), 1.0], dtype=torch.float64) for k in bones]
    pose, _, _ = motion.for_model(model)
    T, _ = model.bone_transforms(pose)
    p = [(T[:, k].double() @ t)[:, :3] for k, t in zip(bones, tips)]
    return (p[0] - p[1]).norm(dim=-1)


def test_palm_normal(body, hand):
    jh = hand.rest_joints()[0].double().numpy()
    assert palm_normal(jh, hand.joint_names, "R") @ np.array([0, 0, 1.0]) > 0.99  # docs: the palm faces +Z
    jb = body.rest_joints()[0].double().numpy()
    assert palm_normal(jb, body.joint_names, "R")[0] > 0.5  # the right palm faces the right thigh (+X)
    assert palm_normal(jb, body.joint_names, "L")[0] < -0.5


def test_fist_and_count(hand, hand_motions):
    fist = hand_motions["fist"]
    d = _tip_dist(hand, fist, "finger3-3", "wrist")  # middle fingertip to the wrist
    assert float(d.min()) < 0.6 * float(d[0])
    assert float(d[-1]) == pytest.approx(float(d[0]), abs=1e-4)
    count = hand_motions["count"]
    idx, mid = _tip_dist(hand, count, "finger2-3", "wrist"), _tip_dist(hand, count, "finger3-3", "wrist")
    f = int(1.0 * count.fps)  # the index has extended, the middle finger not yet
    assert float(idx[f]) > 0.9 * float(idx[-1]) and float(mid[f]) < 0.7 * float(mid[-1])


def test_pinch_brings_thumb_and_index_together(hand, hand_motions):
    d = _tip_dist(hand, hand_motions["pinch"], "finger2-3", "finger1-3")
    assert float(d[0]) > 0.05
    assert float(d.min()) < 0.015


def test_spread_opens_the_fingers(hand, hand_motions):
    d = _tip_dist(hand, hand_motions["spread"], "finger2-3", "finger5-3")  # index to pinky tip
    assert float(d.max()) > float(d[0]) + 0.015


def test_hand_motion_on_the_body_left_hand(body):
    m = builtin_motion("fist", body, side="L")
    moved = {body.joint_names[j] for j in range(body.num_joints) if float(m.poses[:, j].abs().max()) > 1e-6}
    assert moved and all(n.endswith(".L") and n.startswith("finger") for n in moved)
    d = _tip_dist(body, m, "finger3-3", "wrist", side="L")
    assert float(d.min()) < 0.6 * float(d[0])


@pytest.mark.parametrize("value", [0.1, 0.9])
def test_other_shapes(body, value):
    shape = torch.full((body.num_shape,), value)
    m = builtin_motion("squat", body, shape)
    check_pose_validity(m, body)
    feet = FEET(body)
    floor = _joints(body, m, shape[None])[:, feet, 1].min(dim=1).values
    rest = float(body.rest_joints(shape[None])[0, feet, 1].min())
    torch.testing.assert_close(floor, torch.full_like(floor, rest), atol=1e-4, rtol=0)
