"""Motions for the avatars: a built-in keyframed library, BVH mocap retargeting, and driving.

* :class:`Motion` (``motion.py``): fps, name-keyed per-bone axis-angle poses ``[T, J, 3]``,
  translation ``[T, 3]``, expressions ``[T, K]``; keyframes interpolated with quaternion slerp.
* ``library.py``: walk, wave, squat, turn, talk (body) and count, fist, pinch, spread (hands),
  built from the rest skeleton of any Anny shape (:func:`builtin_motion`).
* ``bvh.py``: BVH parsing and retargeting to the Anny rig (:func:`load_bvh_motion`).
* ``drive.py``: :class:`DrivableMesh` and :func:`drive` (LBS per frame, skinning computed once).
* ``video.py``: frames, MP4s, turntables and contact sheets.

See docs/ANIMATION.md.
"""

from havefun.motion.motion import Motion, check_pose_validity, interpolate_keyframes
from havefun.motion.rotations import (
    euler_to_matrix,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_to_matrix,
    quat_to_rotvec,
    rotvec_to_matrix,
    rotvec_to_quat,
    slerp,
)
from havefun.motion.library import BODY_MOTIONS, HAND_MOTIONS, builtin_motion, ground_motion, list_motions, palm_normal
from havefun.motion.drive import DrivableMesh, drive, evaluate_color_fn, motion_transforms
from havefun.motion.bvh import BVH, JOINT_MAPS, BVHError, JointMap, load_bvh, load_bvh_motion, parse_bvh, retarget_bvh
from havefun.motion.video import contact_sheet, fit_cameras, render_frames, render_motion, render_motion_video, render_turntable, write_video

__all__ = [
    "Motion",
    "interpolate_keyframes",
    "check_pose_validity",
    "slerp",
    "rotvec_to_quat",
    "quat_to_rotvec",
    "quat_to_matrix",
    "matrix_to_quat",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "euler_to_matrix",
    "BODY_MOTIONS",
    "HAND_MOTIONS",
    "builtin_motion",
    "list_motions",
    "ground_motion",
    "palm_normal",
    "DrivableMesh",
    "drive",
    "evaluate_color_fn",
    "motion_transforms",
    "BVH",
    "BVHError",
    "JointMap",
    "JOINT_MAPS",
    "parse_bvh",
    "load_bvh",
    "retarget_bvh",
    "load_bvh_motion",
    "fit_cameras",
    "render_frames",
    "render_motion",
    "write_video",
    "render_motion_video",
    "render_turntable",
    "contact_sheet",
]
