"""A rigged, textured, animated binary glTF 2.0 (GLB) of a drivable avatar, written with numpy + struct.

What the file holds (one mesh node and one skin at the scene root, the skeleton beside it):

* the canonical mesh: ``POSITION``, ``NORMAL`` (unit, area weighted), ``TEXCOORD_0`` (vertices are
  split on UV seams; glTF's v runs downwards, ours upwards, so ``v_gltf = 1 - v``), uint16/uint32
  indices, and a PBR material whose base colour texture is the baked atlas (PNG, embedded);
* the skeleton: one node per bone, named as the model's bones, in the model's kinematic tree.
  Every bone's rest frame has the world axes (our pose convention: rotations are in the rest
  pose's world axes, carried by the parent) and its origin at the bone head ``h_b``: node
  translation ``h_b - h_parent`` (the root: ``h_root``), and as default rotation the model's
  canonical pose (identity for Anny and MANO, whose canonical pose is the rest pose; SMPL-X's
  A-pose otherwise). Inverse bind matrices are the inverse of the canonical-pose world matrices,
  ``translate(-h_b) · T_b(θ_c)⁻¹`` (``translate(-h_b)`` for a zero canonical pose): the canonical
  mesh is the bind pose;
* skinning: ``JOINTS_0`` (unsigned byte, or short past 256 bones) / ``WEIGHTS_0`` (float), the
  4 largest weights per vertex, renormalised to sum to one;
* expression blendshapes as morph targets (``POSITION`` displacements, sparse accessors when few
  vertices move), names in ``mesh.extras.targetNames`` (what three.js and Blender read);
* one animation per :class:`havefun.motion.Motion`: per-bone ``rotation`` channels (quaternions
  x, y, z, w — our pose ``D_b`` as the node's local rotation), the root's ``translation``
  (``h_root + transl``) and the morph ``weights`` (expressions), LINEAR interpolation at the
  motion's frame times.

With these frames, a node's local transform is exactly ``[D_b | h_b - h_parent]`` and its world
transform times its inverse bind matrix is the project's canonical-to-pose transform
``T_b(θ) · T_b(θ_c)⁻¹`` (see docs/ANIMATION.md), so a glTF viewer skins the mesh as
:func:`havefun.motion.drive` does.

:func:`read_glb` and :func:`accessor_data` read such files back (for tests and tools).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from havefun.export.bake import BakedTexture, resolve_texture
from havefun.body.base import rigid_inverse
from havefun.io import atomic_path
from havefun.motion.motion import Motion
from havefun.motion.rotations import quat_continuous, rotvec_to_quat
from havefun.render import vertex_normals

__all__ = ["export_glb", "GlbSummary", "read_glb", "accessor_data", "split_uv_seams", "top_k_weights"]

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_NP = {_FLOAT: np.float32, _UBYTE: np.uint8, _USHORT: np.uint16, _UINT: np.uint32}
_NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_GLB_MAGIC, _JSON, _BIN = 0x46546C67, 0x4E4F534A, 0x004E4942


@dataclass
class GlbSummary:
    """What :func:`export_glb` wrote."""

    path: Path
    num_vertices: int
    num_faces: int
    num_joints: int
    num_morph_targets: int
    clips: list[str]
    texture_resolution: Optional[int]
    bytes: int
    extras: dict = field(default_factory=dict)


class _Builder:
    """Accumulates the JSON document and the binary chunk."""

    def __init__(self) -> None:
        self.doc: dict = {"asset": {"version": "2.0", "generator": "havefun.export.gltf"}}
        self.blob = bytearray()

    def _list(self, key: str) -> list:
        return self.doc.setdefault(key, [])

    def view(self, data: bytes, target: Optional[int] = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        bv = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            bv["target"] = target
        self.blob += data
        views = self._list("bufferViews")
        views.append(bv)
        return len(views) - 1

    def accessor(self, arr: np.ndarray, type_: str, *, target: Optional[int] = None, minmax: bool = False, normalized: bool = False) -> int:
        ctype = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE, np.dtype(np.uint16): _USHORT, np.dtype(np.uint32): _UINT}[arr.dtype]
        n = _NCOMP[type_]
        arr = np.ascontiguousarray(arr).reshape(-1, n) if n > 1 else np.ascontiguousarray(arr).reshape(-1)
        acc = {"bufferView": self.view(arr.tobytes(), target), "componentType": ctype, "count": int(arr.shape[0]), "type": type_}
        if normalized:
            acc["normalized"] = True
        if minmax:
            a2 = arr.reshape(arr.shape[0], -1)
            acc["min"] = [v.item() for v in a2.min(0)]
            acc["max"] = [v.item() for v in a2.max(0)]
        accs = self._list("accessors")
        accs.append(acc)
        return len(accs) - 1

    def sparse_vec3(self, dense: np.ndarray) -> int:
        """A float VEC3 accessor (zeros + sparse substitution) for a morph target displacement."""
        dense = dense.astype(np.float32)
        nz = np.nonzero(np.abs(dense).max(1) > 0)[0].astype(np.uint32)
        if nz.size == 0 or nz.size * 16 >= dense.size * 4:  # sparse is not smaller: write dense
            return self.accessor(dense, "VEC3", minmax=True)
        idx_type = _USHORT if dense.shape[0] < 65536 else _UINT
        idx = nz.astype(np.uint16) if idx_type == _USHORT else nz
        acc = {
            "componentType": _FLOAT,
            "count": int(dense.shape[0]),
            "type": "VEC3",
            "min": [float(v) for v in dense.min(0)],
            "max": [float(v) for v in dense.max(0)],
            "sparse": {
                "count": int(nz.size),
                "indices": {"bufferView": self.view(idx.tobytes()), "componentType": idx_type},
                "values": {"bufferView": self.view(np.ascontiguousarray(dense[nz]).tobytes())},
            },
        }
        accs = self._list("accessors")
        accs.append(acc)
        return len(accs) - 1

    def add(self, key: str, obj: dict) -> int:
        lst = self._list(key)
        lst.append(obj)
        return len(lst) - 1

    def glb(self) -> bytes:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        js = json.dumps(self.doc, separators=(",", ":")).encode("utf-8")
        js += b" " * ((4 - len(js) % 4) % 4)
        total = 12 + 8 + len(js) + 8 + len(self.blob)
        return b"".join(
            [
                struct.pack("<III", _GLB_MAGIC, 2, total),
                struct.pack("<II", len(js), _JSON),
                js,
                struct.pack("<II", len(self.blob), _BIN),
                bytes(self.blob),
            ]
        )


# ------------------------------------------------------------------------------------------ helpers
def split_uv_seams(faces: torch.Tensor, face_uv: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One glTF vertex per distinct (position, uv) corner pair.

    Returns:
        ``(src_vertex [N], src_uv [N], new_faces [F, 3])`` int64: vertex ``i`` of the output takes
        position/weights from ``src_vertex[i]`` and texture coordinates from ``src_uv[i]``.
    """
    f = faces.detach().cpu().numpy().astype(np.int64).reshape(-1)
    t = face_uv.detach().cpu().numpy().astype(np.int64).reshape(-1)
    key = f * (int(t.max()) + 1) + t
    uniq, inv = np.unique(key, return_inverse=True)
    return uniq // (int(t.max()) + 1), uniq % (int(t.max()) + 1), inv.reshape(-1, 3)


def top_k_weights(W: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights per row of ``W [V, J]`` and their joint indices, renormalised.

    Returns ``(joints int64 [V, k], weights float32 [V, k])``; unused slots have weight 0 and joint 0;
    the float32 rows sum to one to rounding (the largest weight absorbs the residual).
    """
    W = np.asarray(W, dtype=np.float64)
    k = min(k, W.shape[1])
    idx = np.argsort(-W, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(W, idx, 1).clip(min=0)
    s = w.sum(1, keepdims=True)
    bad = s[:, 0] <= 0
    w = np.where(bad[:, None], np.eye(1, k).repeat(W.shape[0], 0), w / np.where(s > 0, s, 1))
    idx = np.where(w > 0, idx, 0)
    idx[bad, 0] = 0
    w32 = w.astype(np.float32)
    w32[:, 0] += (1.0 - w32.astype(np.float64).sum(1)).astype(np.float32)
    if k < 4:
        idx = np.pad(idx, ((0, 0), (0, 4 - k)))
        w32 = np.pad(w32, ((0, 0), (0, 4 - k)))
    return idx, w32


def _unit_normals(verts: torch.Tensor, faces: torch.Tensor) -> np.ndarray:
    n = vertex_normals(verts.detach().double().cpu(), faces.detach().cpu()).numpy()
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 1e-9, n / np.maximum(ln, 1e-12), np.array([0.0, 1.0, 0.0]))
    n = n.astype(np.float32)
    return n / np.linalg.norm(n.astype(np.float64), axis=1, keepdims=True).astype(np.float32)


def _quat_track(pose_tj3: torch.Tensor) -> np.ndarray:
    q = quat_continuous(rotvec_to_quat(pose_tj3.double()), dim=0)
    q = q / q.norm(dim=-1, keepdim=True)
    return q.float().numpy()


def _check_clip_names(motions) -> list[str]:
    names = []
    for m in motions:
        n = m.name
        k = 2
        while n in names:
            n = f"{m.name}_{k}"
            k += 1
        names.append(n)
    return names


# ------------------------------------------------------------------------------------------ export
def export_glb(
    mesh,
    path,
    motions: Sequence = (),
    *,
    texture_resolution: int = 1024,
    baked: Optional[BakedTexture] = None,
    morph_targets: bool = True,
    name: Optional[str] = None,
) -> GlbSummary:
    """Write ``mesh`` (a :class:`havefun.motion.DrivableMesh`) and its ``motions`` as a rigged GLB.

    Args:
        mesh: the drivable avatar (canonical verts, faces, W, E, model, shape, colour source).
        path: the ``.glb`` to write (atomically).
        motions: :class:`havefun.motion.Motion` clips (bones matched by name; duplicate names get
            a suffix).
        texture_resolution: atlas size when the colour comes from ``mesh.color_fn``.
        baked: a precomputed :class:`BakedTexture` (e.g. shared with the OBJ export).
        morph_targets: write the expression blendshapes (body) as morph targets.
        name: the mesh name (default ``mesh.name``).
    Returns:
        a :class:`GlbSummary`.
    """
    fn = "export_glb()"
    for m in motions:
        if not isinstance(m, Motion):
            raise TypeError(f"{fn}: motions must be havefun.motion.Motion objects, got {type(m).__name__}")
    model = mesh.model
    names = list(model.joint_names)
    parents = [int(p) for p in model.parents.tolist()]
    J = len(names)
    if baked is None:
        baked = resolve_texture(mesh, texture_resolution)

    # ---- vertices (split on UV seams)
    V = mesh.num_verts
    if baked is not None:
        src_v, src_t, faces_new = split_uv_seams(mesh.faces, baked.face_uv)
        uv = baked.uv.numpy().astype(np.float64)[src_t]
        texcoord = np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1).astype(np.float32)
    else:
        src_v, faces_new, texcoord = np.arange(V), mesh.faces.cpu().numpy().astype(np.int64), None
    pos = mesh.verts.detach().cpu().numpy().astype(np.float32)[src_v]
    nrm = _unit_normals(mesh.verts, mesh.faces)[src_v]
    joints_vk, weights_vk = top_k_weights(mesh.W.detach().cpu().numpy()[src_v], 4)

    b = _Builder()
    attrs = {
        "POSITION": b.accessor(pos, "VEC3", target=_ARRAY_BUFFER, minmax=True),
        "NORMAL": b.accessor(nrm, "VEC3", target=_ARRAY_BUFFER),
    }
    if texcoord is not None:
        attrs["TEXCOORD_0"] = b.accessor(texcoord, "VEC2", target=_ARRAY_BUFFER)
    attrs["JOINTS_0"] = b.accessor(joints_vk.astype(np.uint8 if J <= 256 else np.uint16), "VEC4", target=_ARRAY_BUFFER)
    attrs["WEIGHTS_0"] = b.accessor(weights_vk, "VEC4", target=_ARRAY_BUFFER)
    n_out = pos.shape[0]
    idx_dtype = np.uint16 if n_out < 65535 else np.uint32
    indices = b.accessor(faces_new.astype(idx_dtype).reshape(-1), "SCALAR", target=_ELEMENT_ARRAY_BUFFER)

    # ---- material
    prim: dict = {"attributes": attrs, "indices": indices, "mode": 4}
    if baked is not None:
        img = b.add("images", {"bufferView": b.view(baked.png_bytes()), "mimeType": "image/png", "name": "albedo"})
        smp = b.add("samplers", {"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071})
        tex = b.add("textures", {"source": img, "sampler": smp})
        mat = {"name": "avatar", "pbrMetallicRoughness": {"baseColorTexture": {"index": tex}, "metallicFactor": 0.0, "roughnessFactor": 0.9}}
    else:
        mat = {"name": "avatar", "pbrMetallicRoughness": {"baseColorFactor": [0.7, 0.7, 0.7, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.9}}
    prim["material"] = b.add("materials", mat)

    # ---- morph targets
    target_names: list[str] = []
    E = mesh.E if morph_targets else None
    if E is not None and E.shape[2] > 0:
        E_np = E.detach().cpu().numpy().astype(np.float32)[src_v]  # [N, 3, K]
        prim["targets"] = [{"POSITION": b.sparse_vec3(E_np[:, :, k])} for k in range(E_np.shape[2])]
        target_names = list(model.expression_names)[: E_np.shape[2]]
    mesh_obj: dict = {"name": name or mesh.name, "primitives": [prim]}
    if target_names:
        mesh_obj["weights"] = [0.0] * len(target_names)
        mesh_obj["extras"] = {"targetNames": target_names}
    b.add("meshes", mesh_obj)

    # ---- skeleton
    sh = None if mesh.shape is None else mesh.shape.reshape(1, -1).to(model.device)
    with torch.no_grad():
        heads = model.rest_joints(sh)[0].double().cpu().numpy()
    mesh_node = b.add("nodes", {"name": name or mesh.name, "mesh": 0, "skin": 0})
    first_joint = mesh_node + 1
    kids: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        kids.setdefault(p, []).append(j)
    canon = model.canonical_pose().detach().cpu().double()  # [J, 3] the bind pose
    canon_q = _quat_track(canon[None])[0]
    for j in range(J):
        p = parents[j]
        t = heads[j] - (heads[p] if p >= 0 else 0.0)
        node = {"name": names[j], "translation": [float(x) for x in t]}
        if float(canon[j].norm()) > 0.0:
            node["rotation"] = [float(x) for x in canon_q[j]]
        if kids.get(j):
            node["children"] = [first_joint + c for c in kids[j]]
        b.add("nodes", node)
    ibm = np.tile(np.eye(4, dtype=np.float64), (J, 1, 1))
    ibm[:, :3, 3] = -heads
    if bool(canon.any()):  # IBM_b = translate(-h_b) · T_b(θ_c)^-1
        with torch.no_grad():
            t_c, _ = model.bone_transforms(canon[None].to(model.device, model.dtype), shape=sh)
        ibm = ibm @ rigid_inverse(t_c[0].double().cpu()).numpy()
    ibm_acc = b.accessor(np.ascontiguousarray(ibm.transpose(0, 2, 1)).astype(np.float32).reshape(-1), "MAT4")  # column-major
    b.add("skins", {"name": "skeleton", "joints": [first_joint + j for j in range(J)], "inverseBindMatrices": ibm_acc, "skeleton": first_joint})
    b.doc["scenes"] = [{"name": "avatar", "nodes": [mesh_node, first_joint]}]
    b.doc["scene"] = 0

    # ---- animations
    clip_names = _check_clip_names(motions)
    for m, cname in zip(motions, clip_names):
        pose, transl, expr = m.for_model(model, strict=False)
        pose, transl = pose.cpu(), transl.cpu()
        times = m.times.numpy().astype(np.float32)
        if m.num_frames == 1:  # a single pose: hold it for one frame
            times = np.array([0.0, 1.0 / m.fps], np.float32)
            pose, transl = pose.repeat(2, 1, 1), transl.repeat(2, 1)
            expr = None if expr is None else expr.repeat(2, 1)
        t_acc = b.accessor(times, "SCALAR", minmax=True)
        samplers, channels = [], []
        quats = _quat_track(pose)  # [T, J, 4]
        moving = ((pose.double() - canon[None]).norm(dim=-1) > 1e-7).any(0)  # differs from the node's default rotation
        for j in range(J):
            if not bool(moving[j]) and j != 0:
                continue
            samplers.append({"input": t_acc, "output": b.accessor(np.ascontiguousarray(quats[:, j]), "VEC4"), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": first_joint + j, "path": "rotation"}})
        root_t = (heads[0][None] + transl.double().numpy()).astype(np.float32)
        samplers.append({"input": t_acc, "output": b.accessor(root_t, "VEC3"), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": first_joint, "path": "translation"}})
        if target_names:
            w = np.zeros((len(times), len(target_names)), np.float32)
            if expr is not None:
                w[:, : expr.shape[1]] = expr.cpu().numpy()[:, : len(target_names)]
            samplers.append({"input": t_acc, "output": b.accessor(w.reshape(-1), "SCALAR"), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": mesh_node, "path": "weights"}})
        b.add("animations", {"name": cname, "samplers": samplers, "channels": channels})

    data = b.glb()
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return GlbSummary(
        path=path,
        num_vertices=int(n_out),
        num_faces=int(faces_new.shape[0]),
        num_joints=J,
        num_morph_targets=len(target_names),
        clips=clip_names,
        texture_resolution=None if baked is None else int(baked.image.shape[0]),
        bytes=len(data),
    )


# ------------------------------------------------------------------------------------------ reading
def read_glb(path) -> tuple[dict, bytes]:
    """``(json document, binary chunk)`` of a GLB file (validates the header)."""
    data = Path(path).read_bytes()
    if len(data) < 20:
        raise ValueError(f"read_glb(): {path} is too short for a GLB ({len(data)} bytes)")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ValueError(f"read_glb(): {path} is not a glTF 2.0 binary (magic {magic:#x}, version {version})")
    if total != len(data):
        raise ValueError(f"read_glb(): {path} header says {total} bytes, file has {len(data)}")
    off, doc, blob = 12, None, b""
    while off < len(data):
        n, kind = struct.unpack_from("<II", data, off)
        chunk = data[off + 8: off + 8 + n]
        if kind == _JSON:
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == _BIN:
            blob = bytes(chunk)
        off += 8 + n
    if doc is None:
        raise ValueError(f"read_glb(): {path} has no JSON chunk")
    return doc, blob


def _view_bytes(doc: dict, blob: bytes, view: int) -> bytes:
    bv = doc["bufferViews"][view]
    o = bv.get("byteOffset", 0)
    return blob[o: o + bv["byteLength"]]


def accessor_data(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """The data of accessor ``index`` as ``[count, components]`` (``[count]`` for scalars), sparse
    accessors densified (tightly packed views only, as :func:`export_glb` writes them)."""
    acc = doc["accessors"][index]
    dt = _NP[acc["componentType"]]
    n = _NCOMP[acc["type"]]
    count = acc["count"]
    if "bufferView" in acc:
        raw = _view_bytes(doc, blob, acc["bufferView"])
        o = acc.get("byteOffset", 0)
        arr = np.frombuffer(raw, dtype=dt, count=count * n, offset=o).copy()
    else:
        arr = np.zeros(count * n, dtype=dt)
    arr = arr.reshape(count, n) if n > 1 else arr
    sp = acc.get("sparse")
    if sp:
        idx = np.frombuffer(_view_bytes(doc, blob, sp["indices"]["bufferView"]), dtype=_NP[sp["indices"]["componentType"]], count=sp["count"])
        vals = np.frombuffer(_view_bytes(doc, blob, sp["values"]["bufferView"]), dtype=dt, count=sp["count"] * n)
        arr[idx.astype(np.int64)] = vals.reshape(sp["count"], n) if n > 1 else vals
    return arr
