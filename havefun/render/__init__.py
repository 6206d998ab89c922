"""Differentiable rendering: the Warp rasterizer (nvdiffrast-style primitives), cameras, mesh rendering.

``rasterize``, ``interpolate`` and ``antialias`` run as Warp kernels on CPU and CUDA (the device
follows the input tensors) and have plain-torch twins (``backend="torch"``) used by the tests.
"""

from havefun.render.camera import (
    Cameras,
    cameras_from_spherical,
    fibonacci_sphere,
    intrinsics_from_fov,
    look_at,
    orbit_cameras,
    sphere_cameras,
    spherical_to_cartesian,
)
from havefun.render.rasterize import antialias, interpolate, rasterize
from havefun.render.mesh_renderer import (
    RenderOutput,
    face_normals,
    lambert_shading,
    render_mesh,
    sample_texture,
    vertex_normals,
)

__all__ = [
    "rasterize",
    "interpolate",
    "antialias",
    "Cameras",
    "intrinsics_from_fov",
    "look_at",
    "spherical_to_cartesian",
    "cameras_from_spherical",
    "orbit_cameras",
    "sphere_cameras",
    "fibonacci_sphere",
    "render_mesh",
    "RenderOutput",
    "vertex_normals",
    "face_normals",
    "sample_texture",
    "lambert_shading",
]
