"""The :class:`Motion` container and keyframe interpolation (slerp for rotations, linear otherwise).

A motion is a sequence of poses of a parametric model in the pose convention of
docs/BODY_MODELS.md: per frame, one axis-angle rotation per bone (rest-pose world axes, carried
by the posed parent), a global translation, and optionally facial-expression activations. Bones
and expressions are keyed by name, so a motion made for one model can be checked against and
reordered for another (e.g. the body's right hand driven by a hand motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from havefun.motion.rotations import quat_canonical, quat_to_rotvec, rotvec_to_quat, slerp
from havefun.io import atomic_path

__all__ = ["Motion", "interpolate_keyframes", "check_pose_validity"]


def _desc(x) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__


@dataclass
class Motion:
    """A sampled motion.

    Attributes:
        name: the clip name (used for files and glTF animation names).
        fps: frames per second (> 0).
        joint_names: the J bone names the columns of ``poses`` refer to.
        poses: float32 ``[T, J, 3]`` axis-angle per bone (radians), angles in ``[0, π]``.
        transl: float32 ``[T, 3]`` global translation in metres (applied after the root rotation).
        expression: float32 ``[T, K]`` expression activations, or None (neutral face).
        expression_names: the K expression names (empty when ``expression`` is None).
    """

    name: str
    fps: float
    joint_names: list[str]
    poses: torch.Tensor
    transl: torch.Tensor
    expression: Optional[torch.Tensor] = None
    expression_names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        fn = f"Motion({self.name!r})"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Motion(): name must be a non-empty string, got {self.name!r}")
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"{fn}: fps must be a positive number, got {self.fps!r}")
        self.fps = float(self.fps)
        self.joint_names = [str(n) for n in self.joint_names]
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"{fn}: joint_names contain duplicates")
        J = len(self.joint_names)
        if not isinstance(self.poses, torch.Tensor) or self.poses.ndim != 3 or tuple(self.poses.shape[1:]) != (J, 3) or self.poses.shape[0] < 1:
            raise ValueError(f"{fn}: poses must be a float tensor [T >= 1, J={J}, 3], got {_desc(self.poses)}")
        T = self.poses.shape[0]
        if not isinstance(self.transl, torch.Tensor) or tuple(self.transl.shape) != (T, 3):
            raise ValueError(f"{fn}: transl must be a float tensor [T={T}, 3], got {_desc(self.transl)}")
        self.poses = self.poses.detach().to(torch.float32).cpu().contiguous()
        self.transl = self.transl.detach().to(torch.float32).cpu().contiguous()
        self.expression_names = [str(n) for n in self.expression_names]
        if self.expression is not None:
            K = len(self.expression_names)
            if not isinstance(self.expression, torch.Tensor) or tuple(self.expression.shape) != (T, K):
                raise ValueError(
                    f"{fn}: expression must be a float tensor [T={T}, K={K}] (K = len(expression_names)), got {_desc(self.expression)}"
                )
            self.expression = self.expression.detach().to(torch.float32).cpu().contiguous()
        elif self.expression_names:
            raise ValueError(f"{fn}: expression_names given without expression")
        for label, t in (("poses", self.poses), ("transl", self.transl), ("expression", self.expression)):
            if t is not None and not bool(torch.isfinite(t).all()):
                frame = int((~torch.isfinite(t.reshape(T, -1))).any(1).nonzero()[0])
                raise ValueError(f"{fn}: {label} has NaN/Inf values (first at frame {frame})")

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame, ``(T - 1) / fps``."""
        return (self.num_frames - 1) / self.fps

    @property
    def times(self) -> torch.Tensor:
        """float32 ``[T]`` frame times in seconds (``t / fps``)."""
        return torch.arange(self.num_frames, dtype=torch.float64).div(self.fps).to(torch.float32)

    def __repr__(self) -> str:
        k = len(self.expression_names) if self.expression is not None else 0
        return f"Motion(name={self.name!r}, frames={self.num_frames}, fps={self.fps:g}, joints={len(self.joint_names)}, expressions={k})"

    # ------------------------------------------------------------------ model binding
    def for_model(self, model, strict: bool = True) -> tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
        """Poses, translations and expressions in ``model``'s bone and expression order.

        Bones of the model missing from the motion get the zero rotation (rest), expressions the
        model has and the motion lacks are 0. A bone or expression of the motion that the model
        does not have raises (``strict``) or is dropped (``strict=False``).

        Returns:
            ``(pose [T, J_model, 3], transl [T, 3], expression [T, K_model] or None)``, float32 on
            the model's device (expression is None when the motion has none or ``K_model = 0``).
        """
        fn = f"Motion({self.name!r}).for_model()"
        names = list(model.joint_names)
        index = {n: i for i, n in enumerate(names)}
        missing = [n for n in self.joint_names if n not in index]
        if missing and strict:
            raise ValueError(
                f"{fn}: the motion's bones {missing[:8]}{'...' if len(missing) > 8 else ''} are not bones of the "
                f"{getattr(model, 'kind', '?')} model; pass strict=False to drop them"
            )
        T = self.num_frames
        pose = torch.zeros(T, len(names), 3)
        src = [i for i, n in enumerate(self.joint_names) if n in index]
        dst = [index[self.joint_names[i]] for i in src]
        pose[:, dst] = self.poses[:, src]
        expr = None
        k_model = len(getattr(model, "expression_names", []))
        if self.expression is not None and k_model:
            eindex = {n: i for i, n in enumerate(model.expression_names)}
            emissing = [n for n in self.expression_names if n not in eindex]
            if emissing and strict:
                raise ValueError(f"{fn}: the motion's expressions {emissing[:8]} are not expressions of the model")
            expr = torch.zeros(T, k_model)
            esrc = [i for i, n in enumerate(self.expression_names) if n in eindex]
            expr[:, [eindex[self.expression_names[i]] for i in esrc]] = self.expression[:, esrc]
        dev = model.device
        return pose.to(dev), self.transl.to(dev), (expr.to(dev) if expr is not None else None)

    # ------------------------------------------------------------------ resampling
    def resample(self, fps: float) -> "Motion":
        """The motion resampled at ``fps`` over the same duration (slerp / linear between frames)."""
        if not (isinstance(fps, (int, float)) and fps > 0):
            raise ValueError(f"Motion.resample(): fps must be positive, got {fps!r}")
        n = max(int(math.floor(self.duration * fps + 1e-6)) + 1, 1)
        return interpolate_keyframes(
            self.name,
            torch.arange(self.num_frames, dtype=torch.float64) / self.fps,
            self.joint_names,
            self.poses,
            fps=fps,
            transl=self.transl,
            expression=self.expression,
            expression_names=self.expression_names,
            num_frames=n,
        )

    def slice(self, start: int = 0, stop: Optional[int] = None, name: Optional[str] = None) -> "Motion":
        """Frames ``start:stop`` as a new motion."""
        sl = slice(start, stop)
        return Motion(
            name or self.name,
            self.fps,
            self.joint_names,
            self.poses[sl],
            self.transl[sl],
            None if self.expression is None else self.expression[sl],
            self.expression_names if self.expression is not None else [],
        )

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write the motion as ``.npz`` (atomically): arrays plus names and fps."""
        path = Path(path)
        arrays = dict(
            format=np.array("havefun-motion"),
            format_version=np.array(1),
            name=np.array(self.name),
            fps=np.array(self.fps),
            joint_names=np.array(self.joint_names),
            poses=self.poses.numpy(),
            transl=self.transl.numpy(),
        )
        if self.expression is not None:
            arrays["expression"] = self.expression.numpy()
            arrays["expression_names"] = np.array(self.expression_names)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)
        return path

    @staticmethod
    def load(path) -> "Motion":
        """Read a motion written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != "havefun-motion":
                raise ValueError(f"Motion.load(): {path} is not a havefun motion file (no format='havefun-motion')")
            expr = torch.from_numpy(z["expression"]) if "expression" in z else None
            return Motion(
                str(z["name"]),
                float(z["fps"]),
                [str(n) for n in z["joint_names"]],
                torch.from_numpy(z["poses"]),
                torch.from_numpy(z["transl"]),
                expr,
                [str(n) for n in z["expression_names"]] if expr is not None else [],
            )


def interpolate_keyframes(
    name: str,
    times,
    joint_names: Sequence[str],
    poses: torch.Tensor,
    *,
    fps: float = 30.0,
    transl: Optional[torch.Tensor] = None,
    expression: Optional[torch.Tensor] = None,
    expression_names: Sequence[str] = (),
    num_frames: Optional[int] = None,
    duration: Optional[float] = None,
) -> Motion:
    """Sample keyframes at ``fps``: per-bone quaternion slerp, linear translation and expression.

    Args:
        name: the motion's name.
        times: float ``[N]`` strictly increasing key times in seconds (the first is frame 0).
        joint_names: the J bone names.
        poses: float ``[N, J, 3]`` axis-angle keys (any angle; the short arc between consecutive
            keys is taken, so keys must be less than π apart per bone to mean a specific arc).
        fps: output frame rate.
        transl: optional float ``[N, 3]`` translation keys (default zeros).
        expression: optional float ``[N, K]`` expression keys; expression_names: their K names.
        num_frames / duration: how many frames to sample (default: up to the last key,
            ``floor((t_N - t_0) fps) + 1``); times past the last key hold it.
    Returns:
        a :class:`Motion` with canonical axis-angle (angles in ``[0, π]``).
    """
    fn = "interpolate_keyframes()"
    t_key = torch.as_tensor(times, dtype=torch.float64).reshape(-1)
    n = t_key.shape[0]
    J = len(joint_names)
    if n < 1:
        raise ValueError(f"{fn}: need at least one keyframe")
    if n > 1 and not bool((t_key[1:] > t_key[:-1]).all()):
        raise ValueError(f"{fn}: key times must be strictly increasing, got {t_key.tolist()}")
    if not isinstance(poses, torch.Tensor) or tuple(poses.shape) != (n, J, 3):
        raise ValueError(f"{fn}: poses must be a float tensor [N={n}, J={J}, 3], got {_desc(poses)}")
    if transl is not None and (not isinstance(transl, torch.Tensor) or tuple(transl.shape) != (n, 3)):
        raise ValueError(f"{fn}: transl must be [N={n}, 3], got {_desc(transl)}")
    if expression is not None and (not isinstance(expression, torch.Tensor) or tuple(expression.shape) != (n, len(expression_names))):
        raise ValueError(f"{fn}: expression must be [N={n}, K={len(expression_names)}], got {_desc(expression)}")
    if not fps > 0:
        raise ValueError(f"{fn}: fps must be positive, got {fps}")
    if num_frames is None:
        span = float(duration) if duration is not None else float(t_key[-1] - t_key[0])
        num_frames = int(math.floor(span * fps + 1e-6)) + 1
    t = t_key[0] + torch.arange(int(num_frames), dtype=torch.float64) / fps
    if n == 1:
        k0 = torch.zeros(len(t), dtype=torch.long)
        k1, u = k0, torch.zeros(len(t), dtype=torch.float64)
    else:
        k1 = torch.searchsorted(t_key, t, right=True).clamp(1, n - 1)
        k0 = k1 - 1
        u = ((t - t_key[k0]) / (t_key[k1] - t_key[k0])).clamp(0.0, 1.0)
    q = rotvec_to_quat(poses.to(torch.float64))  # [N, J, 4]
    qt = slerp(q[k0], q[k1], u[:, None].expand(-1, J))
    pose_out = quat_to_rotvec(quat_canonical(qt)).to(torch.float32)

    def lerp(x):
        x = x.to(torch.float64)
        return (x[k0] * (1 - u)[:, None] + x[k1] * u[:, None]).to(torch.float32)

    tr = lerp(transl) if transl is not None else torch.zeros(len(t), 3)
    ex = lerp(expression) if expression is not None else None
    return Motion(name, fps, list(joint_names), pose_out, tr, ex, list(expression_names) if ex is not None else [])


def check_pose_validity(motion: Motion, model=None) -> None:
    """Raise ``ValueError`` unless every rotation is finite with angle < π (and, given ``model``,
    every motion bone is a model bone). Used by the tests and by the app before driving."""
    ang = motion.poses.norm(dim=-1)
    if not bool(torch.isfinite(motion.poses).all()):
        raise ValueError(f"check_pose_validity(): motion {motion.name!r} has non-finite rotations")
    if bool((ang >= math.pi).any()):
        t, j = (ang >= math.pi).nonzero()[0].tolist()
        raise ValueError(
            f"check_pose_validity(): motion {motion.name!r} frame {t} bone {motion.joint_names[j]!r} has angle {float(ang[t, j]):.4f} >= π"
        )
    if model is not None:
        bad = [n for n in motion.joint_names if n not in model.joint_names]
        if bad:
            raise ValueError(f"check_pose_validity(): motion {motion.name!r} has bones {bad[:8]} the model lacks")
