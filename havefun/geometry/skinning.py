"""Drivable skinning of the DMTet mesh (paper Eq. 7–8).

* :func:`transfer_skinning`: each extracted vertex takes the skinning weights ``W`` and expression
  blendshapes ``E`` of the closest point on the canonical template, interpolated with that point's
  barycentrics in its triangle (Eq. 7). The closest-point query runs in a Warp kernel on the BVH of
  the template (built once per device by :class:`TemplateMesh`), on the device of the mesh: no host
  round trip, recomputed whenever the mesh changes.
* :func:`lbs`: linear blend skinning, ``ṽ = Σ_b W_vb T_b (v + E_v ψ)`` (Eq. 8), checked, with the
  expression term and an exact un-pose/re-pose mode, over the one LBS formula
  (:func:`havefun.body.linear_blend_skinning`, one matmul ``W @ T`` blending the bone matrices
  per vertex, which the body models' own forward uses too). The bone transforms
  ``T_b = G_b(θ) G_b(θ_c)^-1`` come from :func:`havefun.body.canonical_to_pose`.
* :func:`canonical_bone_transforms`: ``G(θ_c)G(0)^-1`` for the exact mode.
"""

from __future__ import annotations

import torch

from havefun.body.base import linear_blend_skinning

from .._warp import arr, device_of, launch, stream_of, to_wp, wp
from ._skinning_wp import _bary_interp_kernel, _bary_interp_rows_kernel, _closest_face_kernel
from .sdf import TemplateMesh, closest_point_on_triangles_ref

__all__ = [
    "TemplateMesh",
    "transfer_skinning",
    "transfer_skinning_ref",
    "closest_faces",
    "barycentric_interpolate",
    "lbs",
    "canonical_bone_transforms",
]

_FAR = 1.0e8


def _desc(x) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, torch.Tensor) else type(x).__name__


def _template_faces(fn: str, template, device):
    if isinstance(template, TemplateMesh):
        return template.wp_mesh(device), template.faces(device), template.num_verts
    if isinstance(template, wp.Mesh):
        if str(template.device) != device_of(torch.empty(0, device=device)):
            raise ValueError(f"{fn}: template wp.Mesh is on {template.device}, mesh_verts on {device}")
        faces = wp.to_torch(template.indices).reshape(-1, 3)
        return template, faces, int(template.points.shape[0])
    raise TypeError(f"{fn}: template must be a TemplateMesh or a wp.Mesh, got {type(template).__name__}")


def closest_faces(points_nx3: torch.Tensor, template) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest template triangle of each point and the barycentrics of the closest point.

    Args:
        points_nx3: float ``[N, 3]`` (cast to float32 for the query); results on its device.
        template: a :class:`TemplateMesh` (or a ``wp.Mesh`` on the points' device).
    Returns:
        ``(face_idx int32 [N], bary float32 [N, 3])``: closest point = ``Σ_k bary[:, k] · verts[faces[face_idx, k]]``.
    """
    fn = "closest_faces()"
    if not isinstance(points_nx3, torch.Tensor) or points_nx3.ndim != 2 or points_nx3.shape[1] != 3 or not points_nx3.is_floating_point():
        raise ValueError(f"{fn}: points must be a float tensor of shape [N, 3], got {_desc(points_nx3)}")
    device = points_nx3.device
    mesh, _, _ = _template_faces(fn, template, device)
    pts = points_nx3.detach().to(torch.float32).contiguous()
    n = pts.shape[0]
    face_idx = torch.empty(n, dtype=torch.int32, device=device)
    bary = torch.empty((n, 3), dtype=torch.float32, device=device)
    if n:
        launch(
            _closest_face_kernel,
            n,
            [mesh.id, arr(pts, dtype=wp.vec3), _FAR, arr(face_idx), arr(bary)],
            device_of(pts),
            stream_of(pts),
        )
    return face_idx, bary


def barycentric_interpolate(attr_vxc: torch.Tensor, faces_fx3: torch.Tensor, face_idx_n: torch.Tensor, bary_nx3: torch.Tensor) -> torch.Tensor:
    """``out[i] = Σ_k bary[i, k] · attr[faces[face_idx[i], k]]`` in a Warp kernel (no gradient).

    Args:
        attr_vxc: float ``[V, C]`` per-vertex attributes (any trailing shape is flattened: ``[V, ...]``).
        faces_fx3: int32 ``[F, 3]``; face_idx_n: int32 ``[N]``; bary_nx3: float32 ``[N, 3]``.
    Returns:
        float32 ``[N, ...]`` (the trailing shape of ``attr_vxc``).
    """
    trailing = tuple(attr_vxc.shape[1:])
    attr = attr_vxc.detach().reshape(attr_vxc.shape[0], -1).to(torch.float32).contiguous()
    n, c = int(face_idx_n.shape[0]), int(attr.shape[1])
    out = torch.empty((n, c), dtype=torch.float32, device=attr.device)
    if n and c:
        cpu = attr.device.type == "cpu"
        launch(
            _bary_interp_rows_kernel if cpu else _bary_interp_kernel,
            n if cpu else (n, c),
            [
                arr(faces_fx3.to(torch.int32)),
                arr(face_idx_n.to(torch.int32)),
                arr(bary_nx3.to(torch.float32)),
                arr(attr),
                arr(out),
            ],
            device_of(attr),
            stream_of(attr),
        )
    return out.reshape((n,) + trailing)


def _check_attrs(fn, n_template, template_weights, template_expr, device):
    if not isinstance(template_weights, torch.Tensor) or template_weights.ndim != 2 or template_weights.shape[0] != n_template:
        raise ValueError(f"{fn}: template_weights must be a float tensor of shape [V={n_template}, J], got {_desc(template_weights)}")
    if template_weights.device != device:
        raise ValueError(f"{fn}: template_weights must be on {device} (the device of mesh_verts), got {template_weights.device}")
    if template_expr is not None:
        if not isinstance(template_expr, torch.Tensor) or template_expr.ndim != 3 or template_expr.shape[:2] != (n_template, 3):
            raise ValueError(f"{fn}: template_expr must be a float tensor of shape [V={n_template}, 3, K], got {_desc(template_expr)}")
        if template_expr.device != device:
            raise ValueError(f"{fn}: template_expr must be on {device} (the device of mesh_verts), got {template_expr.device}")


def transfer_skinning(mesh_verts, template, template_weights, template_expr=None):
    """Skinning weights and expression blendshapes of each mesh vertex from the template (Eq. 7).

    Args:
        mesh_verts: float ``[Vm, 3]`` canonical-space vertices of the extracted mesh.
        template: :class:`TemplateMesh` of the canonical template (or a ``wp.Mesh`` on the same device).
        template_weights: float ``[V, J]`` per-vertex skinning weights (rows sum to 1).
        template_expr: optional float ``[V, 3, K]`` expression blendshapes (K may be 0).
    Returns:
        ``(W float32 [Vm, J], E float32 [Vm, 3, K] or None, face_idx int32 [Vm], bary float32 [Vm, 3])``:
        the closest template point of vertex i lies in triangle ``face_idx[i]`` with barycentrics
        ``bary[i]`` (its first, second, third vertex), and ``W``/``E`` are interpolated with them.
        No gradient flows through W/E (they are piecewise-smooth lookups).
    """
    fn = "transfer_skinning()"
    if not isinstance(mesh_verts, torch.Tensor) or mesh_verts.ndim != 2 or mesh_verts.shape[1] != 3 or not mesh_verts.is_floating_point():
        raise ValueError(f"{fn}: mesh_verts must be a float tensor of shape [Vm, 3], got {_desc(mesh_verts)}")
    device = mesh_verts.device
    _, faces, n_template = _template_faces(fn, template, device)
    _check_attrs(fn, n_template, template_weights, template_expr, device)
    face_idx, bary = closest_faces(mesh_verts, template)
    weights = barycentric_interpolate(template_weights, faces, face_idx, bary)
    expr = None
    if template_expr is not None:
        expr = barycentric_interpolate(template_expr, faces, face_idx, bary)
    return weights, expr, face_idx, bary


def transfer_skinning_ref(mesh_verts, template_verts, template_faces, template_weights, template_expr=None):
    """Brute-force torch twin of :func:`transfer_skinning` (every point against every triangle).

    ``O(Vm·F)`` memory: small meshes only. Same returns; among equidistant triangles the first wins.
    """
    with torch.no_grad():
        p = mesh_verts.detach().to(torch.float32)
        faces = template_faces.long()
        tri = template_verts.to(torch.float32)[faces]
        closest, bary = closest_point_on_triangles_ref(p, tri[:, 0], tri[:, 1], tri[:, 2])
        dist = (closest - p[:, None]).square().sum(-1)
        face_idx = dist.argmin(1)
        bary = bary[torch.arange(p.shape[0], device=p.device), face_idx]
        corner = faces[face_idx]  # [Vm, 3]

        def interp(attr):
            a = attr.to(torch.float32)[corner]  # [Vm, 3, ...]
            w = bary.reshape(bary.shape + (1,) * (a.ndim - 2))
            return (a * w).sum(1)

        weights = interp(template_weights)
        expr = interp(template_expr) if template_expr is not None else None
    return weights, expr, face_idx.to(torch.int32), bary


def lbs(verts, W, transforms, E=None, expression=None, *, canonical_transforms=None):
    """Linear blend skinning of canonical-space vertices (paper Eq. 8).

    ``ṽ_v = Σ_b W_vb T_b (v + E_v ψ)``, computed as ``A = W @ T`` (the per-vertex blended 3×4
    matrix, one matmul) then ``ṽ = A[:, :3] (v + Eψ) + A[:, 3]``.

    With ``canonical_transforms = G(θ_c)G(0)^-1`` (and ``transforms = G(θ)G(0)^-1``, both rest
    relative) it instead computes ``ṽ = M_θ (M_c^-1 v + Eψ)`` with ``M = Σ_b W_vb G_b``: the
    vertex is un-posed to the rest pose with its own blended canonical matrix, the blendshapes are
    added there (where the model defines them) and it is posed again. For points on the template
    this reproduces the model's own skinning exactly, whereas blending the per-bone
    ``G_b(θ)G_b(θ_c)^-1`` (the default, as in the paper) is exact only for rigidly bound vertices.

    Args:
        verts: float ``[Vm, 3]`` or ``[B, Vm, 3]`` canonical-space vertices (differentiable).
        W: float ``[Vm, J]`` skinning weights.
        transforms: float ``[B, J, 4, 4]`` bone transforms (differentiable), e.g. from
            :func:`havefun.body.canonical_to_pose`; the bottom row is ignored (affine).
        E: optional float ``[Vm, 3, K]`` blendshapes; expression: optional ``[B, K]`` coefficients ψ.
        canonical_transforms: optional ``[B or 1, J, 4, 4]``, see above.
    Returns:
        ``[B, Vm, 3]`` posed vertices (dtype of ``verts``).
    """
    fn = "lbs()"
    if not isinstance(verts, torch.Tensor) or verts.ndim not in (2, 3) or verts.shape[-1] != 3:
        raise ValueError(f"{fn}: verts must be a float tensor [Vm, 3] or [B, Vm, 3], got {_desc(verts)}")
    vm = verts.shape[-2]
    if not isinstance(transforms, torch.Tensor) or transforms.ndim != 4 or transforms.shape[-2:] != (4, 4):
        raise ValueError(f"{fn}: transforms must be a float tensor [B, J, 4, 4], got {_desc(transforms)}")
    b, j = transforms.shape[:2]
    if not isinstance(W, torch.Tensor) or W.ndim != 2 or tuple(W.shape) != (vm, j):
        raise ValueError(f"{fn}: W must be a float tensor of shape [Vm={vm}, J={j}], got {_desc(W)}")
    if verts.ndim == 3 and verts.shape[0] not in (1, b):
        raise ValueError(f"{fn}: verts batch must be 1 or B={b}, got {tuple(verts.shape)}")
    dtype = verts.dtype
    v = verts if verts.ndim == 3 else verts[None]
    offset = None
    if (E is None) != (expression is None):
        raise ValueError(f"{fn}: give both E and expression, or neither")
    if E is not None:
        if not isinstance(E, torch.Tensor) or E.ndim != 3 or E.shape[:2] != (vm, 3):
            raise ValueError(f"{fn}: E must be a float tensor of shape [Vm={vm}, 3, K], got {_desc(E)}")
        k = E.shape[2]
        if not isinstance(expression, torch.Tensor) or tuple(expression.shape) != (b, k):
            raise ValueError(f"{fn}: expression must be a float tensor of shape [B={b}, K={k}], got {_desc(expression)}")
        if k:
            offset = torch.einsum("vck,bk->bvc", E.to(dtype), expression.to(dtype))
    w = W.to(dtype)

    def blend(t):
        return torch.matmul(w, t[..., :3, :].reshape(t.shape[0], j, 12).to(dtype)).reshape(t.shape[0], vm, 3, 4)

    if canonical_transforms is not None:
        if (
            not isinstance(canonical_transforms, torch.Tensor)
            or canonical_transforms.ndim != 4
            or canonical_transforms.shape[0] not in (1, b)
            or tuple(canonical_transforms.shape[1:]) != (j, 4, 4)
        ):
            raise ValueError(f"{fn}: canonical_transforms must be [1 or B={b}, J={j}, 4, 4], got {_desc(canonical_transforms)}")
        mc = blend(canonical_transforms)
        v = torch.linalg.solve(mc[..., :3], (v - mc[..., 3])[..., None]).squeeze(-1)  # to the rest pose
    if offset is not None:
        v = v + offset  # blendshapes: in the canonical space, or in the rest space (exact mode)
    return linear_blend_skinning(v, w, transforms.to(dtype))


def _forward_transforms(model, pose, shape, **kwargs):
    out = model.forward(pose, shape=shape, **kwargs)
    bt = getattr(out, "bone_transforms", None)
    if bt is None and isinstance(out, dict):
        bt = out.get("bone_transforms")
    if not isinstance(bt, torch.Tensor) or bt.ndim != 4 or bt.shape[-2:] != (4, 4):
        raise ValueError(f"model.forward() must return bone_transforms [B, J, 4, 4], got {_desc(bt)}")
    return bt


def canonical_bone_transforms(model, shape=None, batch: int = 1) -> torch.Tensor:
    """``G(θ_c)G(0)^-1`` ``[batch, J, 4, 4]`` of the model's canonical pose (``model.canonical_pose()``)."""
    pose_c = model.canonical_pose()
    if not isinstance(pose_c, torch.Tensor) or pose_c.ndim != 2 or pose_c.shape[1] != 3:
        raise ValueError(f"canonical_bone_transforms(): model.canonical_pose() must be [J, 3], got {_desc(pose_c)}")
    return _forward_transforms(model, pose_c[None].expand(batch, -1, -1), shape)
