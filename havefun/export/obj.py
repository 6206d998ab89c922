"""Wavefront OBJ + MTL + PNG export of an avatar (for tools without skinning).

``export_obj(mesh, "out/avatar.obj")`` writes ``avatar.obj`` (``v``, ``vt``, ``vn``, ``f v/vt/vn``,
``usemtl``), ``avatar.mtl`` (``map_Kd avatar.png``) and ``avatar.png`` next to each other, each
atomically. UVs are in OBJ's own convention (v = 0 at the bottom of the image), which is the
project's. The mesh is written in the canonical pose unless posed vertices are given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import torch

from havefun.export.bake import BakedTexture, resolve_texture
from havefun.io import atomic_path
from havefun.render import vertex_normals

__all__ = ["export_obj", "read_obj"]


def export_obj(
    mesh,
    path,
    *,
    texture_resolution: int = 1024,
    baked: Optional[BakedTexture] = None,
    verts: Optional[torch.Tensor] = None,
) -> dict[str, Path]:
    """Write ``mesh`` (a :class:`havefun.motion.DrivableMesh`) as OBJ + MTL + PNG.

    Args:
        mesh: the avatar; path: the ``.obj`` path (the ``.mtl`` and ``.png`` share its stem).
        texture_resolution: atlas size when the colour comes from ``mesh.color_fn``.
        baked: a precomputed :class:`BakedTexture` (shared with the GLB export).
        verts: optional float ``[V, 3]`` vertices to write instead of the canonical ones (a posed frame).
    Returns:
        ``{"obj": path, "mtl": path, "png": path}`` (``png`` absent without a colour source).
    """
    path = Path(path)
    if path.suffix.lower() != ".obj":
        raise ValueError(f"export_obj(): path must end in .obj, got {path}")
    v = (mesh.verts if verts is None else verts).detach().cpu().double()
    if v.shape != mesh.verts.shape:
        raise ValueError(f"export_obj(): verts must be [V={mesh.num_verts}, 3], got {tuple(v.shape)}")
    if baked is None:
        baked = resolve_texture(mesh, texture_resolution)
    faces = mesh.faces.cpu().numpy().astype(np.int64)
    n = vertex_normals(v, mesh.faces.cpu()).numpy()
    out = {"obj": path, "mtl": path.with_suffix(".mtl")}
    lines = [f"# havefun avatar {mesh.name}: {v.shape[0]} vertices, {faces.shape[0]} faces", f"mtllib {out['mtl'].name}", f"o {mesh.name}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v.numpy()]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in n]
    if baked is not None:
        lines += [f"vt {a:.6f} {b:.6f}" for a, b in baked.uv.numpy()]
    lines += ["usemtl avatar", "s 1"]
    f1 = faces + 1
    if baked is not None:
        t1 = baked.face_uv.numpy().astype(np.int64) + 1
        lines += [f"f {a}/{ta}/{a} {b}/{tb}/{b} {c}/{tc}/{c}" for (a, b, c), (ta, tb, tc) in zip(f1, t1)]
    else:
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f1]
    mtl = ["newmtl avatar", "Ka 1.000 1.000 1.000", "Kd 1.000 1.000 1.000", "Ks 0.000 0.000 0.000", "d 1.0", "illum 1"]
    if baked is not None:
        out["png"] = path.with_suffix(".png")
        mtl.append(f"map_Kd {out['png'].name}")
        with atomic_path(out["png"]) as tmp:
            tmp.write_bytes(baked.png_bytes())
    with atomic_path(out["mtl"]) as tmp:
        tmp.write_text("\n".join(mtl) + "\n")
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return out


def read_obj(path) -> dict[str, np.ndarray]:
    """Minimal OBJ reader for triangles: ``{"v": [V,3], "vt": [T,2], "vn": [N,3], "f": [F,3], "ft": [F,3]}``
    (0-based; ``ft`` empty without texture coordinates)."""
    v, vt, vn, f, ft = [], [], [], [], []
    for line in Path(path).read_text().splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "v":
            v.append([float(x) for x in w[1:4]])
        elif w[0] == "vt":
            vt.append([float(x) for x in w[1:3]])
        elif w[0] == "vn":
            vn.append([float(x) for x in w[1:4]])
        elif w[0] == "f":
            corners = [c.split("/") for c in w[1:4]]
            f.append([int(c[0]) - 1 for c in corners])
            if len(corners[0]) > 1 and corners[0][1]:
                ft.append([int(c[1]) - 1 for c in corners])
    return {k: np.array(x) for k, x in dict(v=v, vt=vt, vn=vn, f=f, ft=ft).items()}
