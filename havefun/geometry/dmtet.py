"""Deep marching tetrahedra (paper Eq. 6): a differentiable surface from a tet grid.

Conventions (``docs/GEOMETRY.md``):

* **SDF sign**: negative inside, ``>= 0`` outside (a vertex with ``s == 0`` counts as outside).
* **Orientation**: grid tets are positively oriented, and every output triangle's right-hand
  normal points from the inside to the outside (outward normals, positive enclosed volume).
* One output vertex per grid edge with a sign change, at
  ``v = (v_a s_b - v_b s_a) / (s_b - s_a)`` (Eq. 6, ``v = grid vertex + displacement``);
  output vertices are in increasing grid-edge order, faces in tet order.
* Gradients flow to the vertex positions (hence the displacement) and to the SDF through the
  edge interpolation only; the topology is piecewise constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from . import _dmtet_ref, _dmtet_wp
from ._dmtet_ref import BASE_TET_EDGES, NUM_TRIANGLES, TRIANGLE_TABLE, marching_tets_ref
from .tetgrid import TetGrid, box_grid, fit_grid, tet_grid
from .voids import detached_inside, enclosed_outside, grid_boundary

__all__ = [
    "SurfaceMesh",
    "EmptySurfaceError",
    "require_nonempty",
    "marching_tets",
    "marching_tets_ref",
    "DMTet",
    "TRIANGLE_TABLE",
    "NUM_TRIANGLES",
    "BASE_TET_EDGES",
]


class EmptySurfaceError(RuntimeError):
    """The SDF has no zero crossing on the grid (everything inside or everything outside)."""


@dataclass
class SurfaceMesh:
    """A mesh extracted by marching tets.

    Attributes:
        verts: float ``[Vm, 3]`` vertex positions (canonical space, world units), differentiable
            w.r.t. the SDF and the grid displacement.
        faces: int32 ``[Fm, 3]`` outward-oriented triangles.
        edge_idx: int32 ``[Vm]`` index into ``TetGrid.edges`` of the grid edge of each vertex
            (None from the reference without ``edges``).
        edge_verts: int32 ``[Vm, 2]`` the two grid vertex ids of that edge (``a < b``).
    """

    verts: torch.Tensor
    faces: torch.Tensor
    edge_idx: torch.Tensor | None
    edge_verts: torch.Tensor

    @property
    def canonical(self) -> torch.Tensor:
        """The canonical-space position of each vertex (the vertex itself: the mesh lives there)."""
        return self.verts

    @property
    def num_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def is_empty(self) -> bool:
        return self.num_faces == 0


def require_nonempty(mesh: SurfaceMesh, where: str = "") -> SurfaceMesh:
    """Return ``mesh``, or raise :class:`EmptySurfaceError` if it has no faces.

    ``where`` names the caller (e.g. ``"reconstruct step 120"``) for the message.
    """
    if mesh.is_empty:
        at = f" in {where}" if where else ""
        raise EmptySurfaceError(
            f"empty surface{at}: the SDF has no sign change on the tet grid (all vertices inside or all "
            "outside); re-initialise the SDF (DMTet.init_sdf_from_mesh) or lower the learning rate"
        )
    return mesh


def _check_inputs(fn: str, verts_nx3, sdf_n, n_verts=None):
    if not isinstance(verts_nx3, torch.Tensor) or verts_nx3.ndim != 2 or verts_nx3.shape[1] != 3:
        got = f"{verts_nx3.dtype} {tuple(verts_nx3.shape)}" if isinstance(verts_nx3, torch.Tensor) else type(verts_nx3).__name__
        raise ValueError(f"{fn}: verts must be a float tensor of shape [Nv, 3], got {got}")
    if not isinstance(sdf_n, torch.Tensor) or sdf_n.ndim != 1 or sdf_n.shape[0] != verts_nx3.shape[0]:
        got = f"{sdf_n.dtype} {tuple(sdf_n.shape)}" if isinstance(sdf_n, torch.Tensor) else type(sdf_n).__name__
        raise ValueError(f"{fn}: sdf must be a float tensor of shape [Nv={verts_nx3.shape[0]}], got {got}")
    if verts_nx3.dtype not in (torch.float32, torch.float64) or sdf_n.dtype != verts_nx3.dtype:
        raise TypeError(
            f"{fn}: verts and sdf must share a float32 or float64 dtype, got {verts_nx3.dtype} and {sdf_n.dtype}"
        )
    if verts_nx3.device != sdf_n.device:
        raise ValueError(f"{fn}: verts and sdf must be on the same device, got {verts_nx3.device} and {sdf_n.device}")
    if n_verts is not None and verts_nx3.shape[0] != n_verts:
        raise ValueError(f"{fn}: verts must have one row per grid vertex ({n_verts}), got {verts_nx3.shape[0]}")


def marching_tets(verts_nx3: torch.Tensor, sdf_n: torch.Tensor, grid: TetGrid, *, backend: str = "warp") -> SurfaceMesh:
    """Extract the zero level set of ``sdf_n`` on the tet ``grid`` (paper Eq. 6).

    Args:
        verts_nx3: float32/float64 ``[Nv, 3]`` grid vertex positions (``grid.verts`` plus the
            displacement), world units.
        sdf_n: same dtype ``[Nv]`` signed distances, negative inside.
        grid: the :class:`TetGrid` giving the topology (tets, edges, tet_edges); moved to the
            device of ``verts_nx3`` if needed (keep it there to avoid copies).
        backend: ``"warp"`` (Warp kernels, CPU or CUDA) or ``"torch"`` (the reference).
    Returns:
        A :class:`SurfaceMesh`; empty (0 vertices, 0 faces) when there is no sign change. On CUDA
        the only host synchronisation is the read of the output sizes.
    """
    fn = "marching_tets()"
    if not isinstance(grid, TetGrid):
        raise TypeError(f"{fn}: grid must be a TetGrid, got {type(grid).__name__}")
    _check_inputs(fn, verts_nx3, sdf_n, grid.num_verts)
    if backend not in ("warp", "torch"):
        raise ValueError(f"{fn}: backend must be 'warp' or 'torch', got {backend!r}")
    if grid.device != verts_nx3.device:
        grid = grid.to(verts_nx3.device)
    if backend == "torch":
        verts, faces, edge_verts, edge_idx = _dmtet_ref.marching_tets_ref(verts_nx3, sdf_n, grid.tets, grid.edges)
        return SurfaceMesh(verts, faces, edge_idx, edge_verts)
    faces, edge_idx, edge_verts = _dmtet_wp.extract_topology(
        sdf_n, grid.tets.contiguous(), grid.edges.contiguous(), grid.tet_edges.contiguous()
    )
    verts = _dmtet_wp.edge_interp(verts_nx3, sdf_n, edge_verts)
    return SurfaceMesh(verts, faces, edge_idx, edge_verts)


class DMTet(torch.nn.Module):
    """Per-vertex SDF and bounded displacement on a fixed tet grid (DMTet, paper Sec. 3.2).

    Parameters (plain ``nn.Parameter``s, no network): ``sdf [Nv]`` (world units, negative inside)
    and ``deform [Nv, 3]`` (unbounded); the displaced grid is
    ``grid.verts + max_disp * tanh(deform)`` with ``max_disp = max_disp_cells * grid.cell_size``.

    The default bound of a quarter cell keeps the interior BCC tets from inverting (their
    altitudes are ``√2/2·h``, so no vertex can cross the plane of its opposite face while every
    vertex moves by less than about ``0.35 h``); DMTet bounds by half a cell of its grid.

    Args:
        grid: a fitted :class:`TetGrid` (world units; see :func:`fit_grid` / :meth:`from_mesh`).
        max_disp_cells: displacement bound as a fraction of ``grid.cell_size`` (> 0).
        backend: ``"warp"`` or ``"torch"`` for :func:`marching_tets`.
    """

    def __init__(self, grid: TetGrid, max_disp_cells: float = 0.25, backend: str = "warp"):
        super().__init__()
        if not isinstance(grid, TetGrid):
            raise TypeError(f"DMTet(): grid must be a TetGrid, got {type(grid).__name__}")
        if not (isinstance(max_disp_cells, (int, float)) and max_disp_cells > 0):
            raise ValueError(f"DMTet(): max_disp_cells must be a float > 0, got {max_disp_cells!r}")
        if backend not in ("warp", "torch"):
            raise ValueError(f"DMTet(): backend must be 'warp' or 'torch', got {backend!r}")
        self.backend = backend
        self.res = grid.res
        self.cell_size = float(grid.cell_size)
        self.max_disp = float(max_disp_cells) * self.cell_size
        self.register_buffer("grid_verts", grid.verts.float().clone())
        self.register_buffer("tets", grid.tets.to(torch.int32), persistent=False)
        self.register_buffer("edges", grid.edges.to(torch.int32), persistent=False)
        self.register_buffer("tet_edges", grid.tet_edges.to(torch.int32), persistent=False)
        self.sdf = torch.nn.Parameter(torch.zeros(grid.num_verts, device=grid.device))
        self.deform = torch.nn.Parameter(torch.zeros(grid.num_verts, 3, device=grid.device))
        # the SDF it was initialised with (the template's): the prior the residual is measured
        # from, for training; not saved (zero in an avatar loaded by Avatar.from_state, which skips
        # the template's signed distance)
        self.register_buffer("sdf_init", torch.zeros(grid.num_verts, device=grid.device), persistent=False)
        # the grid's boundary vertices: an outside region that reaches none of them is an enclosed void
        self.register_buffer("boundary", grid_boundary(self.grid_verts), persistent=False)

    @classmethod
    def from_mesh(
        cls,
        verts_vx3: torch.Tensor,
        faces_fx3: torch.Tensor,
        grid="32",
        *,
        margin: float = 0.1,
        max_disp_cells: float = 0.25,
        backend: str = "warp",
        sign: str = "winding",
        shape: str = "cube",
        init_sdf: bool = True,
    ) -> "DMTet":
        """A DMTet whose grid encloses the mesh's bounding box (with ``margin``) and whose SDF is
        the mesh's signed distance (so the first extracted surface is the mesh).

        Args:
            verts_vx3: float ``[V, 3]`` template vertices (canonical pose); the DMTet lives on their device.
            faces_fx3: integer ``[F, 3]`` outward-oriented triangles.
            grid: a preset name / resolution for :func:`tet_grid`, or a normalised :class:`TetGrid`.
            margin, max_disp_cells, backend: see :func:`fit_grid` and :class:`DMTet`.
            sign: ``"winding"`` or ``"raycast"``, see :func:`havefun.geometry.sdf.mesh_sdf`.
            shape: ``"cube"`` (the paper's cubic grid, fitted by :func:`fit_grid`) or ``"box"``
                (:func:`box_grid`: ``grid`` cells along the longest side of the box, proportionally
                fewer along the others; ``grid`` must then be a preset name or an int).
            init_sdf: ``False`` leaves the SDF at 0 (the caller loads one, e.g. from a checkpoint:
                the mesh's signed distance costs ~0.5 s at the default grid).
        """
        if not isinstance(verts_vx3, torch.Tensor) or verts_vx3.ndim != 2 or verts_vx3.shape[1] != 3:
            raise ValueError(f"DMTet.from_mesh(): verts must be a float tensor [V, 3], got {getattr(verts_vx3, 'shape', type(verts_vx3))}")
        if shape not in ("cube", "box"):
            raise ValueError(f"DMTet.from_mesh(): shape must be 'cube' or 'box', got {shape!r}")
        lo, hi = verts_vx3.detach().min(0).values, verts_vx3.detach().max(0).values
        if shape == "box":
            if isinstance(grid, TetGrid):
                raise ValueError("DMTet.from_mesh(): shape='box' needs grid as a preset name or an int, got a TetGrid")
            grid = box_grid(lo, hi, grid, margin=margin).to(verts_vx3.device)
        else:
            if not isinstance(grid, TetGrid):
                grid = tet_grid(grid)
            grid = fit_grid(grid, lo, hi, margin=margin).to(verts_vx3.device)
        dmtet = cls(grid, max_disp_cells=max_disp_cells, backend=backend)
        if init_sdf:
            dmtet.init_sdf_from_mesh(verts_vx3, faces_fx3, sign=sign)
        return dmtet

    @torch.no_grad()
    def init_sdf_from_mesh(self, verts_vx3, faces_fx3, *, sign: str = "winding", scale: float = 1.0) -> None:
        """Set ``sdf`` to ``scale`` × the signed distance of each (undisplaced) grid vertex to the
        mesh, negative inside, and reset ``deform`` to zero."""
        from .sdf import mesh_sdf

        sdf = mesh_sdf(self.grid_verts, verts_vx3.to(self.grid_verts.device), faces_fx3.to(self.grid_verts.device), sign=sign)
        self.sdf.copy_(sdf * scale)
        self.sdf_init.copy_(sdf * scale)
        self.deform.zero_()

    def fit_to_mesh_(self, template, *, steps: int = 40, lr_cells: float = 0.02, cut=None) -> dict:
        """Refine ``sdf`` so the extracted surface lies on ``template`` (a :class:`TemplateMesh`), and
        make the result the prior (``sdf_init``); ``deform`` is left as it is.

        Marching tets puts each vertex on the template (the SDF's zero crossing) but each triangle is a
        chord: on a convex part (a finger, ~1.5 cells across on the hand grid) the surface sits inside
        the template by a share of a cell, so silhouettes start thinner than the template's (val hand:
        mask IoU 0.979 between the two, 2 % less area). Each step moves the face centroids towards their
        closest template points (Adam on the SDF, ``lr_cells`` grid cells per step; the closest points
        are recomputed every step, not differentiated). ``cut`` (a function of a :class:`SurfaceMesh`)
        is applied to every extraction first (the avatar's openings). Returns the mean centroid distance
        before and after (world units)."""
        from .skinning import closest_faces

        if steps < 1:
            return {}
        sdf = self.sdf.detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([sdf], lr=lr_cells * self.cell_size, betas=(0.9, 0.99))
        verts_t, faces_t = template.verts(self.grid_verts.device), template.faces(self.grid_verts.device).long()
        first = last = None
        for _ in range(steps + 1):
            mesh = marching_tets(self.deformed_verts().detach(), sdf, self.grid, backend=self.backend)
            if cut is not None:
                mesh = cut(mesh)
            if mesh.num_faces == 0:
                break
            tri = mesh.verts[mesh.faces.long()]  # [F, 3, 3]
            cen = tri.mean(1)
            area = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).norm(dim=1).detach()
            fi, bary = closest_faces(cen.detach(), template)
            q = (verts_t[faces_t[fi.long()]] * bary[..., None]).sum(1)
            d2 = (cen - q).square().sum(1)
            dist = float((d2.detach().sqrt() * area).sum() / area.sum())
            first = dist if first is None else first
            last = dist
            if _ == steps:
                break
            opt.zero_grad(set_to_none=True)
            ((d2 * area).sum() / area.sum()).backward()
            opt.step()
        with torch.no_grad():
            self.sdf.copy_(sdf.detach())
            self.sdf_init.copy_(sdf.detach())
        return {"centroid_distance_before": first, "centroid_distance_after": last}

    def sdf_residual_cells(self) -> torch.Tensor:
        """float ``[Nv]``: ``(sdf - sdf_init) / cell_size``, how far (in grid cells) the SDF has
        moved from the one it was initialised with (differentiable w.r.t. ``sdf``)."""
        return (self.sdf - self.sdf_init) / self.cell_size

    @torch.no_grad()
    def clamp_sdf_(self, band_cells: float) -> None:
        """Project ``sdf`` into ``sdf_init ± band_cells · cell_size`` (in place). A grid vertex
        further than ``band_cells`` from the initial surface then keeps its sign: no bubble or
        floater can form there, and the surface stays within about that band of the template."""
        if band_cells <= 0:
            raise ValueError(f"DMTet.clamp_sdf_(): band_cells must be > 0, got {band_cells!r}")
        b = float(band_cells) * self.cell_size
        self.sdf.copy_(torch.minimum(torch.maximum(self.sdf, self.sdf_init - b), self.sdf_init + b))

    @property
    def grid(self) -> TetGrid:
        """The (fitted, undisplaced) grid on the module's current device."""
        return TetGrid(self.grid_verts, self.tets, self.edges, self.tet_edges, tuple(self.res), self.cell_size)

    def deformed_verts(self) -> torch.Tensor:
        """float32 ``[Nv, 3]``: ``grid_verts + max_disp * tanh(deform)``."""
        return self.grid_verts + self.max_disp * torch.tanh(self.deform)

    def enclosed_voids(self) -> torch.Tensor:
        """bool ``[Nv]``: the grid vertices of the current SDF's enclosed voids
        (:func:`havefun.geometry.voids.enclosed_outside`)."""
        return enclosed_outside(self.sdf.detach(), self.edges, self.boundary)

    def forward(self, fill_voids: bool = False, drop_islands: bool = False) -> SurfaceMesh:
        """Extract the current surface (:func:`marching_tets` of the displaced grid and the SDF).

        ``fill_voids``: count the SDF's enclosed voids (:meth:`enclosed_voids`) inside, so the surface has
        no closed shell inside another. What any camera sees is unchanged (a void is hidden behind the
        surface around it); the cost is a connected-components pass over the grid's edges (25-90 ms on one
        2-core CPU at 48-64 cells, 3-5 times the extraction's: docs/PERFORMANCE.md), so the training loop's
        extractions skip it.

        ``drop_islands``: count the inside regions not joined to the largest one
        (:func:`havefun.geometry.voids.detached_inside`) outside, so the surface is one solid; unlike the fill
        this changes what cameras see, so it applies to training and outputs alike. The dropped vertices get
        no gradient through the extraction while detached (losses on ``self.sdf`` itself still reach them)."""
        sdf = self.sdf
        if drop_islands:
            isl = detached_inside(sdf.detach(), self.edges)
            if bool(isl.any()):
                sdf = sdf.masked_fill(isl, self.cell_size)
        if fill_voids:
            void = enclosed_outside(sdf.detach(), self.edges, self.boundary)
            if bool(void.any()):
                sdf = sdf.masked_fill(void, -self.cell_size)
        return marching_tets(self.deformed_verts(), sdf, self.grid, backend=self.backend)

    def extra_repr(self) -> str:
        return f"res={tuple(self.res)}, verts={self.grid_verts.shape[0]}, tets={self.tets.shape[0]}, cell_size={self.cell_size:.4g}, max_disp={self.max_disp:.4g}"
