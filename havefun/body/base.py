"""The parametric-model interface shared by every body/hand backend, and its generic math.

A :class:`ParametricModel` is a linear-blend-skinned mesh with shape and expression blendshapes:

* **rest space** (zero pose): ``rest_v = template_v + shape offsets(shape) + expr_dirs @ expression``
  and rest joint (bone head) positions ``h_b(shape)``;
* **pose**: one axis-angle vector per bone, ``pose[:, b] = θ_b`` (radians). ``D_b = exp([θ_b]×)`` is
  a rotation of bone ``b`` (and its whole subtree) about its own head, expressed in the **world
  axes of the rest pose, carried along by the bone's posed parent**. The bone transforms (rest
  space -> posed space, 4×4 on column vectors) follow the kinematic chain::

      T_root = [I | transl] · [D_root | h_root - D_root h_root]
      T_b    = T_parent(b)  · [D_b    | h_b    - D_b h_b   ]

  so ``pose = 0`` gives ``T_b = I`` for every bone (with ``transl = 0``), and a single non-zero
  ``θ_b`` turns bone ``b``'s subtree rigidly by ``|θ_b|`` about the world axis ``θ_b / |θ_b|``
  through ``h_b``. ``pose[:, 0]`` (the root bone) is the global rotation, about the root's head.
  ``T_b = G_b(θ) · G_b(0)^-1`` for any choice of bone frames ``G`` (the frames cancel), i.e. it is
  what the DESIGN calls "bone transforms G(θ)·G(0)⁻¹".
* **skinning** (LBS): ``v = Σ_b W[v, b] · T_b · rest_v``, ``joints_b = T_b · h_b`` (bone heads).

Backends implement :meth:`ParametricModel._rest_geometry` (rest vertices and rest joints from the
shape and expression parameters); forward kinematics, skinning, validation and the canonical-pose
helpers live here. See ``docs/BODY_MODELS.md``.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence

import torch

try:  # jaxtyping is optional: annotations only
    from jaxtyping import Float, Int
except ImportError:  # pragma: no cover
    Float = Int = None

__all__ = [
    "ModelOutput",
    "ParametricModel",
    "axis_angle_to_matrix",
    "rigid_inverse",
    "relative_transforms",
    "canonical_to_pose",
    "linear_blend_skinning",
    "kinematic_levels",
]

_FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


class ModelOutput(NamedTuple):
    """Output of :meth:`ParametricModel.forward` (all in metres, world frame of docs/conventions.md).

    Attributes:
        vertices: float [B, V, 3] posed vertices (``transl`` included; for the SMPL-X / MANO
            backends with ``pose_correctives`` on, LBS of ``rest_vertices`` + the pose correctives).
        bone_transforms: float [B, J, 4, 4] rest-relative bone transforms ``G_b(θ)·G_b(0)^-1``
            (``transl`` included), so that ``vertices = Σ_b W_vb · bone_transforms_b · rest_v``.
        joints: float [B, J, 3] posed bone head positions (``transl`` included).
        rest_vertices: float [B, V, 3] zero-pose vertices (shape and expression applied).
    """

    vertices: torch.Tensor
    bone_transforms: torch.Tensor
    joints: torch.Tensor
    rest_vertices: torch.Tensor


def axis_angle_to_matrix(rotvec: "Float[torch.Tensor, '... 3']") -> "Float[torch.Tensor, '... 3 3']":
    """Rotation matrices from axis-angle vectors (Rodrigues), differentiable everywhere (also at 0).

    Args:
        rotvec: float [..., 3]; direction = axis, norm = angle in radians.
    Returns:
        float [..., 3, 3] rotation matrices acting on column vectors (``x' = R @ x``).
    """
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)[..., None]  # [..., 1, 1]
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    # A = sin(θ)/θ, B = (1 - cos θ)/θ², with Taylor expansions near 0 (exact to float precision there).
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(rotvec.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def rigid_inverse(transforms: "Float[torch.Tensor, '... 4 4']") -> "Float[torch.Tensor, '... 4 4']":
    """Inverse of rigid 4×4 transforms ``[R | t]`` as ``[R^T | -R^T t]`` (no general matrix inverse)."""
    rot_t = transforms[..., :3, :3].transpose(-1, -2)
    trans = -(rot_t @ transforms[..., :3, 3:4])
    out = torch.zeros_like(transforms)
    out[..., :3, :3] = rot_t
    out[..., :3, 3:4] = trans
    out[..., 3, 3] = 1.0
    return out


def relative_transforms(
    transforms_from: "Float[torch.Tensor, 'B J 4 4']", transforms_to: "Float[torch.Tensor, 'B J 4 4']"
) -> "Float[torch.Tensor, 'B J 4 4']":
    """Bone transforms that carry a mesh posed by ``transforms_from`` to the pose of ``transforms_to``.

    Both are rest-relative transforms ``T = G(θ)·G(0)^-1`` of the same model and shape (as returned
    in :attr:`ModelOutput.bone_transforms`); the result is ``T_to · T_from^-1 = G(θ_to)·G(θ_from)^-1``.
    Broadcasts over the batch dimension.
    """
    if transforms_from.shape[-2:] != (4, 4) or transforms_to.shape[-2:] != (4, 4):
        raise ValueError(
            "relative_transforms(): transforms must be [B, J, 4, 4], got "
            f"{tuple(transforms_from.shape)} and {tuple(transforms_to.shape)}"
        )
    return transforms_to @ rigid_inverse(transforms_from)


def linear_blend_skinning(
    points: "Float[torch.Tensor, 'B N 3']",
    weights: "Float[torch.Tensor, 'N J'] | Float[torch.Tensor, 'B N J']",
    transforms: "Float[torch.Tensor, 'B J 4 4']",
) -> "Float[torch.Tensor, 'B N 3']":
    """LBS ``x'_n = Σ_j w_nj · T_j · x_n`` (plain torch; dense weights): the one LBS formula, used by
    the models' forward and by :func:`havefun.geometry.lbs` (which adds checks and expressions).

    Args:
        points: float [B, N, 3] (or [1, N, 3], broadcast) points in the space ``transforms`` start from.
        weights: float [N, J] or [B, N, J] skinning weights (rows are expected to sum to 1).
        transforms: float [B, J, 4, 4] per-bone rigid transforms.
    Returns:
        float [B, N, 3] skinned points.
    """
    bsz, n_bones = transforms.shape[0], transforms.shape[1]
    t_bj12 = transforms[..., :3, :].reshape(bsz, n_bones, 12)
    blend_bn34 = torch.matmul(weights, t_bj12).reshape(bsz, -1, 3, 4)
    return (blend_bn34[..., :3] @ points[..., None])[..., 0] + blend_bn34[..., 3]


def kinematic_levels(parents: Sequence[int]) -> list[tuple[list[int], list[int]]]:
    """Group bones by depth for a level-by-level chain product.

    Args:
        parents: J parent indices, ``-1`` for the (single) root at index 0, ``parents[b] < b``.
    Returns:
        list over depth levels >= 1 of ``(bones, parents_of_those_bones)`` index lists.
    """
    depth = [0] * len(parents)
    for b in range(1, len(parents)):
        depth[b] = depth[parents[b]] + 1
    levels = []
    for d in range(1, max(depth, default=0) + 1):
        bones = [b for b in range(len(parents)) if depth[b] == d]
        levels.append((bones, [parents[b] for b in bones]))
    return levels


def _batch(*tensors: Optional[torch.Tensor]) -> int:
    return max((t.shape[0] for t in tensors if t is not None), default=1)


class ParametricModel(torch.nn.Module):
    """Skinned parametric model (body or hand) behind one interface; backends subclass it.

    Attributes:
        kind: ``"body"`` or ``"hand"``.
        joint_names: the J bone names, in kinematic order (every parent before its children).
        parents: int64 [J] buffer, parent index of each bone, ``-1`` for the root (index 0).
        faces: int64 [F, 3] triangles, outward-oriented (right-hand rule), buffer.
        uv: float32 [T, 2] texture coordinates in [0, 1] (OBJ convention: v = 0 at the bottom
            row of the texture image); face_uv: int64 [F, 3] indices into ``uv``.
        skin_weights: float32 [V, J] dense LBS weights (non-negative, rows sum to 1).
        expr_dirs: float32 [V, 3, K] expression blendshapes in rest space, metres per unit of
            activation (K = 0 for the hand).
        shape_names: the S shape parameter names; shape_default: float32 [S] their defaults.
        expression_names: the K expression names.

    Backend identity and bone naming (for code written against reference bone names):

        backend: ``"anny"``, ``"smplx"`` or ``"mano"`` (class attribute); model_id: e.g.
            ``"anny-body"``, ``"smplx-neutral"``, ``"mano-right"`` (the dataset format's ``model``).
        bone_aliases: ``{reference name: own bone name}``. Reference names are the Anny bone names
            (``upperarm01.L``, ``finger2-1.R``, ``root`` ...); code that poses or segments the body by
            anatomy uses them through :meth:`find_bone` / :meth:`reference_names`, so it runs on every
            backend. Empty for Anny (its own names are the reference).
        shape_scale: how samplers spread shapes around ``shape_default``: the benchmark draws
            ``shape = shape_default + (u - 0.5) · shape_scale`` with ``u ~ N(0.5, 0.18)`` clipped to
            [0.05, 0.95]; 1 for Anny's [0, 1] phenotypes, 1 / 0.18 for SMPL betas (``β ~ N(0, 1)``).
        spec: the keyword arguments of :func:`havefun.body.load_model` that rebuild this model.

    Subclasses must call ``super().__init__(...)`` and implement :meth:`_rest_geometry`; those with
    pose-dependent blendshapes also implement :meth:`_pose_offsets`.
    Input checks (finite values, shape range) need one host sync per call; set
    ``model.check_inputs = False`` to skip the value checks in hot loops (shapes are always checked).
    """

    backend = "anny"

    def __init__(
        self,
        *,
        kind: str,
        joint_names: Sequence[str],
        parents: Sequence[int],
        faces: torch.Tensor,
        uv: torch.Tensor,
        face_uv: torch.Tensor,
        skin_weights: torch.Tensor,
        expr_dirs: torch.Tensor,
        shape_names: Sequence[str],
        shape_default: torch.Tensor,
        shape_range: tuple[float, float],
        expression_names: Sequence[str],
        canonical_pose: torch.Tensor,
        model_id: Optional[str] = None,
        bone_aliases: Optional[dict] = None,
        shape_scale: float = 1.0,
        shape_description: Optional[str] = None,
        spec: Optional[dict] = None,
    ) -> None:
        super().__init__()
        parents = [int(p) for p in parents]
        if len(parents) != len(joint_names) or parents[0] != -1 or any(
            not 0 <= p < b for b, p in enumerate(parents) if b > 0
        ):
            raise ValueError(
                "ParametricModel(): parents must list J = len(joint_names) indices with parents[0] = -1 "
                f"and 0 <= parents[b] < b, got {parents}"
            )
        n_verts, n_joints = skin_weights.shape
        if expr_dirs.ndim != 3 or expr_dirs.shape[:2] != (n_verts, 3) or expr_dirs.shape[2] != len(expression_names):
            raise ValueError(
                f"ParametricModel(): expr_dirs must be [V={n_verts}, 3, K={len(expression_names)}], "
                f"got {tuple(expr_dirs.shape)}"
            )
        self.kind = str(kind)
        self.joint_names = list(joint_names)
        self.shape_names = list(shape_names)
        self.expression_names = list(expression_names)
        self.shape_range = (float(shape_range[0]), float(shape_range[1]))
        self.model_id = str(model_id) if model_id is not None else f"{self.backend}-{self.kind}"
        self.shape_scale = float(shape_scale)
        self.shape_description = shape_description or f"shape parameters {self.shape_names}"
        self.spec = dict(spec) if spec is not None else {"backend": self.backend, "kind": self.kind}
        index = {n: b for b, n in enumerate(self.joint_names)}
        aliases = {}
        for ref, own in (bone_aliases or {}).items():
            if own not in index:
                raise ValueError(f"ParametricModel(): bone alias {ref!r} -> {own!r} names no bone of the model")
            aliases[str(ref)] = own
        self.bone_aliases = aliases
        self.check_inputs = True
        self.register_buffer("parents", torch.as_tensor(parents, dtype=torch.int64))
        self.register_buffer("faces", faces.to(torch.int64).contiguous())
        self.register_buffer("uv", uv.to(torch.float32).contiguous())
        self.register_buffer("face_uv", face_uv.to(torch.int64).contiguous())
        self.register_buffer("skin_weights", skin_weights.to(torch.float32).contiguous())
        self.register_buffer("expr_dirs", expr_dirs.to(torch.float32).contiguous())
        self.register_buffer("shape_default", shape_default.to(torch.float32).reshape(-1).contiguous())
        self.register_buffer("_canonical_pose", canonical_pose.to(torch.float32).reshape(n_joints, 3).contiguous())
        # depth levels: bone indices and their parents' positions within the previous level
        # (non-persistent buffers, so that they follow the model to its device)
        prev, order = [0], [0]
        levels = kinematic_levels(parents)
        self._num_levels = len(levels)
        for i, (bones, pars) in enumerate(levels):
            pos = {b: k for k, b in enumerate(prev)}
            self.register_buffer(f"_level{i}_bones", torch.as_tensor(bones, dtype=torch.int64), persistent=False)
            self.register_buffer(
                f"_level{i}_parpos", torch.as_tensor([pos[p] for p in pars], dtype=torch.int64), persistent=False
            )
            order += bones
            prev = bones
        self.register_buffer("_inverse_order", torch.argsort(torch.as_tensor(order, dtype=torch.int64)), persistent=False)

    # ------------------------------------------------------------------ bone names
    def find_bone(self, name: str) -> Optional[int]:
        """Index of bone ``name`` (an own bone name or a reference alias), or None if there is none."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            own = self.bone_aliases.get(name)
            return None if own is None else self.joint_names.index(own)

    def bone_lookup(self) -> dict[str, int]:
        """``{name: index}`` for every own bone name and every reference alias."""
        out = {ref: self.joint_names.index(own) for ref, own in self.bone_aliases.items()}
        out.update({n: b for b, n in enumerate(self.joint_names)})
        return out

    def reference_names(self) -> list[str]:
        """Per bone, its reference (Anny) name: the first alias that names it, else its own name."""
        first: dict[str, str] = {}
        for ref, own in self.bone_aliases.items():
            first.setdefault(own, ref)
        return [first.get(n, n) for n in self.joint_names]

    # ------------------------------------------------------------------ sizes and dtype
    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_verts(self) -> int:
        return int(self.skin_weights.shape[0])

    @property
    def num_shape(self) -> int:
        return len(self.shape_names)

    @property
    def num_expr(self) -> int:
        return len(self.expression_names)

    @property
    def dtype(self) -> torch.dtype:
        return self.skin_weights.dtype

    @property
    def device(self) -> torch.device:
        return self.skin_weights.device

    def extra_repr(self) -> str:
        return (
            f"kind={self.kind!r}, verts={self.num_verts}, faces={int(self.faces.shape[0])}, "
            f"joints={self.num_joints}, shape={self.num_shape}, expr={self.num_expr}"
        )

    # ------------------------------------------------------------------ backend hook
    def _rest_geometry(
        self, shape: torch.Tensor, expression: Optional[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Rest vertices [B, V, 3] and rest joints [B, J, 3] from validated ``shape`` [B, S] and
        ``expression`` [B, K] (or None = zeros), in the model's dtype and device."""
        raise NotImplementedError

    def _pose_offsets(self, pose_bj3: torch.Tensor) -> Optional[torch.Tensor]:
        """Pose-dependent rest-space offsets [B, V, 3] (SMPL pose correctives), or None (Anny)."""
        return None

    def _apply_expression(self, rest_bv3: torch.Tensor, expression: Optional[torch.Tensor]) -> torch.Tensor:
        if expression is None or self.num_expr == 0:
            return rest_bv3
        offsets = torch.einsum("vdk,bk->bvd", self.expr_dirs, expression)
        return rest_bv3 + offsets

    # ------------------------------------------------------------------ validation
    def _check_param(self, fn: str, name: str, value, size: int) -> Optional[torch.Tensor]:
        """``value`` as a [B', size] tensor in the model dtype, or None for None."""
        if value is None:
            return None
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{fn}: {name} must be a torch.Tensor, got {type(value).__name__}")
        if value.dtype not in _FLOATS:
            raise TypeError(f"{fn}: {name} must be a floating-point tensor, got {value.dtype}")
        if value.ndim == 1:
            value = value[None]
        if value.ndim != 2 or value.shape[1] != size:
            raise ValueError(f"{fn}: {name} must have shape [{size}] or [B, {size}], got {tuple(value.shape)}")
        if value.device != self.device:
            raise ValueError(f"{fn}: {name} is on {value.device} but the model is on {self.device}; use .to(model.device)")
        return value.to(self.dtype)

    def _validate(self, fn: str, pose, shape, expression, transl):
        """Check the inputs; returns them in the model dtype, batched ([B or 1, ...]) or None.

        ``pose=Ellipsis`` means "no pose argument" (rest-space methods); None is an error.
        """
        if pose is None:
            raise TypeError(f"{fn}: pose is required, a float [B, J={self.num_joints}, 3] axis-angle tensor")
        if pose is Ellipsis:
            pose = None
        else:
            if not isinstance(pose, torch.Tensor):
                raise TypeError(f"{fn}: pose must be a torch.Tensor, got {type(pose).__name__}")
            if pose.dtype not in _FLOATS:
                raise TypeError(f"{fn}: pose must be a floating-point tensor, got {pose.dtype}")
            if pose.ndim != 3 or pose.shape[1:] != (self.num_joints, 3):
                raise ValueError(
                    f"{fn}: pose must be axis-angle [B, J={self.num_joints}, 3] ({self.kind} model), "
                    f"got {tuple(pose.shape)}"
                )
            if pose.device != self.device:
                raise ValueError(f"{fn}: pose is on {pose.device} but the model is on {self.device}; use .to(model.device)")
            pose = pose.to(self.dtype)
        shape = self._check_param(fn, "shape", shape, self.num_shape)
        expression = self._check_param(fn, "expression", expression, self.num_expr)
        transl = self._check_param(fn, "transl", transl, 3)
        named = [(n, t) for n, t in (("pose", pose), ("shape", shape), ("expression", expression), ("transl", transl)) if t is not None]
        batch = max((t.shape[0] for _, t in named), default=1)
        for name, t in named:
            if t.shape[0] not in (1, batch):
                sizes = ", ".join(f"{n} {t.shape[0]}" for n, t in named)
                raise ValueError(f"{fn}: batch sizes must be equal or 1, got {sizes}")
        if self.check_inputs:
            flags = []
            tensors = named
            for _, t in tensors:
                flags.append(~torch.isfinite(t).all())
            if shape is not None:
                lo, hi = self.shape_range
                flags.append(((shape < lo) | (shape > hi)).any())
            if flags and bool(torch.stack(flags).any()):
                for name, t in tensors:
                    if not bool(torch.isfinite(t).all()):
                        raise ValueError(f"{fn}: {name} contains NaN or Inf values")
                lo, hi = self.shape_range
                bad = (shape < lo) | (shape > hi)
                idx = bad.nonzero()[0].tolist()
                raise ValueError(
                    f"{fn}: shape values must lie in [{lo}, {hi}] ({self.shape_description}), "
                    f"got {float(shape[idx[0], idx[1]])} for {self.shape_names[idx[1]]!r} at batch {idx[0]}; "
                    f"clamp it, e.g. shape.clamp({lo:g}, {hi:g})"
                )
        return pose, shape, expression, transl

    def _default_shape(self) -> torch.Tensor:
        return self.shape_default[None].to(self.dtype)

    # ------------------------------------------------------------------ public API
    def canonical_pose(self) -> "Float[torch.Tensor, 'J 3']":
        """The canonical (evaluation / DMTet) pose, float [J, 3] axis-angle (a copy).

        For the Anny models it is the zero pose, so the canonical mesh is exactly the rest mesh:
        body, Anny's rest A-pose (arms ≈ 47° below horizontal, legs ≈ 5° apart); hand, Anny's rest
        hand (open, fingers slightly relaxed), in the wrist frame. SMPL-X: an A-pose (shoulders
        turned 45° down, hips 2.9° apart each) from its T-pose rest; MANO: the zero pose (the flat
        template hand, without ``hands_mean``). See docs/BODY_MODELS.md.
        """
        return self._canonical_pose.to(self.dtype).clone()

    def rest_vertices(self, shape=None, expression=None) -> "Float[torch.Tensor, 'B V 3']":
        """Zero-pose vertices in canonical rest space with shape and expression applied.

        Args:
            shape: float [S] or [B, S] shape parameters in ``shape_range`` (None = ``shape_default``).
            expression: float [K] or [B, K] expression activations (None = neutral).
        Returns:
            float [B, V, 3] in metres (B = 1 when both are None or unbatched).
        """
        fn = f"{type(self).__name__}.rest_vertices()"
        _, shape, expression, _ = self._validate(fn, ..., shape, expression, None)
        return self._rest_geometry(shape if shape is not None else self._default_shape(), expression)[0]

    def rest_joints(self, shape=None) -> "Float[torch.Tensor, 'B J 3']":
        """Zero-pose bone head positions, float [B, J, 3] (``shape`` as in :meth:`rest_vertices`)."""
        fn = f"{type(self).__name__}.rest_joints()"
        _, shape, _, _ = self._validate(fn, ..., shape, None, None)
        return self._rest_geometry(shape if shape is not None else self._default_shape(), None)[1]

    def _kinematics(self, pose_bj3, joints_bj3, transl_b3):
        """Forward kinematics: bone transforms [B, J, 4, 4] and posed joints [B, J, 3].

        ``T_c = T_p · [D_c | h_c - D_c h_c]``, one batched product per depth level.
        """
        bsz = pose_bj3.shape[0]
        joints_bj3 = joints_bj3.expand(bsz, -1, -1)
        rot_bj33 = axis_angle_to_matrix(pose_bj3)
        # translation part h - D h of each bone's rotation about its own head
        local_t_bj3 = joints_bj3 - (rot_bj33 @ joints_bj3[..., None])[..., 0]
        root_t = local_t_bj3[:, :1]
        if transl_b3 is not None:
            root_t = root_t + transl_b3[:, None]
        rots, trans = [rot_bj33[:, :1]], [root_t]
        for i in range(self._num_levels):
            bones, par_pos = getattr(self, f"_level{i}_bones"), getattr(self, f"_level{i}_parpos")
            # A_c = A_p D_c, a_c = A_p (h_c - D_c h_c) + a_p; parents lie in the previous level
            a_p, t_p = rots[-1][:, par_pos], trans[-1][:, par_pos]
            rots.append(a_p @ rot_bj33[:, bones])
            trans.append((a_p @ local_t_bj3[:, bones][..., None])[..., 0] + t_p)
        glob_r = torch.cat(rots, 1)[:, self._inverse_order]
        glob_t = torch.cat(trans, 1)[:, self._inverse_order]
        top = torch.cat([glob_r, glob_t[..., None]], -1)
        bottom = torch.zeros_like(top[..., :1, :])
        bottom[..., 0, 3] = 1.0
        transforms = torch.cat([top, bottom], -2)
        joints = (glob_r @ joints_bj3[..., None])[..., 0] + glob_t
        return transforms, joints

    def bone_transforms(self, pose, shape=None, transl=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward kinematics only (no skinning): ``(bone_transforms [B, J, 4, 4], joints [B, J, 3])``.

        Same arguments and meaning as :meth:`forward` (expressions do not move bones).
        """
        fn = f"{type(self).__name__}.bone_transforms()"
        pose, shape, _, transl = self._validate(fn, pose, shape, None, transl)
        _, joints_rest = self._rest_geometry(shape if shape is not None else self._default_shape(), None)
        pose = pose.expand(_batch(pose, joints_rest, transl), -1, -1)
        return self._kinematics(pose, joints_rest, transl)

    def forward(self, pose, shape=None, expression=None, transl=None) -> ModelOutput:
        """Pose, shape and express the model (differentiable w.r.t. every input).

        Args:
            pose: float [B, J, 3] axis-angle per bone in radians, in the rest-pose world axes
                carried by the parent (see module docstring); ``pose[:, 0]`` = global rotation
                about the root bone's head.
            shape: float [S], [1, S] or [B, S] shape parameters in ``shape_range`` (None = default).
            expression: float [K], [1, K] or [B, K] expression activations (None = neutral).
            transl: float [3], [1, 3] or [B, 3] global translation in metres (None = 0).
        Returns:
            :class:`ModelOutput` (vertices, bone_transforms, joints, rest_vertices), batch B.
        Raises:
            ValueError / TypeError on wrong shapes, dtypes, devices, non-finite values or shape
            values out of range.
        """
        fn = f"{type(self).__name__}.forward()"
        pose, shape, expression, transl = self._validate(fn, pose, shape, expression, transl)
        if shape is None:
            shape = self._default_shape()
        rest_v, rest_j = self._rest_geometry(shape, expression)
        bsz = _batch(pose, rest_v, rest_j, transl)
        transforms, joints = self._kinematics(pose.expand(bsz, -1, -1), rest_j, transl)
        rest_v = rest_v.expand(bsz, -1, -1)
        offsets = self._pose_offsets(pose.expand(bsz, -1, -1))
        verts = linear_blend_skinning(rest_v if offsets is None else rest_v + offsets, self.skin_weights, transforms)
        return ModelOutput(vertices=verts, bone_transforms=transforms, joints=joints, rest_vertices=rest_v)

    def template(self, shape=None) -> tuple["Float[torch.Tensor, 'V 3']", "Int[torch.Tensor, 'F 3']"]:
        """Canonical-pose mesh ``(verts [V, 3], faces [F, 3])`` = ``forward(canonical_pose)`` without
        translation, for one shape (``shape``: float [S], [1, S] or None = default)."""
        if shape is not None and isinstance(shape, torch.Tensor) and shape.ndim == 2 and shape.shape[0] != 1:
            raise ValueError(f"{type(self).__name__}.template(): shape must be [S] or [1, S], got {tuple(shape.shape)}")
        out = self.forward(self.canonical_pose()[None], shape=shape)
        return out.vertices[0], self.faces

    def relative_transforms(self, pose_from, pose_to, shape=None, transl_from=None, transl_to=None) -> torch.Tensor:
        """Bone transforms [B, J, 4, 4] carrying the mesh posed at ``pose_from`` to ``pose_to``:
        ``G(θ_to)·G(θ_from)^-1`` (same shape; poses [B or 1, J, 3])."""
        t_from, _ = self.bone_transforms(pose_from, shape, transl_from)
        t_to, _ = self.bone_transforms(pose_to, shape, transl_to)
        return relative_transforms(t_from, t_to)


def canonical_to_pose(model: ParametricModel, pose, shape=None, transl=None) -> "Float[torch.Tensor, 'B J 4 4']":
    """Bone transforms [B, J, 4, 4] mapping the canonical-pose mesh (:meth:`ParametricModel.template`)
    to ``pose``: ``G(θ)·G(θ_c)^-1``, so ``x_posed = Σ_b W_xb · T_b · x_canonical`` for any point
    ``x_canonical`` skinned with weights ``W`` (e.g. transferred from the template).

    The one source of these transforms: the avatar's posing, motion driving and the benchmark
    generator (:func:`havefun.geometry.pose_mesh`) all take them from here.

    Args:
        model: a :class:`ParametricModel`, or any model with its ``canonical_pose()`` and
            ``relative_transforms()`` (e.g. the geometry tests' synthetic limb).
        pose: float [B, J, 3] target pose; shape: [S] or [B, S]; transl: [3] or [B, 3].
    """
    if not all(callable(getattr(model, m, None)) for m in ("canonical_pose", "relative_transforms")):
        raise TypeError(f"canonical_to_pose(): model must be a ParametricModel (canonical_pose(), relative_transforms()), got {type(model).__name__}")
    canon = model.canonical_pose()[None]
    return model.relative_transforms(canon, pose, shape=shape, transl_to=transl)
