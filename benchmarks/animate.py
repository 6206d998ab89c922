"""Frames per second of driving an avatar (LBS per frame) and of rendering the driven frames.

    python benchmarks/animate.py --device cpu --write
    python benchmarks/animate.py --device cuda --write            # the GPU machine

Cases, for the body (the built-in ``talk`` motion: pose + 52 expression blendshapes) and the hand
(``count``): ``havefun.motion.drive`` on the model's template and on a dense mesh of ``--verts``
vertices (a stand-in for an extracted DMTet mesh: points near random template vertices with those
vertices' skinning weights and blendshapes), in batches of ``--batch-size`` frames; and
``render_frames`` of driven frames at 512² (the Warp rasterizer, the project's lights). The
canonical mesh and its skinning weights exist before timing starts (driving is LBS only). Each
figure is the best of ``--repeats`` timed runs after a warm-up run, the device synchronised.
``--write`` replaces this device type's block of the "Animation" section of docs/PERFORMANCE.md
(``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks

TITLE = "Animation: driving and rendering frames"
INTRO = (
    "`havefun.motion.drive` (LBS + expression blendshapes per frame, in batches) of the body's `talk` and the "
    "hand's `count` motion, on the model's template and on a dense stand-in mesh (points near random "
    "template vertices with their skinning weights and blendshapes), and `render_frames` of driven "
    "frames at 512² (Warp rasterizer). The canonical mesh and its skinning weights exist before timing starts. "
    "Frames per second of the best of the timed runs after a warm-up run, the device synchronised."
)


def _repeat_motion(motion, frames: int):
    M = type(motion)
    while motion.num_frames < frames:
        motion = M(motion.name, motion.fps, motion.joint_names, torch.cat([motion.poses] * 2), torch.cat([motion.transl] * 2),
                   None if motion.expression is None else torch.cat([motion.expression] * 2), motion.expression_names)
    return motion.slice(0, frames)


def _best_fps(fn, frames: int, device, repeats: int) -> float:
    """Frames per second of the fastest of ``repeats`` timed runs after one warm-up run (kernel compilation, caches)."""
    _, fastest_ms = median_ms(fn, device, 1, repeats)
    return frames / (fastest_ms / 1e3)


def bench_kind(kind: str, device: torch.device, frames: int, verts_dense: int, batch: int, render_frames: int, repeats: int) -> list[dict]:
    from havefun.body import load_model
    from havefun.motion import DrivableMesh, builtin_motion
    from havefun.motion.drive import drive
    from havefun.motion.video import fit_cameras, render_frames as render

    model = load_model(kind, device=device)
    motion = _repeat_motion(builtin_motion("talk" if kind == "body" else "count", model), frames)
    verts, faces = model.template()
    E = model.expr_dirs if model.num_expr else None
    rows = []
    fps = _best_fps(lambda: drive(verts, model.skin_weights, model, None, motion, E, batch_size=batch), frames, device, repeats)
    rows.append({"kind": kind, "case": "drive, template", "V": verts.shape[0], "frames": frames, "fps": fps})

    gen = torch.Generator().manual_seed(0)
    pick = torch.randint(0, verts.shape[0], (verts_dense,), generator=gen).to(device)
    dense = verts[pick] + (torch.randn(verts_dense, 3, generator=gen) * 1e-3).to(device)
    Wd, Ed = model.skin_weights[pick], None if E is None else E[pick]
    fps = _best_fps(lambda: drive(dense, Wd, model, None, motion, Ed, batch_size=batch), frames, device, repeats)
    rows.append({"kind": kind, "case": "drive, dense mesh", "V": verts_dense, "frames": frames, "fps": fps})

    span = (verts.max(0).values - verts.min(0).values).clamp_min(1e-6)
    mesh = DrivableMesh.from_template(model, color_fn=lambda q: (q - verts.min(0).values) / span)
    short = motion.slice(0, render_frames)
    V = mesh.drive(short)
    cams = fit_cameras(V[:, ::max(1, V.shape[1] // 4000)], [0.0], width=512, height=512)
    fps = _best_fps(lambda: render(mesh, V, cams), render_frames, device, repeats)
    rows.append({"kind": kind, "case": "render driven frames, 512²", "V": verts.shape[0], "frames": render_frames, "fps": fps})
    return rows


def markdown(rows: list[dict], device: torch.device, batch: int) -> str:
    lines = [machine_line(device) + f" Frames driven in batches of {batch}.", "",
             "| subject | case | vertices | frames | frames / s |", "|---|---|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['kind']} | {r['case']} | {r['V']:,} | {r['frames']} | {r['fps']:,.1f} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--kinds", nargs="+", default=["body", "hand"], choices=["body", "hand"])
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--verts", type=int, default=100_000, help="vertices of the dense stand-in mesh")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--render-frames", type=int, default=None, help="default 8 (cpu) / 60 (cuda)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads on the CPU")
    add_write_args(p)
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("animate.py: --device cuda but torch.cuda.is_available() is False")
    if device.type == "cpu":
        torch.set_num_threads(a.threads)
    render_frames = a.render_frames or (8 if device.type == "cpu" else 60)
    rows = []
    for kind in a.kinds:
        for r in bench_kind(kind, device, a.frames, a.verts, a.batch_size, render_frames, a.repeats):
            rows.append(r)
            print(f"{r['kind']:5s} {r['case']:28s} V={r['V']:>7,}: {r['fps']:9.1f} frames/s", flush=True)
    text = markdown(rows, device, a.batch_size)
    print("\n" + text)
    if a.write:
        write_section_blocks("animate", TITLE, INTRO, device, text, a.perf_file)
        print(f"wrote {a.perf_file}")


if __name__ == "__main__":
    main()
