"""Frames per second of :func:`havefun.motion.drive` (LBS per frame) and of rendering driven frames.

``python -m havefun.motion.bench [--device cpu|cuda] [--kind body|hand] [--frames 120] [--verts 100000]``

Prints one line per case: the template mesh, a denser mesh of ``--verts`` vertices (a stand-in for
an extracted DMTet mesh, skinning weights copied from random template vertices), and the render
of driven frames at 512². Timings exclude the first (warm-up) call.
"""

from __future__ import annotations

import argparse
import time

import torch

__all__ = ["bench_drive", "main"]


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def bench_drive(model, verts, W, motion, E=None, repeats: int = 3, batch_size: int = 32) -> float:
    """Frames per second of ``drive`` (best of ``repeats`` after one warm-up call)."""
    from havefun.motion.drive import drive

    drive(verts, W, model, None, motion.slice(0, min(4, motion.num_frames)), E, batch_size=batch_size)
    best = float("inf")
    for _ in range(repeats):
        _sync(verts.device)
        t = time.perf_counter()
        drive(verts, W, model, None, motion, E, batch_size=batch_size)
        _sync(verts.device)
        best = min(best, time.perf_counter() - t)
    return motion.num_frames / best


def main(argv=None) -> int:
    from havefun.body import load_model
    from havefun.motion import DrivableMesh, builtin_motion
    from havefun.motion.video import render_motion

    p = argparse.ArgumentParser(prog="python -m havefun.motion.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--kind", default="body", choices=["body", "hand"])
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--verts", type=int, default=100_000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--render-frames", type=int, default=8)
    a = p.parse_args(argv)
    dev = torch.device(a.device)
    model = load_model(a.kind, device=dev)
    motion = builtin_motion("talk" if a.kind == "body" else "count", model)
    while motion.num_frames < a.frames:
        motion = type(motion)(motion.name, motion.fps, motion.joint_names, torch.cat([motion.poses] * 2), torch.cat([motion.transl] * 2),
                              None if motion.expression is None else torch.cat([motion.expression] * 2), motion.expression_names)
    motion = motion.slice(0, a.frames)
    verts, _ = model.template()
    E = model.expr_dirs if model.num_expr else None
    print(f"device {dev} ({torch.cuda.get_device_name(dev) if dev.type == 'cuda' else f'{torch.get_num_threads()} CPU threads'}), "
          f"{a.kind} motion '{motion.name}' {motion.num_frames} frames, batch {a.batch_size}")
    fps = bench_drive(model, verts, model.skin_weights, motion, E, batch_size=a.batch_size)
    print(f"drive  template  V={verts.shape[0]:>7}: {fps:8.1f} frames/s")
    gen = torch.Generator().manual_seed(0)
    pick = torch.randint(0, verts.shape[0], (a.verts,), generator=gen).to(dev)
    dense = verts[pick] + torch.randn(a.verts, 3, generator=gen).to(dev) * 1e-3
    fps = bench_drive(model, dense, model.skin_weights[pick], motion, None if E is None else E[pick], batch_size=a.batch_size)
    print(f"drive  dense     V={a.verts:>7}: {fps:8.1f} frames/s")
    mesh = DrivableMesh.from_template(model, color_fn=lambda q: (q - q.min()) / (q.max() - q.min()))
    short = motion.slice(0, a.render_frames)
    V = mesh.drive(short)
    render_motion(mesh, short.slice(0, 2), resolution=512, verts_tv3=V[:2])
    _sync(dev)
    t = time.perf_counter()
    render_motion(mesh, short, resolution=512, verts_tv3=V)
    _sync(dev)
    print(f"render template 512x512       : {short.num_frames / (time.perf_counter() - t):8.1f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
