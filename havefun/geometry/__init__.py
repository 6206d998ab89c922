"""The drivable tetrahedral representation (paper Sec. 3.2, Eq. 6–8).

* :mod:`.tetgrid`  BCC tet grids (presets, on-disk cache, fitting to a template's box).
* :mod:`.dmtet`    :class:`DMTet` (SDF + bounded displacement) and Warp marching tets (Eq. 6).
* :mod:`.sdf`      signed distance to a mesh (Warp BVH), :class:`TemplateMesh` (cached ``wp.Mesh``).
* :mod:`.skinning` skinning transfer from the template (Eq. 7) and LBS (Eq. 8).
* :mod:`.drivable` :class:`DrivableMesh` and :func:`pose_mesh`, the one posing (model bone transforms + LBS).
* :mod:`.regularizers` SDF sign-flip loss and Laplacian normal loss (Eq. 11).

See ``docs/GEOMETRY.md`` for the conventions (grid scheme, SDF sign, triangle orientation).
"""

from .dmtet import (
    BASE_TET_EDGES,
    DMTet,
    EmptySurfaceError,
    SurfaceMesh,
    marching_tets,
    marching_tets_ref,
    require_nonempty,
)
from .drivable import DrivableMesh, pose_mesh
from .regularizers import laplacian_normal_loss, sdf_reg_loss, uniform_laplacian_apply, vertex_normals
from .sdf import TemplateMesh, mesh_sdf, mesh_sdf_ref
from .skinning import (
    canonical_bone_transforms,
    closest_faces,
    lbs,
    transfer_skinning,
    transfer_skinning_ref,
)
from .tetgrid import GRID_PRESETS, TetGrid, bcc_grid, box_grid, fit_grid, tet_grid
from .voids import detached_inside, enclosed_outside, grid_boundary

__all__ = [
    "BASE_TET_EDGES",
    "DMTet",
    "EmptySurfaceError",
    "SurfaceMesh",
    "marching_tets",
    "marching_tets_ref",
    "require_nonempty",
    "DrivableMesh",
    "pose_mesh",
    "laplacian_normal_loss",
    "sdf_reg_loss",
    "uniform_laplacian_apply",
    "vertex_normals",
    "TemplateMesh",
    "mesh_sdf",
    "mesh_sdf_ref",
    "canonical_bone_transforms",
    "closest_faces",
    "lbs",
    "transfer_skinning",
    "transfer_skinning_ref",
    "GRID_PRESETS",
    "TetGrid",
    "bcc_grid",
    "box_grid",
    "fit_grid",
    "tet_grid",
    "detached_inside",
    "enclosed_outside",
    "grid_boundary",
]
