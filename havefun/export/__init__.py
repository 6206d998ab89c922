"""Export of drivable avatars: rigged GLB (glTF 2.0), OBJ+MTL+PNG, texture baking, an HTML viewer.

>>> from havefun.motion import DrivableMesh, builtin_motion           # doctest: +SKIP
>>> from havefun.export import export_avatar                          # doctest: +SKIP
>>> export_avatar(mesh, "out/avatar", motions=[builtin_motion("walk", body)])   # doctest: +SKIP

See docs/ANIMATION.md.
"""

from havefun.export.bake import BakedTexture, bake_texture, resolve_texture, uv_atlas
from havefun.export.gltf import GlbSummary, accessor_data, export_glb, read_glb, split_uv_seams, top_k_weights
from havefun.export.obj import export_obj, read_obj
from havefun.export.viewer import ThreeNotFoundError, find_three, three_version, write_viewer
from havefun.export.avatar import export_avatar

__all__ = [
    "BakedTexture",
    "uv_atlas",
    "bake_texture",
    "resolve_texture",
    "export_glb",
    "GlbSummary",
    "read_glb",
    "accessor_data",
    "split_uv_seams",
    "top_k_weights",
    "export_obj",
    "read_obj",
    "find_three",
    "three_version",
    "write_viewer",
    "ThreeNotFoundError",
    "export_avatar",
]
