"""Warp kernels of the area-weighted vertex normals (:func:`havefun.render.vertex_normals`).

``acc[u, v] = sum over the faces (a, b, c) around v of (x_b - x_a) x (x_c - x_a)`` for every mesh
``u`` of a batch ``x [U, V, 3]``: one thread per (mesh, face) adds its unnormalised normal (twice
its area along the normal) to its three vertices. The backward pass is the explicit adjoint: with
``g = g_acc[a] + g_acc[b] + g_acc[c]``, ``e1 = x_b - x_a``, ``e2 = x_c - x_a``, the face pushes
``e2 x g`` to ``b``, ``g x e1`` to ``c`` and minus their sum to ``a``. Normalisation stays in torch.

The torch twin is :func:`havefun.render.mesh_renderer.vertex_normals_ref` (one ``index_add``).
On the CPU (one thread) the sums run in face order, deterministic; on CUDA the float atomics may
change the last bits from run to run, as torch's ``index_add`` there.
"""

from __future__ import annotations

from typing import Any

from havefun._warp import wp

__all__ = ["ACC_KERNELS", "ACC_BWD_KERNELS"]


@wp.kernel(enable_backward=False)
def _face_normal_acc_kernel(
    verts: wp.array2d(dtype=Any),  # [U, V] vec3
    faces: wp.array(dtype=wp.vec3i),  # [F]
    acc: wp.array2d(dtype=Any),  # [U, V] vec3, zero-initialised
):
    u, f = wp.tid()
    t = faces[f]
    p0 = verts[u, t[0]]
    n = wp.cross(verts[u, t[1]] - p0, verts[u, t[2]] - p0)
    wp.atomic_add(acc, u, t[0], n)
    wp.atomic_add(acc, u, t[1], n)
    wp.atomic_add(acc, u, t[2], n)


@wp.kernel(enable_backward=False)
def _face_normal_acc_bwd_kernel(
    verts: wp.array2d(dtype=Any),  # [U, V] vec3
    faces: wp.array(dtype=wp.vec3i),  # [F]
    grad_acc: wp.array2d(dtype=Any),  # [U, V] vec3
    grad_verts: wp.array2d(dtype=Any),  # [U, V] vec3, zero-initialised
):
    u, f = wp.tid()
    t = faces[f]
    p0 = verts[u, t[0]]
    e1 = verts[u, t[1]] - p0
    e2 = verts[u, t[2]] - p0
    g = grad_acc[u, t[0]] + grad_acc[u, t[1]] + grad_acc[u, t[2]]
    g1 = wp.cross(e2, g)
    g2 = wp.cross(g, e1)
    wp.atomic_add(grad_verts, u, t[1], g1)
    wp.atomic_add(grad_verts, u, t[2], g2)
    wp.atomic_sub(grad_verts, u, t[0], g1 + g2)


#: concrete overloads per vertex type (float32 / float64 for gradcheck)
ACC_KERNELS = {}
ACC_BWD_KERNELS = {}
for _v in (wp.vec3, wp.vec3d):
    ACC_KERNELS[_v] = wp.overload(_face_normal_acc_kernel, {"verts": wp.array2d(dtype=_v), "acc": wp.array2d(dtype=_v)})
    ACC_BWD_KERNELS[_v] = wp.overload(
        _face_normal_acc_bwd_kernel,
        {"verts": wp.array2d(dtype=_v), "grad_acc": wp.array2d(dtype=_v), "grad_verts": wp.array2d(dtype=_v)},
    )
del _v
