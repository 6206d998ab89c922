"""Drive a reconstructed avatar with motions, render videos, export it rigged: a Hydra app.

``python -m havefun.animate run_dir=RUN [motions=[walk,wave]] [bvh=[clip.bvh]] [resolution=256]
[orbit=0] [out_dir=RUN/animate] [export=true]``

The paper's application (Sec. 4.4, "articulated animation"). The avatar's canonical mesh is
extracted and its skinning weights / expression blendshapes transferred from the template **once**
(:meth:`havefun.avatar.Avatar.extract`); every frame of every motion is then linear blend skinning
only (:func:`havefun.motion.drive`). Writes into ``out_dir`` (default ``RUN/animate``):

* ``<motion>.mp4`` per motion (a camera fitted to the whole clip, fixed, or orbiting ``orbit``
  degrees about +Y over the clip), ``turntable.mp4`` (the canonical avatar, 360°),
  ``contact_sheet.png`` (one row per motion, ``sheet_columns`` frames evenly spaced);
* with ``export=true``: ``avatar.glb`` (rigged, baked texture, the motions as clips),
  ``avatar.html`` (the three.js viewer; three.js ships with the package) and
  ``avatar.obj/.mtl/.png`` (:func:`havefun.export.export_avatar`);
* ``animate.json`` last: what was written, the mesh size and the measured frames per second of
  driving (LBS only) and of rendering.

All of it is written into a hidden temporary folder beside ``out_dir`` that replaces ``out_dir`` when
everything is written: a failed or killed run leaves the earlier animation as it was.

Motions: the built-in library (default: every motion for the avatar's kind,
:func:`havefun.motion.list_motions`) and BVH files (retargeted to the Anny rig,
:func:`havefun.motion.load_bvh_motion`). Colours: ``color=field`` (default) queries the avatar's
texture field at every pixel's canonical surface point, exactly as the optimizer renders (paper
Eq. 9); ``color=vertex`` evaluates it once at the mesh vertices (faster, blurrier). Frames are shaded
with the fixed world lights of :mod:`havefun.motion.video`.
"""

from __future__ import annotations

import json
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Optional

import torch

from havefun.app import hydra_app, resolve_device
from havefun.config import AnimateConfig, register_configs
from havefun.geometry import EmptySurfaceError
from havefun.geometry.drivable import DrivableMesh

__all__ = ["AnimateConfig", "drivable_mesh", "frame_motion", "load_motions", "animate", "main"]

COLOR_MODES = ("field", "vertex")


def drivable_mesh(avatar, color: str = "field", name: str = "avatar") -> DrivableMesh:
    """The avatar's canonical mesh with its transferred skinning, extracted once, as a
    :class:`havefun.motion.DrivableMesh` with the model, shape and colours (``avatar.texture``).

    Args:
        avatar: a :class:`havefun.avatar.Avatar`.
        color: ``"field"`` (render the texture field per pixel at the interpolated canonical
            points, paper Eq. 9, the avatar's own render path: ``per_pixel``) or ``"vertex"`` (the
            field at the vertices, interpolated).
        name: the mesh name in exported files.
    Returns:
        a drivable mesh on the avatar's device: verts float32 ``[V, 3]`` (metres, canonical pose),
        faces ``[F, 3]``, W float32 ``[V, J]``, E float32 ``[V, 3, K]`` or None.
    Raises:
        havefun.geometry.EmptySurfaceError: the avatar has no surface.
    """
    if color not in COLOR_MODES:
        raise ValueError(f"drivable_mesh(): color must be one of {COLOR_MODES}, got {color!r}")
    with torch.no_grad():
        m = avatar.extract(where="animate")
    return DrivableMesh(
        verts=m.verts.detach().float(),
        faces=m.faces.long(),
        W=m.W.detach().float(),
        model=avatar.model,
        E=None if m.E is None else m.E.detach().float(),
        shape=avatar.shape.detach().reshape(-1),
        color_fn=avatar.texture,
        per_pixel=color == "field",
        name=name,
    )


def frame_motion(model, pose: torch.Tensor, transl: Optional[torch.Tensor] = None, expression: Optional[torch.Tensor] = None,
                 *, name: str = "frames", fps: float = 30.0):
    """A :class:`havefun.motion.Motion` whose frames are given poses, e.g. those of training images.

    Args:
        model: the parametric model (its bone and expression names key the motion).
        pose: float ``[T, J, 3]`` axis-angle per bone (docs/BODY_MODELS.md); transl: ``[T, 3]`` metres
            or None (zeros); expression: ``[T, K]`` or None (K = ``model.num_expr``).
    """
    from havefun.motion import Motion

    fn = "frame_motion()"
    if not isinstance(pose, torch.Tensor) or pose.ndim != 3 or tuple(pose.shape[1:]) != (model.num_joints, 3):
        got = f"{pose.dtype} {tuple(pose.shape)}" if isinstance(pose, torch.Tensor) else type(pose).__name__
        raise ValueError(f"{fn}: pose must be a float tensor [T, J={model.num_joints}, 3], got {got}")
    T = pose.shape[0]
    transl = torch.zeros(T, 3) if transl is None else transl.detach().reshape(T, 3)
    use_e = expression is not None and model.num_expr > 0 and expression.shape[-1] > 0
    return Motion(
        name,
        float(fps),
        list(model.joint_names),
        pose.detach().float().cpu(),
        transl.float().cpu(),
        expression.detach().reshape(T, -1).float().cpu() if use_e else None,
        list(model.expression_names) if use_e else [],
    )


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "motion"


def load_motions(cfg: AnimateConfig, model, shape, kind: str) -> list[tuple]:
    """The configured motions: built-ins (``cfg.motions``; None = all for ``kind``) then the BVH
    files, each subsampled by ``cfg.frame_step``; names made unique and file-safe.

    Returns:
        ``[(motion, source)]``: :class:`havefun.motion.Motion` and ``"builtin"`` or ``"bvh:<path>"``.

    Raises:
        ValueError: an unknown motion name (the message lists the available ones), or a bad BVH
            file (:class:`havefun.motion.BVHError`, naming the joint, line or frame).
        FileNotFoundError: a missing BVH file.
    """
    from havefun.motion import builtin_motion, list_motions, load_bvh_motion

    available = list_motions(kind)
    names = list(available) if cfg.motions is None else [str(n) for n in cfg.motions]
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown motion(s) {unknown} for the {kind} avatar; available: {', '.join(available)} (or bvh=[file.bvh])")
    motions = [(builtin_motion(n, model, shape, fps=cfg.fps), "builtin") for n in names]
    for p in cfg.bvh:
        m = load_bvh_motion(p, model, shape, joint_map=cfg.bvh_joint_map, axes=cfg.bvh_axes, fps=cfg.fps)
        motions.append((m, f"bvh:{p}"))
    out, seen = [], set()
    for m, src in motions:
        if cfg.frame_step > 1:
            m = _subsample(m, cfg.frame_step)
        base = _safe_name(m.name)
        n, k = base, 2
        while n in seen or n in ("turntable", "contact_sheet", "avatar", "animate"):
            n, k = f"{base}_{k}", k + 1
        seen.add(n)
        if n != m.name:
            m = m.slice(0, None, name=n)
        out.append((m, src))
    return out


def _subsample(m, step: int):
    from havefun.motion import Motion

    sl = slice(0, m.num_frames, step)
    e = None if m.expression is None else m.expression[sl]
    return Motion(m.name, m.fps / step, m.joint_names, m.poses[sl], m.transl[sl], e, m.expression_names if e is not None else [])


def _validate(cfg: AnimateConfig) -> None:
    problems = []
    if cfg.resolution < 16 or cfg.resolution % 16:
        problems.append(f"resolution must be a positive multiple of 16 (the H.264 macroblock), got {cfg.resolution}")
    if cfg.color not in COLOR_MODES:
        problems.append(f"color must be one of {COLOR_MODES}, got {cfg.color!r}")
    for key in ("frame_step", "turntable_frames", "sheet_columns", "sheet_tile", "batch_size", "render_batch", "texture_resolution"):
        if getattr(cfg, key) < 1:
            problems.append(f"{key} must be >= 1, got {getattr(cfg, key)}")
    if not cfg.fps > 0:
        problems.append(f"fps must be positive, got {cfg.fps}")
    if problems:
        raise ValueError("; ".join(problems))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def animate(cfg: AnimateConfig) -> dict:
    """Animate (and export) one reconstructed avatar; returns the summary written to ``animate.json``.

    Raises:
        FileNotFoundError: no ``avatar.pt`` in ``run_dir``, a missing BVH file, or (with
            ``require_viewer``) no three.js for the viewer (a broken install).
        ValueError: a bad config value, an unknown motion name, a bad BVH file, an unreadable
            checkpoint.
    """
    from havefun.avatar import Avatar
    from havefun.io import atomic_dir, check_out_dir, ensure_dir, write_json_atomic
    from havefun.motion import contact_sheet, render_frames, render_motion, write_video
    from havefun.motion.video import fit_cameras

    t_start = time.perf_counter()
    _validate(cfg)
    run = Path(cfg.run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"run_dir {run} does not exist (a folder written by python -m havefun.reconstruct)")
    if not (run / "avatar.pt").is_file():
        raise FileNotFoundError(f"no avatar.pt in {run} (did the reconstruction finish?)")
    meta_path = run / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    device = resolve_device(cfg.device)
    avatar = Avatar.load(run / "avatar.pt", device=device, model_dir=cfg.model_dir)
    model, kind = avatar.model, avatar.model.kind
    shape = avatar.shape.reshape(-1)
    loaded = load_motions(cfg, model, shape, kind)  # before any heavy work: bad names / files fail fast
    motions = [m for m, _ in loaded]
    if avatar.method == "static":
        warnings.warn("animate: the 'static' baseline has no skinning of its own; it is driven with the template's transferred weights", stacklevel=2)
    out_dir = check_out_dir(cfg.out_dir if cfg.out_dir else run / "animate", app="animate", markers=("animate.json",),
                            own=("*.mp4", "contact_sheet.png", "avatar.*"), inputs={f"bvh[{i}]": b for i, b in enumerate(cfg.bvh)},
                            parents_ok={"run_dir": run})
    ensure_dir(out_dir, writable=True)  # read-only / no permission: one line now, not after the rendering

    # everything is written into a temporary folder that replaces out_dir at the end: a failed run never
    # replaces the earlier animation, not even in part (havefun.io.atomic_dir)
    with atomic_dir(out_dir) as work:
        # ---- once: extraction and skinning transfer
        _sync(device)
        t0 = time.perf_counter()
        mesh = drivable_mesh(avatar, cfg.color)
        _sync(device)
        extract_s = time.perf_counter() - t0
        print(f"[animate] {run}: {kind} avatar ({avatar.method}), mesh {mesh.num_verts} verts / {int(mesh.faces.shape[0])} faces, "
              f"extracted + skinning transferred once in {extract_s:.2f} s, device {device}")

        # warm-up (Warp module load, allocator), excluded from the timings
        with torch.no_grad():
            v0 = mesh.drive(motions[0].slice(0, 1)) if motions else mesh.verts[None]
            render_frames(mesh, v0, fit_cameras(v0[0], [cfg.azimuth], width=cfg.resolution, height=cfg.resolution), batch_size=1)

        records, rows = [], {}
        drive_s = render_s = 0.0
        n_frames = 0
        for m, source in loaded:
            _sync(device)
            t0 = time.perf_counter()
            verts = mesh.drive(m, batch_size=cfg.batch_size)
            _sync(device)
            t1 = time.perf_counter()
            frames = render_motion(mesh, m, resolution=cfg.resolution, azimuth_deg=cfg.azimuth, orbit_deg=cfg.orbit,
                                   verts_tv3=verts, batch_size=cfg.render_batch)
            _sync(device)
            t2 = time.perf_counter()
            video = write_video(frames, work / f"{m.name}.mp4", m.fps)
            d, r = t1 - t0, t2 - t1
            drive_s, render_s, n_frames = drive_s + d, render_s + r, n_frames + m.num_frames
            idx_cols = torch.linspace(0, m.num_frames - 1, min(cfg.sheet_columns, m.num_frames)).round().long().tolist()
            rows[m.name] = frames[idx_cols]  # only the sheet's columns are kept in memory
            rec = {"name": m.name, "source": source, "frames": m.num_frames, "fps": m.fps,
                   "video": video.name, "drive_s": d, "render_s": r, "drive_fps": m.num_frames / max(d, 1e-9),
                   "render_fps": m.num_frames / max(r, 1e-9), "sheet_frames": idx_cols}
            records.append(rec)
            print(f"[animate] {m.name}: {m.num_frames} frames, driving (LBS) {rec['drive_fps']:.1f} frames/s, "
                  f"rendering {rec['render_fps']:.1f} frames/s at {cfg.resolution}² -> {out_dir / video.name}")

        turntable = None
        if cfg.turntable:
            from havefun.motion import render_turntable

            _sync(device)
            t0 = time.perf_counter()
            tt = render_turntable(mesh, None, num_frames=cfg.turntable_frames, resolution=cfg.resolution, batch_size=cfg.render_batch)
            _sync(device)
            tt_s = time.perf_counter() - t0
            path = write_video(tt, work / "turntable.mp4", 24.0)
            turntable = {"video": path.name, "frames": cfg.turntable_frames, "render_fps": cfg.turntable_frames / max(tt_s, 1e-9)}
            print(f"[animate] turntable: {cfg.turntable_frames} frames, rendering {turntable['render_fps']:.1f} frames/s -> {out_dir / path.name}")

        sheet = None
        if rows:
            sheet = work / "contact_sheet.png"
            contact_sheet(rows, sheet, columns=cfg.sheet_columns, tile=cfg.sheet_tile)
            print(f"[animate] contact sheet -> {out_dir / sheet.name}")

        exported = None
        if cfg.export:
            from havefun.export import export_avatar, find_three, read_glb, three_version
            from havefun.export.viewer import ThreeNotFoundError

            try:
                root = find_three()
                viewer = {"written": True, "three": three_version(root), "three_dir": str(root)}
            except ThreeNotFoundError as e:
                viewer = {"written": False, "skipped": str(e)}
            t0 = time.perf_counter()
            files = export_avatar(mesh, work / "avatar", motions, texture_resolution=cfg.texture_resolution, require_viewer=cfg.require_viewer)
            viewer["written"] = "html" in files
            doc, _ = read_glb(files["glb"])
            exported = {"files": {k: p.name for k, p in files.items()}, "clips": [a["name"] for a in doc.get("animations", [])],
                        "glb_vertices": int(doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"]),
                        "viewer": viewer, "seconds": time.perf_counter() - t0}
            print(f"[animate] exported {', '.join(p.name for p in files.values())} ({len(exported['clips'])} clips)"
                  + (f"; viewer with three.js {viewer['three']}" if viewer["written"] else f"; viewer: skipped ({viewer.get('skipped', '?')})"))

        summary = {
            "run_dir": str(run),
            "out_dir": str(out_dir),
            "subject": meta.get("subject"),
            "kind": kind,
            "method": avatar.method,
            "variant": meta.get("variant", ""),
            "shots": meta.get("shots"),
            "device": str(device),
            "resolution": cfg.resolution,
            "color": cfg.color,
            "orbit_deg": cfg.orbit,
            "mesh": {"verts": mesh.num_verts, "faces": int(mesh.faces.shape[0]), "joints": model.num_joints,
                     "expressions": 0 if mesh.E is None else int(mesh.E.shape[2])},
            "extract_s": extract_s,
            "frames": n_frames,
            "drive_fps": n_frames / max(drive_s, 1e-9) if n_frames else None,  # LBS only, all motions
            "render_fps": n_frames / max(render_s, 1e-9) if n_frames else None,  # rasterize + colour + shade
            "motions": records,
            "turntable": turntable,
            "contact_sheet": None if sheet is None else sheet.name,
            "export": exported,
            "seconds": time.perf_counter() - t_start,
        }
        write_json_atomic(work / "animate.json", summary)
    if n_frames:
        print(f"[animate] {n_frames} frames: driving (LBS only) {summary['drive_fps']:.1f} frames/s, "
              f"rendering {summary['render_fps']:.1f} frames/s ({cfg.resolution}², color={cfg.color}, {device}) -> {out_dir / 'animate.json'}")
    return summary


@hydra_app("animate", register=register_configs, required=("run_dir",), example="run_dir=results/reconstruct/RUN", errors=(EmptySurfaceError,))
def main(cfg: AnimateConfig) -> None:
    animate(cfg)


if __name__ == "__main__":
    main()
