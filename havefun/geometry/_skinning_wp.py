"""Warp kernels of the skinning transfer (paper Eq. 7): nearest template triangle + barycentric
interpolation of per-vertex attributes. No gradients (``enable_backward=False``)."""

from __future__ import annotations

from .._warp import wp

__all__ = ["_closest_face_kernel", "_bary_interp_kernel", "_bary_interp_rows_kernel"]


@wp.kernel(enable_backward=False)
def _closest_face_kernel(
    mesh: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    max_dist: float,
    face_out: wp.array(dtype=wp.int32),
    bary_out: wp.array2d(dtype=wp.float32),
):
    i = wp.tid()
    q = wp.mesh_query_point_no_sign(mesh, points[i], max_dist)
    if q.result:
        face_out[i] = q.face
        # Warp's (u, v) weigh the face's first and second vertex: p = u p0 + v p1 + (1-u-v) p2
        bary_out[i, 0] = q.u
        bary_out[i, 1] = q.v
        bary_out[i, 2] = 1.0 - q.u - q.v
    else:
        face_out[i] = -1
        bary_out[i, 0] = 0.0
        bary_out[i, 1] = 0.0
        bary_out[i, 2] = 0.0


@wp.kernel(enable_backward=False)
def _bary_interp_kernel(
    faces: wp.array2d(dtype=wp.int32),
    face_idx: wp.array(dtype=wp.int32),
    bary: wp.array2d(dtype=wp.float32),
    attr: wp.array2d(dtype=wp.float32),
    out: wp.array2d(dtype=wp.float32),
):
    # one thread per (vertex, channel): consecutive threads read consecutive channels of a row
    i, c = wp.tid()
    f = face_idx[i]
    if f < 0:
        out[i, c] = 0.0
        return
    out[i, c] = (
        bary[i, 0] * attr[faces[f, 0], c] + bary[i, 1] * attr[faces[f, 1], c] + bary[i, 2] * attr[faces[f, 2], c]
    )


@wp.kernel(enable_backward=False)
def _bary_interp_rows_kernel(
    faces: wp.array2d(dtype=wp.int32),
    face_idx: wp.array(dtype=wp.int32),
    bary: wp.array2d(dtype=wp.float32),
    attr: wp.array2d(dtype=wp.float32),
    out: wp.array2d(dtype=wp.float32),
):
    # one thread per vertex, looping over the channels (the CPU launch: the (vertex, channel)
    # grid of _bary_interp_kernel costs a thread's set-up per output there); the same sums
    i = wp.tid()
    f = face_idx[i]
    n_c = out.shape[1]
    if f < 0:
        for c in range(n_c):
            out[i, c] = 0.0
        return
    a = faces[f, 0]
    b = faces[f, 1]
    d = faces[f, 2]
    w0 = bary[i, 0]
    w1 = bary[i, 1]
    w2 = bary[i, 2]
    for c in range(n_c):
        out[i, c] = w0 * attr[a, c] + w1 * attr[b, c] + w2 * attr[d, c]
