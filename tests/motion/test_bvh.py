"""BVH parsing, forward kinematics and retargeting to the Anny rig, on small files written here."""

import math

import numpy as np
import pytest
import torch

from havefun.motion import BVHError, JOINT_MAPS, check_pose_validity, load_bvh_motion, parse_bvh, retarget_bvh
from havefun.motion.bvh import select_joint_map

from .bvh_fixtures import CMU_JOINTS, bvh_text, cmu_text

CHAIN = [
    ("Hips", None, (0.0, 0.0, 0.0), "Xposition Yposition Zposition Zrotation Xrotation Yrotation"),
    ("Arm", "Hips", (10.0, 0.0, 0.0), "Zrotation Xrotation Yrotation"),
    ("ForeArm", "Arm", (10.0, 0.0, 0.0), "Xrotation Yrotation Zrotation"),
]
CHAIN_END = {"ForeArm": (8.0, 0.0, 0.0)}
CHAIN_MAP = {"Hips": "root", "Arm": "upperarm01.L", "ForeArm": "lowerarm01.L"}


def _chain(frames):
    return parse_bvh(bvh_text(CHAIN, np.asarray(frames, dtype=float), end_sites=CHAIN_END), "chain.bvh")


def _posed_joints(model, motion, shape=None):
    pose, transl, _ = motion.for_model(model)
    with torch.no_grad():
        _, j = model.bone_transforms(pose, shape=shape, transl=transl)
    return j.double()


def _unit(v):
    return v / v.norm(dim=-1, keepdim=True)


# ------------------------------------------------------------------------------------------ parsing
def test_parse_chain():
    b = _chain([[1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0], [1, 2, 3, 0, 0, 0, 90, 0, 0, 0, 0, 0]])
    assert b.names == ["Hips", "Arm", "ForeArm"] and b.parents == [-1, 0, 1]
    assert b.num_frames == 2 and b.fps == pytest.approx(30.0, rel=1e-4)
    assert b.joints[2].end_site.tolist() == [8.0, 0.0, 0.0]
    assert b.joints[0].channels[:3] == ["Xposition", "Yposition", "Zposition"]
    pos = b.global_positions()
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [11, 2, 3], [21, 2, 3]], atol=1e-9)
    # frame 1: Arm rotated +90 deg about Z turns +X to +Y (the root rotation is on Hips: zero)
    np.testing.assert_allclose(pos[1, 2], [11, 12, 3], atol=1e-9)
    np.testing.assert_allclose(b.rest_positions(), [[0, 0, 0], [10, 0, 0], [20, 0, 0]])


def test_euler_channel_order_follows_the_file():
    from scipy.spatial.transform import Rotation

    f = np.zeros((1, 12))
    f[0, 6:9] = [30.0, -50.0, 70.0]  # Arm: Z X Y
    f[0, 9:12] = [10.0, 20.0, 40.0]  # ForeArm: X Y Z
    b = _chain(f)
    loc = b.local_rotations()[0]
    np.testing.assert_allclose(loc[1], Rotation.from_euler("ZXY", [30, -50, 70], degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(loc[2], Rotation.from_euler("XYZ", [10, 20, 40], degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(b.global_rotations()[0, 2], loc[1] @ loc[2], atol=1e-12)


def test_text_round_trip():
    b = parse_bvh(cmu_text(3, {("LeftArm", "Zrotation"): np.array([0.0, 10.0, 20.0])}), "cmu.bvh")
    b2 = parse_bvh(b.to_text(), "again.bvh")
    assert b2.names == b.names and b2.parents == b.parents
    np.testing.assert_allclose(b2.values, b.values, atol=1e-6)
    np.testing.assert_allclose(b2.global_positions(), b.global_positions(), atol=1e-5)


GOOD = bvh_text(CHAIN, np.zeros((2, 12)), end_sites=CHAIN_END)


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: s.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Wrotation Yrotation", 1),
         r"line \d+: joint 'Arm': unknown channel 'Wrotation'"),
        (lambda s: s.rstrip("\n").rsplit("\n", 1)[0] + "\n" + " ".join(["0"] * 11) + "\n",
         r"frame 1 \(line \d+\): expected 12 values \(3 joints' channels\), got 11"),
        (lambda s: s.rstrip("\n").rsplit("\n", 1)[0] + "\n" + " ".join(["0"] * 7 + ["nan"] + ["0"] * 4) + "\n",
         r"frame 1 \(line \d+\): joint 'Arm' channel 'Xrotation' is nan \(NaN/Inf\)"),
        (lambda s: s.rstrip("\n").rsplit("\n", 1)[0] + "\n" + " ".join(["0"] * 9 + ["abc"] + ["0"] * 2) + "\n",
         r"frame 1 \(line \d+\): value 'abc' of joint 'ForeArm' channel 'Xrotation' is not a number"),
        (lambda s: s.replace("Frames: 2", "Frames: 3"), r"'Frames: 3' \(line \d+\) but the file has 2 frame lines"),
        (lambda s: s.replace("Frame Time: 0.033333", "Frame Time: 0"), r"expected 'Frame Time: <seconds > 0>'"),
        (lambda s: s.replace("MOTION", "MOTIONS").split("MOTIONS")[0], "no MOTION section"),
        (lambda s: s.replace("OFFSET 10.00000 0.00000 0.00000", "OFFSET 10.0 0.0", 1), r"joint 'Arm': OFFSET needs 3 numbers, got 'CHANNELS'"),
        (lambda s: s.replace("JOINT ForeArm", "JOINT Arm"), "duplicate joint name 'Arm'"),
        (lambda s: s.replace("HIERARCHY", "HIERARCHIE"), "a BVH file starts with HIERARCHY"),
    ],
)
def test_parse_errors_name_the_problem(edit, match):
    with pytest.raises(BVHError, match=match):
        parse_bvh(edit(GOOD), "bad.bvh")


def test_load_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_bvh_motion(tmp_path / "nope.bvh", None)


# ------------------------------------------------------------------------------------------ retargeting
def test_chain_known_rotation_gives_expected_anny_motion(body):
    """A 3-joint T-pose arm: the forearm turned +90 deg about Z (to point up) must make Anny's
    left forearm point up and its upper arm point sideways (T-pose), whatever Anny's A-pose rest."""
    f = np.zeros((2, 12))
    f[1, 9:12] = [0.0, 0.0, 90.0]  # ForeArm X Y Z: 90 about Z
    m = retarget_bvh(_chain(f), body, joint_map=CHAIN_MAP)
    assert m.num_frames == 2 and m.name == "chain"
    j = _posed_joints(body, m)
    ua, la, wr = (body.joint_names.index(n) for n in ("upperarm01.L", "lowerarm01.L", "wrist.L"))
    x, y = torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0, 1.0, 0], dtype=torch.float64)
    for t in (0, 1):  # the upper arm follows the BVH's T-pose
        torch.testing.assert_close(_unit(j[t, la] - j[t, ua]), x, atol=1e-5, rtol=0)
    # the forearm ends in an End Site: Anny's forearm bone axis (bone_axes y) is aligned to it
    pose, _, _ = m.for_model(body)
    T, _ = body.bone_transforms(pose)
    axis = (T[:, la, :3, :3].double() @ body.bone_axes[la, :, 1].double())
    torch.testing.assert_close(axis[0], x, atol=1e-5, rtol=0)
    torch.testing.assert_close(axis[1], y, atol=1e-5, rtol=0)
    assert float(_unit(j[1, wr] - j[1, la]) @ y) > 0.999  # so the hand points up (within 2.5 deg)
    # unmapped bones (e.g. the other arm) stay at rest; no translation without root motion
    assert float(m.poses[:, body.joint_names.index("upperarm01.R")].abs().max()) == 0.0
    torch.testing.assert_close(m.transl, torch.zeros(2, 3))


def test_root_rotation_and_translation(body):
    f = np.zeros((3, 12))
    f[1, 3] = 90.0  # Hips Zrotation (first rotation channel) -> about +Z
    f[2, 0:3] = [2.0, 0.0, 5.0]  # moves
    m = retarget_bvh(_chain(f), body, joint_map=CHAIN_MAP, scale=0.1)
    torch.testing.assert_close(m.poses[1, 0], torch.tensor([0.0, 0.0, math.pi / 2]), atol=1e-6, rtol=0)
    torch.testing.assert_close(m.transl[2], torch.tensor([0.2, 0.0, 0.5]), atol=1e-6, rtol=0)
    # a Z-up file (x, y, z)_ours = (x, z, -y)_zup holding the same motion gives the same Anny motion
    chain_z = [(n, p, (o[0], -o[2], o[1]), c) for n, p, o, c in CHAIN]
    fz = np.zeros_like(f)
    fz[1, 5] = -90.0  # about our +Z = the Z-up file's -Y
    fz[2, 0:3] = [2.0, -5.0, 0.0]
    bz = parse_bvh(bvh_text(chain_z, fz, end_sites=CHAIN_END), "z.bvh")
    mz = retarget_bvh(bz, body, joint_map=CHAIN_MAP, scale=0.1, axes="z_up")
    torch.testing.assert_close(mz.poses, m.poses, atol=1e-6, rtol=0)
    torch.testing.assert_close(mz.transl, m.transl, atol=1e-6, rtol=0)


def test_cmu_auto_map_and_segment_directions(body):
    """Random limb rotations on a CMU-like skeleton: every aligned Anny segment points exactly where
    the BVH segment points, in every frame."""
    rng = np.random.default_rng(0)
    n = 5
    vals = {}
    for name, _, _, ch in CMU_JOINTS:
        if name == "Hips":
            continue
        for c in ch.split():
            vals[(name, c)] = rng.uniform(-35, 35, size=n)
    vals[("Hips", "Yrotation")] = rng.uniform(-90, 90, size=n)
    vals[("Hips", "Xposition")] = np.linspace(0, 3, n)
    bvh = parse_bvh(cmu_text(n, vals), "cmu_like.bvh")
    assert select_joint_map(bvh).name == "cmu"
    m = retarget_bvh(bvh, body)
    check_pose_validity(m, body)
    j = _posed_joints(body, m)
    pos = torch.from_numpy(bvh.global_positions())
    segs = [("LeftArm", "LeftForeArm", "upperarm01.L", "lowerarm01.L"), ("LeftForeArm", "LeftHand", "lowerarm01.L", "wrist.L"),
            ("RightArm", "RightForeArm", "upperarm01.R", "lowerarm01.R"), ("RightUpLeg", "RightLeg", "upperleg01.R", "lowerleg01.R"),
            ("LeftLeg", "LeftFoot", "lowerleg01.L", "foot.L"), ("LeftShoulder", "LeftArm", "clavicle.L", "upperarm01.L")]
    for a, b, ea, eb in segs:
        ia, ib = bvh.names.index(a), bvh.names.index(b)
        ja, jb = body.joint_names.index(ea), body.joint_names.index(eb)
        torch.testing.assert_close(_unit(j[:, jb] - j[:, ja]), _unit(pos[:, ib] - pos[:, ia]), atol=1e-5, rtol=0, msg=f"{a}->{b}")
    # the root translation is the hips' displacement scaled by the leg-length ratio
    leg_b = np.linalg.norm([0.15, -7.2, 0.0]) + np.linalg.norm([0.1, -7.0, 0.0])
    h = body.rest_joints()[0].double()
    leg_a = float((h[body.joint_names.index("lowerleg01.L")] - h[body.joint_names.index("upperleg01.L")]).norm()
                  + (h[body.joint_names.index("foot.L")] - h[body.joint_names.index("lowerleg01.L")]).norm())
    torch.testing.assert_close(m.transl[-1, 0].double(), torch.tensor(3.0 * leg_a / leg_b, dtype=torch.float64), atol=1e-5, rtol=0)


def test_rest_bvh_puts_anny_in_the_bvh_rest_pose(body):
    m = retarget_bvh(parse_bvh(cmu_text(1), "rest.bvh"), body)
    j = _posed_joints(body, m)[0]
    ua, la = body.joint_names.index("upperarm01.L"), body.joint_names.index("lowerarm01.L")
    torch.testing.assert_close(_unit(j[la] - j[ua]), torch.tensor([1.0, 0, 0], dtype=torch.float64), atol=1e-5, rtol=0)  # T-pose arm
    assert float(m.poses[0, 0].abs().max()) < 1e-6  # the trunk is not re-aligned


def test_mixamo_names_with_prefix(body):
    ren = {"Spine1": "Spine2", "LowerBack": "Spine", "Spine": "Spine1", "LeftFingerBase": "LeftHandIndex1", "LThumb": "LeftHandThumb1",
           "RightFingerBase": "RightHandIndex1", "RThumb": "RightHandThumb1", "Neck1": "NeckTop", "LHipJoint": "LeftHipJoint", "RHipJoint": "RightHipJoint"}
    text = cmu_text(2, {("LeftArm", "Zrotation"): np.array([0.0, -60.0])}, rename=lambda n: "mixamorig:" + ren.get(n, n))
    bvh = parse_bvh(text, "mixamo.bvh")
    assert select_joint_map(bvh).name == "mixamo"
    # no fingers, no Spine2: the mixamorig: namespace still tells the naming apart from CMU's
    bare = {**ren, "LeftFingerBase": "LeftHandEnd", "RightFingerBase": "RightHandEnd", "LThumb": "LeftT", "RThumb": "RightT", "Spine1": "Spine9"}
    plain = parse_bvh(cmu_text(1, rename=lambda n: "mixamorig:" + bare.get(n, n)), "plain.bvh")
    assert select_joint_map(plain).name == "mixamo"
    m = retarget_bvh(bvh, body, fps=15)
    assert m.fps == 15 and m.num_frames == 1
    m = retarget_bvh(bvh, body, joint_map="mixamo")
    j = _posed_joints(body, m)
    ua, la = body.joint_names.index("upperarm01.L"), body.joint_names.index("lowerarm01.L")
    d = _unit(j[1, la] - j[1, ua])
    torch.testing.assert_close(d, torch.tensor([math.cos(math.radians(60)), -math.sin(math.radians(60)), 0.0], dtype=torch.float64), atol=1e-5, rtol=0)


def test_mapping_errors(body, hand):
    bvh = _chain(np.zeros((1, 12)))
    with pytest.raises(BVHError, match=r"no shipped joint map fits this skeleton; the closest, '(cmu|mixamo)', misses joints"):
        retarget_bvh(bvh, body)
    with pytest.raises(BVHError, match=r"joint map 'custom' needs BVH joint\(s\) \['Elbow'\] \(for Anny bones \{'Elbow': \('lowerarm01.L',\)\}\) but the file lacks them"):
        retarget_bvh(bvh, body, joint_map={"Hips": "root", "Elbow": "lowerarm01.L"})
    with pytest.raises(BVHError, match="maps BVH joint 'Arm' to Anny bone 'upperarm01.L', which the hand model does not have"):
        retarget_bvh(bvh, hand, joint_map=CHAIN_MAP)
    with pytest.raises(ValueError, match="unknown joint map 'bvh'"):
        retarget_bvh(bvh, body, joint_map="bvh")
    no_arm = parse_bvh(cmu_text(1).replace("JOINT LeftForeArm", "JOINT LeftForeArmX"), "cmu_broken.bvh")
    with pytest.raises(BVHError, match=r"joint map 'cmu' needs BVH joint\(s\) \['LeftForeArm'\]"):
        retarget_bvh(no_arm, body, joint_map="cmu")
    with pytest.raises(ValueError, match="axes must be one of"):
        retarget_bvh(bvh, body, joint_map=CHAIN_MAP, axes="x_up")


def test_load_bvh_motion_from_file(tmp_path, body):
    p = tmp_path / "walk.bvh"
    p.write_text(cmu_text(4, {("LeftUpLeg", "Xrotation"): np.linspace(0, -30, 4)}))
    m = load_bvh_motion(p, body, torch.full((6,), 0.5))
    assert m.name == "walk" and m.num_frames == 4
    assert set(JOINT_MAPS) == {"cmu", "mixamo"}


def test_cmu_retargets_to_smplx_through_the_reference_names(synthetic_model_dir):
    """The CMU map names Anny bones; SMPL-X resolves them (``upperarm01.L`` -> ``left_shoulder``),
    drops the ones it lacks (``pelvis.L``, ``neck03``), and its limb segments follow the BVH's."""
    from havefun.body import load_model

    smplx = load_model("body", backend="smplx", model_dir=synthetic_model_dir)
    rng = np.random.default_rng(1)
    n = 4
    vals = {(name, c): rng.uniform(-35, 35, size=n) for name, _, _, ch in CMU_JOINTS if name != "Hips" for c in ch.split()}
    vals[("Hips", "Xposition")] = np.linspace(0, 2, n)
    bvh = parse_bvh(cmu_text(n, vals), "cmu_like.bvh")
    m = retarget_bvh(bvh, smplx)
    assert m.joint_names == smplx.joint_names
    check_pose_validity(m, smplx)
    j = _posed_joints(smplx, m)
    pos = torch.from_numpy(bvh.global_positions())
    segs = [("LeftArm", "LeftForeArm", "left_shoulder", "left_elbow"), ("LeftForeArm", "LeftHand", "left_elbow", "left_wrist"),
            ("RightUpLeg", "RightLeg", "right_hip", "right_knee"), ("LeftLeg", "LeftFoot", "left_knee", "left_ankle")]
    for a, b, ea, eb in segs:
        ia, ib = bvh.names.index(a), bvh.names.index(b)
        ja, jb = smplx.joint_names.index(ea), smplx.joint_names.index(eb)
        torch.testing.assert_close(_unit(j[:, jb] - j[:, ja]), _unit(pos[:, ib] - pos[:, ia]), atol=1e-5, rtol=0, msg=f"{a}->{b}")
    assert float(m.transl[-1, 0]) > 0.1  # the hips travel
