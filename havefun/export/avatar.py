"""One call for the animate stage: bake once, then GLB + viewer + OBJ side by side."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

from havefun.export.bake import resolve_texture
from havefun.export.gltf import export_glb
from havefun.export.obj import export_obj
from havefun.export.viewer import ThreeNotFoundError, write_viewer

__all__ = ["export_avatar"]

log = logging.getLogger(__name__)


def export_avatar(
    mesh,
    out_stem,
    motions: Sequence = (),
    *,
    texture_resolution: int = 1024,
    obj: bool = True,
    viewer: bool = True,
    three_dir=None,
    require_viewer: bool = False,
) -> dict[str, Path]:
    """Export ``mesh`` (a :class:`havefun.motion.DrivableMesh`) as ``<out_stem>.glb`` (rigged, with
    ``motions`` as clips), ``<out_stem>.html`` (the viewer) and ``<out_stem>.obj/.mtl/.png``.

    The texture is baked once and shared. The viewer inlines the three.js that ships with the
    package (:func:`havefun.export.find_three`); should that be missing (a broken install, or a
    ``three_dir`` that holds none) the viewer is skipped with a warning, or raises with
    ``require_viewer``.

    Returns:
        ``{"glb": ..., "html": ..., "obj": ..., "mtl": ..., "png": ...}`` for the files written.
    """
    out_stem = Path(out_stem)
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    baked = resolve_texture(mesh, texture_resolution)
    files: dict[str, Path] = {}
    files["glb"] = export_glb(mesh, out_stem.with_suffix(".glb"), motions, baked=baked).path
    if viewer:
        try:
            files["html"] = write_viewer(files["glb"], three_dir=three_dir)
        except ThreeNotFoundError as e:
            if require_viewer:
                raise
            log.warning("export_avatar(): no viewer written: %s", e)
    if obj:
        files.update(export_obj(mesh, out_stem.with_suffix(".obj"), baked=baked))
    return files
