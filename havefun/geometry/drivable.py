"""The drivable mesh and the one posing function (paper Eq. 8).

* :class:`DrivableMesh`: a canonical-pose mesh with its skinning (``W``, and ``E`` for
  expressions), optionally the parametric model and identity shape it is skinned to and a colour
  source (texture-field callable or UV texture). The avatar's :meth:`havefun.avatar.Avatar.extract`
  returns one (differentiable vertices, no model or colours: the avatar holds them); the animate app,
  the video renderer and the exporters take one with the model and colours attached.
* :func:`pose_mesh`: bone transforms from the body model (``G(θ)·G(θ_c)⁻¹``,
  :func:`havefun.body.canonical_to_pose`) then linear blend skinning (:func:`havefun.geometry.lbs`),
  expressions applied in the canonical space when the mesh has blendshapes and the pose has
  expression values. The avatar's renderer, :func:`havefun.motion.drive` and the benchmark
  generator all pose through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import torch

from havefun.body.base import canonical_to_pose

from .skinning import lbs

__all__ = ["DrivableMesh", "pose_mesh", "evaluate_color_fn"]

ColorFn = Callable[[torch.Tensor], torch.Tensor]


def _desc(x) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__


def pose_mesh(verts, W, model=None, pose=None, *, shape=None, transl=None, E=None, expression=None, transforms=None) -> torch.Tensor:
    """Canonical-pose vertices posed by linear blend skinning (paper Eq. 8).

    ``ṽ = Σ_b W_vb T_b (v + E_v ψ)`` with ``T = G(θ)·G(θ_c)⁻¹`` of ``model`` for ``pose`` (the
    identity's ``shape``, translation ``transl``), or the given ``transforms`` (precomputed
    :func:`havefun.body.canonical_to_pose`, then ``model``/``pose``/``shape``/``transl`` are unused).
    The expression term is applied when both ``E`` and ``expression`` are given and have ``K > 0``
    blendshapes; otherwise it is skipped (a hand, or a pose without expressions).

    Args:
        verts: float ``[V, 3]`` (or ``[B, V, 3]``) canonical-pose vertices (differentiable).
        W: float ``[V, J]`` skinning weights.
        model: the parametric model (:class:`havefun.body.ParametricModel`), unless ``transforms``.
        pose: float ``[B, J, 3]`` axis-angle per bone; shape: ``[S]`` or ``[B, S]``; transl: ``[B, 3]``.
        E: optional float ``[V, 3, K]`` blendshapes; expression: optional ``[B, K]``.
        transforms: optional float ``[B, J, 4, 4]`` canonical-to-pose bone transforms.
    Returns:
        float ``[B, V, 3]`` posed vertices.
    """
    if transforms is None:
        if model is None or pose is None:
            raise ValueError("pose_mesh(): give model and pose, or transforms")
        transforms = canonical_to_pose(model, pose, shape=shape, transl=transl)
    if E is not None and expression is not None and E.shape[-1] > 0 and expression.shape[-1] > 0:
        return lbs(verts, W, transforms, E=E, expression=expression)
    return lbs(verts, W, transforms)


@dataclass
class DrivableMesh:
    """A canonical mesh with its skinning and (optionally) its model and colour source.

    Attributes:
        verts: float ``[V, 3]`` canonical-pose vertices (metres; differentiable for the avatar).
        faces: integer ``[F, 3]`` outward-oriented triangles (kept in the dtype given: the avatar's
            are int32, the renderer's per-tensor caches key on them).
        W: float ``[V, J]`` skinning weights (rows sum to 1).
        E: float ``[V, 3, K]`` expression blendshapes or None (K = 0 is stored as None).
        model: the parametric model the weights refer to (joint names, parents, kinematics), or None
            (the avatar's extraction: the avatar poses it with its own model).
        shape: float ``[S]`` identity shape, or None for the model's default.
        color_fn: optional callable ``points [N, 3] (canonical) -> rgb [N, 3]`` in [0, 1] (the
            avatar's texture field), or
        uv / face_uv / texture: a UV texture: ``uv`` float ``[T, 2]`` (OBJ convention, v = 0 at the
            bottom row), ``face_uv`` int ``[F, 3]``, ``texture`` float ``[R, R, 3]`` in [0, 1].
        per_pixel: render ``color_fn`` per pixel at the interpolated canonical points (paper Eq. 9,
            the avatar's own render path) instead of interpolating it from the vertices.
        name: used in exported files.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    W: torch.Tensor
    E: Optional[torch.Tensor] = None
    model: object = None
    shape: Optional[torch.Tensor] = None
    color_fn: Optional[ColorFn] = None
    uv: Optional[torch.Tensor] = None
    face_uv: Optional[torch.Tensor] = None
    texture: Optional[torch.Tensor] = None
    per_pixel: bool = False
    name: str = "avatar"
    # posed copies made by Avatar.render from this mesh: [(transforms, expression, grad mode, posed, normals)],
    # so that render calls of one iteration in the same poses (the body's views and their head and
    # hand crops) pose the mesh and compute its normals once
    _posed: list = field(default_factory=list, repr=False, compare=False)

    def __post_init__(self) -> None:
        fn = "DrivableMesh()"
        if not isinstance(self.verts, torch.Tensor) or self.verts.ndim != 2 or self.verts.shape[1] != 3:
            raise ValueError(f"{fn}: verts must be a float tensor [V, 3], got {_desc(self.verts)}")
        n_v = self.verts.shape[0]
        if not isinstance(self.faces, torch.Tensor) or self.faces.ndim != 2 or self.faces.shape[1] != 3 or self.faces.is_floating_point():
            raise ValueError(f"{fn}: faces must be an integer tensor [F, 3], got {_desc(self.faces)}")
        # the range check reads the faces on the host: not for the avatar's extraction on an accelerator
        # (no model; made every iteration), always for a mesh to drive (made once)
        check = self.model is not None or self.faces.device.type == "cpu"
        if self.faces.numel() and check and (int(self.faces.min()) < 0 or int(self.faces.max()) >= n_v):
            raise ValueError(f"{fn}: faces index vertices outside [0, {n_v})")
        J = self.model.num_joints if self.model is not None else (self.W.shape[-1] if isinstance(self.W, torch.Tensor) else -1)
        if not isinstance(self.W, torch.Tensor) or tuple(self.W.shape) != (n_v, J):
            raise ValueError(f"{fn}: W must be [V={n_v}, J={J}], got {_desc(self.W)}")
        if self.E is not None and (self.E.ndim != 3 or tuple(self.E.shape[:2]) != (n_v, 3)):
            raise ValueError(f"{fn}: E must be [V={n_v}, 3, K], got {_desc(self.E)}")
        if self.E is not None and self.E.shape[2] == 0:
            self.E = None
        if self.texture is not None:
            if self.uv is None or self.face_uv is None:
                raise ValueError(f"{fn}: a texture needs uv [T, 2] and face_uv [F, 3]")
            if self.texture.ndim != 3 or self.texture.shape[2] != 3:
                raise ValueError(f"{fn}: texture must be float [R, R, 3], got {_desc(self.texture)}")
            if tuple(self.face_uv.shape) != tuple(self.faces.shape):
                raise ValueError(f"{fn}: face_uv must be [F={self.faces.shape[0]}, 3], got {_desc(self.face_uv)}")
        if self.color_fn is not None and not callable(self.color_fn):
            raise TypeError(f"{fn}: color_fn must be callable, got {type(self.color_fn).__name__}")
        if self.per_pixel and self.color_fn is None:
            raise ValueError(f"{fn}: per_pixel needs a color_fn")
        if self.shape is not None:
            self.shape = torch.as_tensor(self.shape, dtype=torch.float32).reshape(-1)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_template(cls, model, shape=None, *, texture=None, color_fn=None, verts=None, name: str = "avatar") -> "DrivableMesh":
        """The model's own template as a drivable mesh (its UVs with ``texture``, or ``color_fn``).

        ``verts`` [V, 3] overrides the canonical vertices (e.g. ``Identity.canonical_verts`` with
        clothing offsets); W and E are the model's.
        """
        sh = shape_batch("DrivableMesh.from_template()", model, shape)
        if verts is None:
            with torch.no_grad():
                verts, _ = model.template(sh[0] if sh is not None else None)
        return cls(
            verts=verts.detach().float(),
            faces=model.faces.long(),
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

    # ------------------------------------------------------------------ posing and colours
    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    def pose(self, pose=None, expression=None, transl=None, *, model=None, shape=None, transforms=None) -> torch.Tensor:
        """``[B, V, 3]`` posed vertices (:func:`pose_mesh`), with this mesh's model and shape unless given."""
        model = self.model if model is None else model
        shape = self.shape if shape is None else shape
        return pose_mesh(self.verts, self.W, model, pose, shape=shape, transl=transl, E=self.E, expression=expression, transforms=transforms)

    def drive(self, motion, batch_size: int = 32) -> torch.Tensor:
        """``[T, V, 3]`` posed vertices for ``motion`` (see :func:`havefun.motion.drive`)."""
        from havefun.motion.drive import drive  # the motion layer sits above this one

        return drive(self.verts, self.W, self.model, self.shape, motion, self.E, batch_size=batch_size)

    def vertex_colors(self, chunk: int = 1 << 16) -> torch.Tensor:
        """float32 ``[V, 3]`` colours at the canonical vertices (from ``color_fn``, else sampled
        from the UV texture at each vertex's first UV corner, else grey)."""
        if self.color_fn is not None:
            return evaluate_color_fn(self.color_fn, self.verts, chunk)
        if self.texture is not None:
            from havefun.render import sample_texture

            dev = self.verts.device
            uv_of_vert = torch.zeros(self.num_verts, 2, dtype=torch.float32, device=dev)
            uv_of_vert[self.faces.to(dev).long().reshape(-1)] = self.uv.to(dev).float()[self.face_uv.to(dev).long().reshape(-1)]
            return sample_texture(self.texture.to(dev).float(), uv_of_vert[None, None])[0, 0]
        return torch.full((self.num_verts, 3), 0.7, device=self.verts.device)

    def render_kwargs(self) -> dict:
        """Colour arguments for :func:`havefun.render.render_mesh`: the colour field per pixel
        (``per_pixel``), else the UV texture if any, else vertex colours."""
        dev = self.verts.device
        if self.per_pixel:
            return dict(color_fn=self.color_fn, canonical=self.verts)
        if self.texture is not None:
            return dict(uv=self.uv.to(dev), face_uv=self.face_uv.to(dev), texture=self.texture.to(dev))
        return dict(vertex_colors=self.vertex_colors().to(dev))


def shape_batch(fn: str, model, shape) -> Optional[torch.Tensor]:
    """``shape`` ([S] or [1, S], any array) as float32 ``[1, S]`` on the model's device, or None."""
    if shape is None:
        return None
    if not isinstance(shape, torch.Tensor):
        shape = torch.as_tensor(shape, dtype=torch.float32)
    if shape.numel() != model.num_shape:
        raise ValueError(f"{fn}: shape must have {model.num_shape} values ([S] or [1, S]), got {tuple(shape.shape)}")
    return shape.reshape(1, -1).to(device=model.device, dtype=torch.float32)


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
