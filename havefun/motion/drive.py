"""Driving a canonical (avatar) mesh with a motion: per frame, linear blend skinning only.

The avatar's drivable mesh is what reconstruction hands over: canonical vertices, faces, skinning
weights ``W`` transferred once from the template, expression blendshapes ``E`` (body), the
parametric model and the identity's shape, and a colour source (a texture-field callable or a UV
texture). :class:`DrivableMesh` bundles them so that the animate app, the video renderer and the
exporters take one object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import torch

from havefun.motion.motion import Motion

__all__ = ["DrivableMesh", "drive", "motion_transforms"]

ColorFn = Callable[[torch.Tensor], torch.Tensor]


def _desc(x) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__


def _shape_batch(fn: str, model, shape) -> Optional[torch.Tensor]:
    if shape is None:
        return None
    if not isinstance(shape, torch.Tensor):
        shape = torch.as_tensor(shape, dtype=torch.float32)
    if shape.numel() != model.num_shape:
        raise ValueError(f"{fn}: shape must have {model.num_shape} values ([S] or [1, S]), got {tuple(shape.shape)}")
    return shape.reshape(1, -1).to(device=model.device, dtype=torch.float32)


def motion_transforms(model, shape, motion: Motion, frames: Optional[slice] = None):
    """Bone transforms ``[T, J, 4, 4]`` carrying the canonical pose to each frame of ``motion``
    (``G(θ_t) G(θ_c)^-1`` with the motion's translation), and the expressions ``[T, K]`` or None."""
    from havefun.body import canonical_to_pose

    fn = "motion_transforms()"
    pose, transl, expr = motion.for_model(model)
    if frames is not None:
        pose, transl = pose[frames], transl[frames]
        expr = None if expr is None else expr[frames]
    sh = _shape_batch(fn, model, shape)
    with torch.no_grad():
        T = canonical_to_pose(model, pose, shape=sh, transl=transl)
    return T, expr


def drive(
    verts: torch.Tensor,
    W: torch.Tensor,
    model,
    shape,
    motion: Motion,
    E: Optional[torch.Tensor] = None,
    *,
    batch_size: int = 32,
) -> torch.Tensor:
    """Pose the canonical mesh for every frame of ``motion`` by LBS (paper Eq. 8).

    ``ṽ_t = Σ_b W_vb T_b(t) (v + E_v ψ_t)``, ``T_b(t) = G_b(θ_t) G_b(θ_c)^-1`` from the model's forward
    kinematics with the identity's ``shape`` and the motion's translation. The skinning
    (``W``, ``E``) is computed once by the caller; this is one matmul per frame batch.

    Args:
        verts: float ``[V, 3]`` canonical-pose vertices (metres), on any device.
        W: float ``[V, J]`` skinning weights (rows sum to 1), same device.
        model: the parametric model (``havefun.body.load_model``), on the same device.
        shape: float ``[S]`` (or ``[1, S]``) identity shape, or None for the model's default.
        motion: the :class:`Motion` (its bones are matched to the model's by name).
        E: optional float ``[V, 3, K]`` expression blendshapes; used when the motion has expressions.
        batch_size: frames per LBS batch (bounds memory: ``batch · V · 12`` floats).
    Returns:
        float32 ``[T, V, 3]`` posed vertices on ``verts.device`` (no gradient).
    """
    fn = "drive()"
    if not isinstance(verts, torch.Tensor) or verts.ndim != 2 or verts.shape[1] != 3 or not verts.is_floating_point():
        raise ValueError(f"{fn}: verts must be a float tensor [V, 3], got {_desc(verts)}")
    n_v = verts.shape[0]
    if not isinstance(W, torch.Tensor) or tuple(W.shape) != (n_v, model.num_joints):
        raise ValueError(f"{fn}: W must be a float tensor [V={n_v}, J={model.num_joints}], got {_desc(W)}")
    if E is not None and (not isinstance(E, torch.Tensor) or E.ndim != 3 or tuple(E.shape[:2]) != (n_v, 3)):
        raise ValueError(f"{fn}: E must be a float tensor [V={n_v}, 3, K], got {_desc(E)}")
    if not isinstance(motion, Motion):
        raise TypeError(f"{fn}: motion must be a havefun.motion.Motion, got {type(motion).__name__}")
    for name, t in (("W", W), ("E", E)):
        if t is not None and t.device != verts.device:
            raise ValueError(f"{fn}: {name} is on {t.device} but verts is on {verts.device}")
    if model.device != verts.device:
        raise ValueError(f"{fn}: the model is on {model.device} but verts is on {verts.device}; use model.to(verts.device)")
    if batch_size < 1:
        raise ValueError(f"{fn}: batch_size must be >= 1, got {batch_size}")
    from havefun.geometry.skinning import lbs

    v = verts.detach().float()
    w = W.detach().float()
    use_e = E is not None and E.shape[2] > 0 and motion.expression is not None
    if use_e and E.shape[2] != model.num_expr:
        raise ValueError(f"{fn}: E has K={E.shape[2]} blendshapes but the model has {model.num_expr} expressions")
    out = torch.empty((motion.num_frames, n_v, 3), dtype=torch.float32, device=verts.device)
    with torch.no_grad():
        for s in range(0, motion.num_frames, batch_size):
            sl = slice(s, min(s + batch_size, motion.num_frames))
            T, expr = motion_transforms(model, shape, motion, sl)
            if use_e and expr is not None:
                out[sl] = lbs(v, w, T, E.detach().float(), expr)
            else:
                out[sl] = lbs(v, w, T)
    return out


@dataclass
class DrivableMesh:
    """An avatar's drivable canonical mesh and its colour source.

    Attributes:
        verts: float32 ``[V, 3]`` canonical-pose vertices (metres).
        faces: int64 ``[F, 3]`` outward-oriented triangles.
        W: float32 ``[V, J]`` skinning weights (rows sum to 1).
        E: float32 ``[V, 3, K]`` expression blendshapes or None (K = 0 for the hand).
        model: the parametric model the weights refer to (joint names, parents, kinematics).
        shape: float32 ``[S]`` identity shape, or None for the model's default.
        color_fn: optional callable ``points [N, 3] (canonical) -> rgb [N, 3]`` in [0, 1] (the
            avatar's texture field), or
        uv / face_uv / texture: a UV texture: ``uv`` float ``[T, 2]`` (OBJ convention, v = 0 at the
            bottom row), ``face_uv`` int ``[F, 3]``, ``texture`` float ``[R, R, 3]`` in [0, 1].
        name: used in exported files.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    W: torch.Tensor
    model: object
    E: Optional[torch.Tensor] = None
    shape: Optional[torch.Tensor] = None
    color_fn: Optional[ColorFn] = None
    uv: Optional[torch.Tensor] = None
    face_uv: Optional[torch.Tensor] = None
    texture: Optional[torch.Tensor] = None
    name: str = "avatar"

    def __post_init__(self) -> None:
        fn = "DrivableMesh()"
        if not isinstance(self.verts, torch.Tensor) or self.verts.ndim != 2 or self.verts.shape[1] != 3:
            raise ValueError(f"{fn}: verts must be a float tensor [V, 3], got {_desc(self.verts)}")
        n_v = self.verts.shape[0]
        if not isinstance(self.faces, torch.Tensor) or self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.is_floating_point():
            raise ValueError(f"{fn}: faces must be an integer tensor [F, 3], got {_desc(self.faces)}")
        if self.faces.numel() and (int(self.faces.min()) < 0 or int(self.faces.max()) >= n_v):
            raise ValueError(f"{fn}: faces index vertices outside [0, {n_v})")
        J = self.model.num_joints
        if not isinstance(self.W, torch.Tensor) or tuple(self.W.shape) != (n_v, J):
            raise ValueError(f"{fn}: W must be [V={n_v}, J={J}], got {_desc(self.W)}")
        if self.E is not None and (self.E.ndim != 3 or tuple(self.E.shape[:2]) != (n_v, 3)):
            raise ValueError(f"{fn}: E must be [V={n_v}, 3, K], got {_desc(self.E)}")
        if self.E is not None and self.E.shape[2] == 0:
            self.E = None
        has_tex = self.texture is not None
        if has_tex:
            if self.uv is None or self.face_uv is None:
                raise ValueError(f"{fn}: a texture needs uv [T, 2] and face_uv [F, 3]")
            if self.texture.ndim != 3 or self.texture.shape[2] != 3:
                raise ValueError(f"{fn}: texture must be float [R, R, 3], got {_desc(self.texture)}")
            if tuple(self.face_uv.shape) != tuple(self.faces.shape):
                raise ValueError(f"{fn}: face_uv must be [F={self.faces.shape[0]}, 3], got {_desc(self.face_uv)}")
        if self.color_fn is not None and not callable(self.color_fn):
            raise TypeError(f"{fn}: color_fn must be callable, got {type(self.color_fn).__name__}")
        self.faces = self.faces.long()
        if self.shape is not None:
            self.shape = torch.as_tensor(self.shape, dtype=torch.float32).reshape(-1)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_template(cls, model, shape=None, *, texture=None, color_fn=None, verts=None, name: str = "avatar") -> "DrivableMesh":
        """The model's own template as a drivable mesh (its UVs with ``texture``, or ``color_fn``).

        ``verts`` [V, 3] overrides the canonical vertices (e.g. ``Identity.canonical_verts`` with
        clothing offsets); W and E are the model's.
        """
        sh = _shape_batch("DrivableMesh.from_template()", model, shape)
        if verts is None:
            with torch.no_grad():
                verts, _ = model.template(sh[0] if sh is not None else None)
        return cls(
            verts=verts.detach().float(),
            faces=model.faces,
            W=model.skin_weights,
            model=model,
            E=model.expr_dirs if model.num_expr else None,
            shape=None if sh is None else sh[0],
            color_fn=color_fn,
            uv=model.uv if texture is not None else None,
            face_uv=model.face_uv if texture is not None else None,
            texture=texture,
            name=name,
        )

    # ------------------------------------------------------------------ helpers
    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    def vertex_colors(self, chunk: int = 1 << 16) -> torch.Tensor:
        """float32 ``[V, 3]`` colours at the canonical vertices (from ``color_fn``, else sampled
        from the UV texture at each vertex's first UV corner, else grey)."""
        if self.color_fn is not None:
            return evaluate_color_fn(self.color_fn, self.verts, chunk)
        if self.texture is not None:
            from havefun.render import sample_texture

            dev = self.verts.device
            uv_of_vert = torch.zeros(self.num_verts, 2, dtype=torch.float32, device=dev)
            uv_of_vert[self.faces.to(dev).reshape(-1)] = self.uv.to(dev).float()[self.face_uv.to(dev).long().reshape(-1)]
            return sample_texture(self.texture.to(dev).float(), uv_of_vert[None, None])[0, 0]
        return torch.full((self.num_verts, 3), 0.7, device=self.verts.device)

    def drive(self, motion: Motion, batch_size: int = 32) -> torch.Tensor:
        """``[T, V, 3]`` posed vertices for ``motion`` (see :func:`drive`)."""
        return drive(self.verts, self.W, self.model, self.shape, motion, self.E, batch_size=batch_size)

    def render_kwargs(self) -> dict:
        """Colour arguments for :func:`havefun.render.render_mesh` (UV texture if any, else vertex colours)."""
        dev = self.verts.device
        if self.texture is not None:
            return dict(uv=self.uv.to(dev), face_uv=self.face_uv.to(dev), texture=self.texture.to(dev))
        return dict(vertex_colors=self.vertex_colors().to(dev))


def evaluate_color_fn(color_fn: ColorFn, points: torch.Tensor, chunk: int = 1 << 16) -> torch.Tensor:
    """``color_fn`` on ``points [N, 3]`` in chunks, no gradient; float32 ``[N, 3]`` clamped to [0, 1]."""
    out = []
    with torch.no_grad():
        for s in range(0, points.shape[0], chunk):
            c = color_fn(points[s:s + chunk])
            if not isinstance(c, torch.Tensor) or c.shape != (min(chunk, points.shape[0] - s), 3):
                raise ValueError(f"color_fn must return a float tensor [N, 3], got {_desc(c)}")
            out.append(c.float())
    if not out:
        return torch.zeros(0, 3, device=points.device)
    return torch.cat(out).clamp(0, 1)


__all__.append("evaluate_color_fn")
