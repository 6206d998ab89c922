"""Synthetic meshes and a tiny parametric model for tests and benchmarks (no model data needed).

:class:`SyntheticLimbModel` follows the ``havefun.body`` ``ParametricModel`` interface
(``faces``, ``skin_weights``, ``expr_dirs``, ``template()``, ``forward()``, ``canonical_pose()``):
a watertight capsule along +X with a chain of bones, smooth skinning weights and a few smooth
expression blendshapes, so the geometry code can be exercised end to end without Anny.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import roma
import torch

from havefun.body.base import linear_blend_skinning, relative_transforms

__all__ = ["capsule_mesh", "icosphere", "SyntheticLimbModel", "ModelOutput"]


def capsule_mesh(length: float = 1.0, radius: float = 0.15, n_around: int = 24, n_cap: int = 6, n_body: int = 16):
    """Watertight, outward-oriented capsule along +X from ``x = 0`` to ``x = length``.

    Returns:
        ``(verts float32 [V, 3], faces int64 [F, 3])``; the two poles are single vertices.
    """
    # (x, r) profile from the -X pole to the +X pole, poles excluded
    rings = [(radius - radius * math.cos(math.pi / 2 * i / n_cap), radius * math.sin(math.pi / 2 * i / n_cap)) for i in range(1, n_cap + 1)]
    body = length - 2 * radius
    for i in range(1, n_body):
        rings.append((radius + body * i / n_body, radius))
    rings += [(length - x, r) for (x, r) in reversed(rings[:n_cap])]
    phi = torch.arange(n_around, dtype=torch.float64) * 2 * math.pi / n_around
    verts = [torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)]
    for x, r in rings:
        verts.append(torch.stack([torch.full_like(phi, x), r * torch.cos(phi), r * torch.sin(phi)], -1))
    verts.append(torch.tensor([[length, 0.0, 0.0]], dtype=torch.float64))
    verts = torch.cat(verts, 0)
    n_rings = len(rings)
    last = 1 + n_rings * n_around
    faces = []
    j = torch.arange(n_around)
    jn = (j + 1) % n_around
    # -X pole fan: the outward normal points to -X
    faces.append(torch.stack([torch.zeros_like(j), 1 + jn, 1 + j], -1))
    for r in range(n_rings - 1):
        a, b = 1 + r * n_around, 1 + (r + 1) * n_around
        faces.append(torch.stack([a + j, a + jn, b + j], -1))
        faces.append(torch.stack([a + jn, b + jn, b + j], -1))
    a = 1 + (n_rings - 1) * n_around
    faces.append(torch.stack([torch.full_like(j, last), a + j, a + jn], -1))
    faces = torch.cat(faces, 0)
    return verts.to(torch.float32), faces.to(torch.int64)


def icosphere(subdivisions: int = 2, radius: float = 1.0):
    """Outward-oriented icosphere. Returns ``(verts float32 [V, 3], faces int64 [F, 3])``."""
    t = (1.0 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]  # fmt: skip
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]  # fmt: skip
    verts = [list(map(float, x)) for x in v]
    faces = f
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                cache[key] = len(verts)
                verts.append([(verts[a][k] + verts[b][k]) / 2 for k in range(3)])
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    vt = torch.tensor(verts, dtype=torch.float64)
    vt = vt / vt.norm(dim=-1, keepdim=True) * radius
    return vt.to(torch.float32), torch.tensor(faces, dtype=torch.int64)


@dataclass
class ModelOutput:
    vertices: torch.Tensor
    bone_transforms: torch.Tensor
    rest_vertices: torch.Tensor


class SyntheticLimbModel(torch.nn.Module):
    """A capsule "limb" along +X skinned to a chain of ``num_bones`` bones (ParametricModel-like).

    * rest pose (θ = 0): the straight capsule from ``x = 0`` to ``x = length``; bone ``j``'s joint
      sits at ``x = j · length / num_bones`` and its parent is ``j - 1``.
    * skinning weights: products of sigmoids of ``x`` around each joint (smooth, rows sum to 1).
    * expression blendshapes (``num_expr``): smooth bumps along the normals and a sideways shift.
    * canonical pose: every non-root joint bent by ``canonical_bend`` radians about +Z (the
      analogue of the A-pose: it is not the rest pose).
    """

    def __init__(self, num_bones: int = 3, length: float = 1.0, radius: float = 0.15, num_expr: int = 2,
                 canonical_bend: float = 0.35, blend_width: float = 0.05, **mesh_kw):
        super().__init__()
        verts, faces = capsule_mesh(length, radius, **mesh_kw)
        self.num_bones = num_bones
        self.parents = [-1] + list(range(num_bones - 1))
        joints = torch.zeros(num_bones, 3)
        joints[:, 0] = torch.arange(num_bones, dtype=torch.float32) * length / num_bones
        self.register_buffer("joints", joints)
        self.register_buffer("rest_verts", verts)
        self.register_buffer("faces", faces)
        x = verts[:, 0]
        s = [torch.sigmoid((x - joints[j, 0]) / blend_width) for j in range(1, num_bones)]
        w, rest = [], torch.ones_like(x)
        for j in range(num_bones):
            if j < num_bones - 1:
                w.append(rest * (1 - s[j]))
                rest = rest * s[j]
            else:
                w.append(rest)
        self.register_buffer("skin_weights", torch.stack(w, -1))
        normal = torch.zeros_like(verts)
        normal[:, 1:] = verts[:, 1:] / verts[:, 1:].norm(dim=-1, keepdim=True).clamp(min=1e-6)
        dirs = []
        for k in range(num_expr):
            c = length * (0.3 + 0.5 * k / max(num_expr - 1, 1))
            bump = torch.exp(-((x - c) / (0.1 * length)) ** 2)[:, None]
            dirs.append(0.02 * bump * (normal if k % 2 == 0 else torch.tensor([0.0, 1.0, 0.0])))
        self.register_buffer("expr_dirs", torch.stack(dirs, -1) if dirs else torch.zeros(verts.shape[0], 3, 0))
        self.canonical_bend = canonical_bend

    @property
    def num_joints(self) -> int:
        return self.num_bones

    def canonical_pose(self) -> torch.Tensor:
        pose = torch.zeros(self.num_bones, 3, device=self.joints.device)
        pose[1:, 2] = self.canonical_bend
        return pose

    def template(self, shape=None):
        out = self.forward(self.canonical_pose()[None], shape=shape)
        return out.vertices[0], self.faces

    def relative_transforms(self, pose_from, pose_to, shape=None, transl_from=None, transl_to=None) -> torch.Tensor:
        """``G(θ_to)·G(θ_from)^-1`` [B, J, 4, 4] (as :meth:`havefun.body.ParametricModel.relative_transforms`)."""
        t_from = self.forward(pose_from, shape=shape, transl=transl_from).bone_transforms
        t_to = self.forward(pose_to, shape=shape, transl=transl_to).bone_transforms
        return relative_transforms(t_from, t_to)

    def forward(self, pose, shape=None, expression=None, transl=None) -> ModelOutput:
        b = pose.shape[0]
        dtype = pose.dtype
        rot = roma.rotvec_to_rotmat(pose)  # [B, J, 3, 3]
        joints = self.joints.to(dtype)
        g = []
        for j in range(self.num_bones):
            m = torch.eye(4, dtype=dtype, device=pose.device).repeat(b, 1, 1)
            m[:, :3, :3] = rot[:, j]
            p = self.parents[j]
            m[:, :3, 3] = joints[j] - (joints[p] if p >= 0 else 0)
            g.append(m if p < 0 else g[p] @ m)
        g = torch.stack(g, 1)  # [B, J, 4, 4] world transforms G(θ)
        rest_rel = g.clone()
        rest_rel[..., :3, 3] = g[..., :3, 3] - (g[..., :3, :3] @ joints[None, :, :, None]).squeeze(-1)
        if transl is not None:
            rest_rel[..., :3, 3] = rest_rel[..., :3, 3] + transl[:, None].to(dtype)
        rest = self.rest_verts.to(dtype)[None].expand(b, -1, -1)
        if expression is not None and self.expr_dirs.shape[-1]:
            rest = rest + torch.einsum("vck,bk->bvc", self.expr_dirs.to(dtype), expression.to(dtype))
        verts = linear_blend_skinning(rest, self.skin_weights.to(dtype), rest_rel)
        return ModelOutput(vertices=verts, bone_transforms=rest_rel, rest_vertices=rest)
