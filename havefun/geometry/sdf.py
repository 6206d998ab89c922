"""Signed distance to a triangle mesh (Warp BVH queries), and the cached Warp mesh wrapper.

Sign convention: **negative inside**, positive outside (``docs/GEOMETRY.md``). Inside is decided
by the generalised winding number (``sign="winding"``, robust for meshes with small holes such
as the hand's open wrist: a point is inside when the winding number exceeds 0.5) or by Warp's
three-ray majority vote (``sign="raycast"``, watertight meshes only).
"""

from __future__ import annotations

import math

import torch

from .._warp import arr, device_of, launch, stream_of, to_wp, wp

__all__ = [
    "TemplateMesh",
    "mesh_sdf",
    "mesh_sdf_ref",
    "closest_point_on_triangles_ref",
    "winding_number_ref",
]

#: query radius used for "unbounded" closest-point queries (world units)
_FAR = 1.0e8


def _check_mesh(fn: str, verts, faces):
    if not isinstance(verts, torch.Tensor) or verts.ndim != 2 or verts.shape[1] != 3 or not verts.is_floating_point():
        got = f"{verts.dtype} {tuple(verts.shape)}" if isinstance(verts, torch.Tensor) else type(verts).__name__
        raise ValueError(f"{fn}: verts must be a float tensor of shape [V, 3], got {got}")
    if (
        not isinstance(faces, torch.Tensor)
        or faces.ndim != 2
        or faces.shape[1] != 3
        or faces.dtype not in (torch.int32, torch.int64)
    ):
        got = f"{faces.dtype} {tuple(faces.shape)}" if isinstance(faces, torch.Tensor) else type(faces).__name__
        raise ValueError(f"{fn}: faces must be an int32/int64 tensor of shape [F, 3], got {got}")
    if faces.shape[0] == 0:
        raise ValueError(f"{fn}: faces must be non-empty, got shape {tuple(faces.shape)}")


class TemplateMesh:
    """A triangle mesh with its Warp BVH (``wp.Mesh``) built once per device and kept.

    Args:
        verts_vx3: float ``[V, 3]`` vertex positions (stored as float32).
        faces_fx3: integer ``[F, 3]`` triangles (stored as int32).

    ``wp_mesh(device)`` returns the cached ``wp.Mesh`` on that device (built on first use, on the
    torch stream of that device); ``update(verts)`` moves the vertices (same count) and refits
    every cached BVH in place — cheap, no rebuild, no host round trip.
    """

    def __init__(self, verts_vx3: torch.Tensor, faces_fx3: torch.Tensor):
        _check_mesh("TemplateMesh()", verts_vx3, faces_fx3)
        self._verts = {verts_vx3.device: verts_vx3.detach().to(torch.float32).contiguous().clone()}
        self._faces = {verts_vx3.device: faces_fx3.to(device=verts_vx3.device, dtype=torch.int32).contiguous()}
        self._meshes: dict[tuple[torch.device, bool], tuple[object, object, object]] = {}
        self.num_verts = int(verts_vx3.shape[0])
        self.num_faces = int(faces_fx3.shape[0])

    @staticmethod
    def _key(device) -> torch.device:
        device = torch.device(device)
        if device.type == "cuda" and device.index is None:
            device = torch.device("cuda", torch.cuda.current_device())
        return device

    def verts(self, device=None) -> torch.Tensor:
        """float32 ``[V, 3]`` vertices on ``device`` (default: where the mesh was made)."""
        if device is None:
            return next(iter(self._verts.values()))
        device = self._key(device)
        if device not in self._verts:
            self._verts[device] = next(iter(self._verts.values())).to(device)
        return self._verts[device]

    def faces(self, device=None) -> torch.Tensor:
        """int32 ``[F, 3]`` triangles on ``device``."""
        if device is None:
            return next(iter(self._faces.values()))
        device = self._key(device)
        if device not in self._faces:
            self._faces[device] = next(iter(self._faces.values())).to(device)
        return self._faces[device]

    def wp_mesh(self, device, winding_number: bool = False):
        """The ``wp.Mesh`` on ``device`` (``support_winding_number`` when asked for)."""
        device = self._key(device)
        key = (device, bool(winding_number))
        if key not in self._meshes:
            verts, faces = self.verts(device), self.faces(device)
            points = to_wp(verts, dtype=wp.vec3)
            indices = to_wp(faces.reshape(-1))
            stream = stream_of(verts)
            if stream is None:
                mesh = wp.Mesh(points=points, indices=indices, support_winding_number=bool(winding_number))
            else:
                with wp.ScopedStream(stream):
                    mesh = wp.Mesh(points=points, indices=indices, support_winding_number=bool(winding_number))
            self._meshes[key] = (mesh, points, indices)
        return self._meshes[key][0]

    @torch.no_grad()
    def update(self, verts_vx3: torch.Tensor) -> None:
        """Move the vertices (``[V, 3]``, same V) and refit every cached BVH."""
        if not isinstance(verts_vx3, torch.Tensor) or tuple(verts_vx3.shape) != (self.num_verts, 3):
            raise ValueError(
                f"TemplateMesh.update(): verts must have shape ({self.num_verts}, 3), got {tuple(getattr(verts_vx3, 'shape', ()))}"
            )
        for device, buf in self._verts.items():
            buf.copy_(verts_vx3.detach().to(device=device, dtype=torch.float32))
        for (device, _), (mesh, _, _) in self._meshes.items():
            stream = stream_of(self._verts[device])
            if stream is None:
                mesh.refit()
            else:
                with wp.ScopedStream(stream):
                    mesh.refit()

    def __repr__(self) -> str:
        return f"TemplateMesh(verts={self.num_verts}, faces={self.num_faces}, devices={sorted(str(d) for d in self._verts)})"


@wp.kernel(enable_backward=False)
def _sdf_winding_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float, out: wp.array(dtype=float)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist, 2.0, 0.5)
    if q.result:
        out[i] = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v)) * q.sign
    else:
        out[i] = max_dist


@wp.kernel(enable_backward=False)
def _sdf_raycast_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), max_dist: float, out: wp.array(dtype=float)):
    i = wp.tid()
    p = points[i]
    q = wp.mesh_query_point(mesh, p, max_dist)
    if q.result:
        out[i] = wp.length(p - wp.mesh_eval_position(mesh, q.face, q.u, q.v)) * q.sign
    else:
        out[i] = max_dist


def mesh_sdf(points_nx3: torch.Tensor, verts_vx3=None, faces_fx3=None, *, mesh: TemplateMesh | None = None, sign: str = "winding") -> torch.Tensor:
    """Signed distance of each point to a triangle mesh (Warp BVH; CPU or CUDA).

    Args:
        points_nx3: float ``[N, 3]`` query points (world units); the result is on their device.
        verts_vx3, faces_fx3: the mesh (float ``[V, 3]``, integer ``[F, 3]``, outward oriented),
            or pass ``mesh=`` a :class:`TemplateMesh` (its BVH is reused).
        sign: ``"winding"`` (generalised winding number > 0.5 is inside; tolerates holes) or
            ``"raycast"`` (Warp's three-ray vote; watertight meshes).
    Returns:
        float32 ``[N]``: distance to the closest surface point, negative inside. No gradient.
    """
    fn = "mesh_sdf()"
    if not isinstance(points_nx3, torch.Tensor) or points_nx3.ndim != 2 or points_nx3.shape[1] != 3 or not points_nx3.is_floating_point():
        got = f"{points_nx3.dtype} {tuple(points_nx3.shape)}" if isinstance(points_nx3, torch.Tensor) else type(points_nx3).__name__
        raise ValueError(f"{fn}: points must be a float tensor of shape [N, 3], got {got}")
    if sign not in ("winding", "raycast"):
        raise ValueError(f"{fn}: sign must be 'winding' or 'raycast', got {sign!r}")
    if mesh is None:
        if verts_vx3 is None or faces_fx3 is None:
            raise ValueError(f"{fn}: give verts and faces, or mesh=TemplateMesh(...)")
        mesh = TemplateMesh(verts_vx3.to(points_nx3.device), faces_fx3.to(points_nx3.device))
    elif not isinstance(mesh, TemplateMesh):
        raise TypeError(f"{fn}: mesh must be a TemplateMesh, got {type(mesh).__name__}")
    pts = points_nx3.detach().to(torch.float32).contiguous()
    out = torch.empty(pts.shape[0], dtype=torch.float32, device=pts.device)
    if pts.shape[0]:
        wmesh = mesh.wp_mesh(pts.device, winding_number=(sign == "winding"))
        launch(
            _sdf_winding_kernel if sign == "winding" else _sdf_raycast_kernel,
            pts.shape[0],
            [wmesh.id, arr(pts, dtype=wp.vec3), _FAR, arr(out)],
            device_of(pts),
            stream_of(pts),
        )
    return out


# ----------------------------------------------------------------------------- torch references


def closest_point_on_triangles_ref(p_nx3: torch.Tensor, a_fx3: torch.Tensor, b_fx3: torch.Tensor, c_fx3: torch.Tensor):
    """Closest point of every point to every triangle (Ericson's region test), brute force.

    Args:
        p_nx3: ``[N, 3]`` points; a_fx3, b_fx3, c_fx3: ``[F, 3]`` triangle corners.
    Returns:
        ``(closest [N, F, 3], bary [N, F, 3])`` with ``closest = bary·(a, b, c)``. No gradient.
    """
    p = p_nx3[:, None, :]
    a, b, c = a_fx3[None], b_fx3[None], c_fx3[None]
    ab, ac, ap = b - a, c - a, p - a
    bp, cp = p - b, p - c

    def dot(x, y):
        return (x * y).sum(-1)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def safe(x):
        return torch.where(x.abs() > 0, x, torch.ones_like(x))

    one, zero = torch.ones_like(d1), torch.zeros_like(d1)
    denom = safe(va + vb + vc)
    v_in, w_in = vb / denom, vc / denom
    bary = torch.stack([1 - v_in - w_in, v_in, w_in], -1)

    def put(mask, u, v, w):
        nonlocal bary
        bary = torch.where(mask[..., None], torch.stack([u, v, w], -1), bary)

    # lowest priority first, the vertex regions last (they win, as in Ericson's early returns)
    w_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - w_bc, w_bc)
    w_ac = d2 / safe(d2 - d6)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - w_ac, zero, w_ac)
    put((d6 >= 0) & (d5 <= d6), zero, zero, one)
    v_ab = d1 / safe(d1 - d3)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - v_ab, v_ab, zero)
    put((d3 >= 0) & (d4 <= d3), zero, one, zero)
    put((d1 <= 0) & (d2 <= 0), one, zero, zero)
    closest = bary[..., 0:1] * a + bary[..., 1:2] * b + bary[..., 2:3] * c
    return closest, bary


def winding_number_ref(p_nx3: torch.Tensor, verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> torch.Tensor:
    """Generalised winding number of each point (van Oosterom–Strackee solid angles), ``[N]``."""
    tri = verts_vx3[faces_fx3.long()]  # [F, 3, 3]
    a = tri[None, :, 0] - p_nx3[:, None]
    b = tri[None, :, 1] - p_nx3[:, None]
    c = tri[None, :, 2] - p_nx3[:, None]
    la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
    det = (a * torch.linalg.cross(b, c, dim=-1)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return (2 * torch.atan2(det, den)).sum(-1) / (4 * math.pi)


def mesh_sdf_ref(points_nx3: torch.Tensor, verts_vx3: torch.Tensor, faces_fx3: torch.Tensor) -> torch.Tensor:
    """Brute-force twin of :func:`mesh_sdf` (winding-number sign), for small meshes; ``[N]``."""
    tri = verts_vx3[faces_fx3.long()]
    closest, _ = closest_point_on_triangles_ref(points_nx3, tri[:, 0], tri[:, 1], tri[:, 2])
    dist = (closest - points_nx3[:, None]).norm(dim=-1).min(-1).values
    inside = winding_number_ref(points_nx3, verts_vx3, faces_fx3) > 0.5
    return torch.where(inside, -dist, dist)
