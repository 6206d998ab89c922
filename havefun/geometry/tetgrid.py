"""Tetrahedral grids for DMTet: a body-centred-cubic (BCC) lattice, cached on disk.

Scheme (see ``docs/GEOMETRY.md``)
---------------------------------
For a box of ``nx × ny × nz`` cubic cells of side ``h`` the vertices are

* the ``(nx+1)(ny+1)(nz+1)`` cell **corners**,
* the ``nx·ny·nz`` cell **centres** (the second, interleaved cubic lattice of the BCC), and
* one **face centre** per cell face on the box boundary (``2(ny·nz + nx·nz + nx·ny)``).

Every cell face (a square with 4 edges) gives 4 tetrahedra: ``(p, q, e0, e1)`` for each of its 4
edges ``(e0, e1)``, where ``p`` and ``q`` are the centres of the two cells sharing the face; on the
box boundary the missing cell centre is replaced by the face centre, which closes the box with
planar faces. The result is the standard BCC tetrahedralisation (the lattice that DMTet and
nvdiffrec's quartet grids are built on): space filling, conforming (two tets share a whole face
or nothing), with all tets congruent in the interior (edges ``h`` and ``√3/2·h``) and half-size
ones along the boundary. For an ``n³`` cube there are ``(n+1)³ + n³ + 6n²`` vertices and
``12n³ + 12n²`` tets; ``n = 50`` gives 272,651 vertices and 1,530,000 tets, which is our
``"paper"`` preset — the paper's (nvdiffrec's, from quartet) "128" grid has 277,410 vertices and
1,524,684 tets, i.e. the same lattice at the same density (within 1.7 % / 0.35 %); quartet's
boundary treatment (isosurface stuffing of a cube mesh) differs from ours, so the counts cannot
match exactly.

Every tet is stored **positively oriented**: ``det(v1 - v0, v2 - v0, v3 - v0) > 0``; the marching
tets triangle table relies on this. ``edges`` holds every unique grid edge once as ``(a, b)`` with
``a < b``, sorted lexicographically; ``tet_edges[t, k]`` is the index in ``edges`` of local edge
``k`` of tet ``t``, local edges being :data:`BASE_TET_EDGES` ``= (0,1),(0,2),(0,3),(1,2),(1,3),(2,3)``.

Normalised grids span ``[-0.5, 0.5]`` along their longest side, centred at the origin; use
:func:`fit_grid` to place one around a template's bounding box.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "TetGrid",
    "BASE_TET_EDGES",
    "GRID_PRESETS",
    "bcc_grid",
    "tet_grid",
    "fit_grid",
    "box_grid",
    "cache_dir",
]

#: Local edges of a tet, as pairs of local vertex indices (the order used by ``tet_edges``).
BASE_TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))

#: Named grids: name -> cells per side of the cube (BCC lattice). ``"paper"`` matches the
#: density of the paper's 277,410-vertex / 1,524,684-tet grid (272,651 / 1,530,000 here).
GRID_PRESETS: dict[str, int] = {"16": 16, "24": 24, "32": 32, "48": 48, "64": 64, "paper": 50}

_CACHE_VERSION = 1


def cache_dir() -> Path:
    """Directory for cached grids: ``$HAVEFUN_CACHE_DIR/tetgrid`` (default ``~/.cache/havefun``)."""
    root = os.environ.get("HAVEFUN_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "havefun")
    return Path(root) / "tetgrid"


@dataclass(frozen=True)
class TetGrid:
    """A tetrahedral grid.

    Attributes:
        verts: float32 ``[Nv, 3]`` vertex positions (world units once fitted; normalised grids span
            ``[-0.5, 0.5]`` along their longest side).
        tets: int32 ``[T, 4]`` vertex indices, every tet positively oriented.
        edges: int32 ``[E, 2]`` unique edges ``(a, b)``, ``a < b``, sorted lexicographically.
        tet_edges: int32 ``[T, 6]`` index into ``edges`` of each local edge (:data:`BASE_TET_EDGES`).
        res: cells per side ``(nx, ny, nz)``.
        cell_size: side ``h`` of one cubic cell, in the units of ``verts``.
    """

    verts: torch.Tensor
    tets: torch.Tensor
    edges: torch.Tensor
    tet_edges: torch.Tensor
    res: tuple[int, int, int]
    cell_size: float

    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def num_tets(self) -> int:
        return int(self.tets.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def device(self) -> torch.device:
        return self.verts.device

    def to(self, device) -> "TetGrid":
        """The same grid with every tensor on ``device``."""
        return replace(
            self,
            verts=self.verts.to(device),
            tets=self.tets.to(device),
            edges=self.edges.to(device),
            tet_edges=self.tet_edges.to(device),
        )

    def bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(lo [3], hi [3])`` corners of the grid's bounding box."""
        return self.verts.min(0).values, self.verts.max(0).values

    def __repr__(self) -> str:
        return (
            f"TetGrid(res={self.res}, verts={self.num_verts}, tets={self.num_tets}, edges={self.num_edges}, "
            f"cell_size={self.cell_size:.4g}, device={self.device})"
        )


def _parse_res(res, where: str) -> tuple[int, int, int]:
    if isinstance(res, (int, np.integer)) and not isinstance(res, bool):
        res = (int(res),) * 3
    if not (isinstance(res, Sequence) and len(res) == 3 and all(isinstance(r, (int, np.integer)) for r in res)):
        raise TypeError(f"{where}: res must be an int or 3 ints (cells per side), got {res!r}")
    res = tuple(int(r) for r in res)
    if min(res) < 1:
        raise ValueError(f"{where}: res must be >= 1 cell per side, got {res}")
    return res


def _generate_bcc(res: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """Vectorised BCC tetrahedralisation of an ``nx × ny × nz`` box of unit cells (numpy)."""
    n = np.array(res, dtype=np.int64)
    nx, ny, nz = (int(r) for r in res)
    n_corner = (nx + 1) * (ny + 1) * (nz + 1)
    n_centre = nx * ny * nz

    def corner_id(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    def centre_id(i, j, k):
        return n_corner + (i * ny + j) * nz + k

    # positions (unit cells), corners then centres then boundary face centres
    gi, gj, gk = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), np.arange(nz + 1), indexing="ij")
    pos = [np.stack([gi, gj, gk], -1).reshape(-1, 3).astype(np.float64)]
    ci, cj, ck = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    pos.append(np.stack([ci, cj, ck], -1).reshape(-1, 3) + 0.5)

    tets = []
    offset = n_corner + n_centre
    for axis in range(3):
        o1, o2 = [a for a in range(3) if a != axis]
        na, nb, nd = n[o1], n[o2], n[axis]
        # boundary face centres of this axis: side 0 (coordinate 0) then side 1 (coordinate nd)
        fa, fb = np.meshgrid(np.arange(na), np.arange(nb), indexing="ij")
        fa, fb = fa.reshape(-1), fb.reshape(-1)
        n_side = na * nb
        fc_base = [offset, offset + n_side]
        for side in (0, 1):
            p = np.zeros((n_side, 3))
            p[:, axis] = 0 if side == 0 else nd
            p[:, o1] = fa + 0.5
            p[:, o2] = fb + 0.5
            pos.append(p)
        offset += 2 * n_side

        # every face of this axis: (f, a, b), f in [0, nd]
        f, a, b = np.meshgrid(np.arange(nd + 1), np.arange(na), np.arange(nb), indexing="ij")
        f, a, b = f.reshape(-1), a.reshape(-1), b.reshape(-1)
        fab = a * nb + b  # index of the face within one side

        def xyz(d, u, v):
            c = [None, None, None]
            c[axis], c[o1], c[o2] = d, u, v
            return c

        left = centre_id(*xyz(np.maximum(f - 1, 0), a, b))
        right = centre_id(*xyz(np.minimum(f, nd - 1), a, b))
        p = np.where(f == 0, fc_base[0] + fab, left)
        q = np.where(f == nd, fc_base[1] + fab, right)
        c00 = corner_id(*xyz(f, a, b))
        c10 = corner_id(*xyz(f, a + 1, b))
        c11 = corner_id(*xyz(f, a + 1, b + 1))
        c01 = corner_id(*xyz(f, a, b + 1))
        for e0, e1 in ((c00, c10), (c10, c11), (c11, c01), (c01, c00)):
            tets.append(np.stack([p, q, e0, e1], -1))

    verts = np.concatenate(pos, 0)
    tets = np.concatenate(tets, 0).astype(np.int64)

    # positive orientation: det(v1 - v0, v2 - v0, v3 - v0) > 0 (swap the last two where negative)
    v = verts[tets]
    vol = np.einsum("ij,ij->i", np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), v[:, 3] - v[:, 0])
    neg = vol < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()

    # unique edges (lexicographic) and per-tet local edge -> global edge
    pairs = tets[:, np.array(BASE_TET_EDGES)]  # [T, 6, 2]
    lo, hi = pairs.min(-1), pairs.max(-1)
    key = lo * verts.shape[0] + hi
    uniq, inverse = np.unique(key.reshape(-1), return_inverse=True)
    edges = np.stack([uniq // verts.shape[0], uniq % verts.shape[0]], -1)

    # centre at the origin, longest side spanning [-0.5, 0.5]
    h = 1.0 / float(n.max())
    verts = (verts - n / 2.0) * h
    return {
        "verts": verts.astype(np.float32),
        "tets": tets.astype(np.int32),
        "edges": edges.astype(np.int32),
        "tet_edges": inverse.reshape(-1, 6).astype(np.int32),
        "res": n.astype(np.int64),
        "cell_size": np.array(h, dtype=np.float64),
    }


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def bcc_grid(res, *, device="cpu", cache: bool = True) -> TetGrid:
    """The normalised BCC grid of ``res`` cells per side (int or ``(nx, ny, nz)``).

    Cached in :func:`cache_dir` as ``bcc_{nx}x{ny}x{nz}_v{version}.npz`` (written atomically);
    ``cache=False`` regenerates it in memory without touching the disk. The longest side spans
    ``[-0.5, 0.5]`` and the grid is centred at the origin; ``cell_size = 1 / max(res)``.
    """
    res = _parse_res(res, "bcc_grid()")
    data = None
    path = cache_dir() / f"bcc_{res[0]}x{res[1]}x{res[2]}_v{_CACHE_VERSION}.npz"
    if cache and path.exists():
        try:
            with np.load(path) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError):  # a corrupt cache file: regenerate it
            data = None
    if data is None:
        data = _generate_bcc(res)
        if cache:
            _atomic_savez(path, data)
    return TetGrid(
        verts=torch.from_numpy(data["verts"]).to(device),
        tets=torch.from_numpy(data["tets"]).to(device),
        edges=torch.from_numpy(data["edges"]).to(device),
        tet_edges=torch.from_numpy(data["tet_edges"]).to(device),
        res=tuple(int(r) for r in data["res"]),
        cell_size=float(data["cell_size"]),
    )


def tet_grid(name="32", *, device="cpu", cache: bool = True) -> TetGrid:
    """A named grid (:data:`GRID_PRESETS`: ``"16"``, ``"24"``, ``"32"``, ``"48"``, ``"64"``,
    ``"paper"``), or an int / 3-tuple of cells per side, normalised (see :func:`bcc_grid`)."""
    if isinstance(name, str):
        if name not in GRID_PRESETS:
            raise ValueError(f"tet_grid(): unknown grid preset {name!r}; expected one of {sorted(GRID_PRESETS)}")
        return bcc_grid(GRID_PRESETS[name], device=device, cache=cache)
    return bcc_grid(name, device=device, cache=cache)


def fit_grid(grid: TetGrid, bbox_min, bbox_max, margin: float = 0.1) -> TetGrid:
    """Scale (uniformly) and centre a normalised ``grid`` around a bounding box.

    The box's longest side, enlarged by ``margin`` of it on each side (so ``1 + 2·margin`` times),
    maps onto the grid's longest side, and the box centre onto the grid centre. Cells stay cubic.

    Args:
        grid: a :class:`TetGrid` (normalised or not; its own bounding box is used).
        bbox_min, bbox_max: ``[3]`` corners of the box to enclose (tensors, arrays or sequences).
        margin: fraction of the box's longest side added on each side, ``>= 0``.
    Returns:
        A new :class:`TetGrid` with moved ``verts`` and scaled ``cell_size`` (topology shared).
    """
    if not isinstance(grid, TetGrid):
        raise TypeError(f"fit_grid(): grid must be a TetGrid, got {type(grid).__name__}")
    if not (isinstance(margin, (int, float)) and margin >= 0):
        raise ValueError(f"fit_grid(): margin must be a float >= 0, got {margin!r}")
    lo = torch.as_tensor(bbox_min, dtype=torch.float64).reshape(-1).cpu()
    hi = torch.as_tensor(bbox_max, dtype=torch.float64).reshape(-1).cpu()
    if lo.numel() != 3 or hi.numel() != 3:
        raise ValueError(f"fit_grid(): bbox_min and bbox_max must have 3 entries, got {lo.numel()} and {hi.numel()}")
    if not bool((hi > lo).any()):
        raise ValueError(f"fit_grid(): empty bounding box {lo.tolist()} .. {hi.tolist()}")
    g_lo, g_hi = (b.double().cpu() for b in grid.bounds())
    extent = float((hi - lo).max()) * (1.0 + 2.0 * margin)
    scale = extent / float((g_hi - g_lo).max())
    centre, g_centre = (lo + hi) / 2, (g_lo + g_hi) / 2
    verts = (grid.verts.double() - g_centre.to(grid.device)) * scale + centre.to(grid.device)
    return replace(grid, verts=verts.to(torch.float32), cell_size=grid.cell_size * scale)


def box_grid(bbox_min, bbox_max, cells: int | str = "paper", margin: float = 0.1, *, device="cpu", cache: bool = True) -> TetGrid:
    """A BCC grid shaped like a bounding box (cubic cells), fitted around it.

    The box, enlarged by ``margin`` of its longest side on each side, gets ``cells`` cells along
    its longest side (an int or a :data:`GRID_PRESETS` name) and proportionally many (rounded up)
    along the others. For an A-pose body (about 1.7 × 0.9 × 0.35 m) this spends the tets where
    the body is: about 5× fewer tets than the cube of the same cell size, or a finer cell for
    the same budget.
    """
    if isinstance(cells, str):
        if cells not in GRID_PRESETS:
            raise ValueError(f"box_grid(): unknown grid preset {cells!r}; expected one of {sorted(GRID_PRESETS)}")
        cells = GRID_PRESETS[cells]
    if not (isinstance(cells, (int, np.integer)) and cells >= 1):
        raise ValueError(f"box_grid(): cells must be an int >= 1 or a preset name, got {cells!r}")
    lo = torch.as_tensor(bbox_min, dtype=torch.float64).reshape(-1).cpu()
    hi = torch.as_tensor(bbox_max, dtype=torch.float64).reshape(-1).cpu()
    if lo.numel() != 3 or hi.numel() != 3 or not bool((hi > lo).all()):
        raise ValueError(f"box_grid(): need a non-degenerate box, got {lo.tolist()} .. {hi.tolist()}")
    ext = (hi - lo) + 2.0 * margin * float((hi - lo).max())
    res = tuple(max(1, int(np.ceil(float(cells) * float(e) / float(ext.max()) - 1e-6))) for e in ext)
    grid = bcc_grid(res, device=device, cache=cache)
    return fit_grid(grid, lo, hi, margin=margin)
