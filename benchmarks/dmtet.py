"""Time one DMTet geometry step: marching tets + skinning transfer + LBS (+ backward).

One step is what the reconstruction loop does for the geometry every iteration:

1. ``mesh = dmtet()``                       displaced grid + Warp marching tets (paper Eq. 6)
2. ``transfer_skinning(mesh.verts, ...)``   nearest template triangle + barycentric W, E (Eq. 7)
3. ``lbs(mesh.verts, W, T, E, psi)``        blend skinning to a pose (Eq. 8), batch of views
4. ``loss.backward()``                      back through LBS and Eq. 6 to the SDF and displacement

Warm-up steps are discarded; the median of the timed steps is reported, each step bracketed by
device synchronisation (``torch.cuda.synchronize``), stage times by CUDA events on the GPU. The
marching tets read their output sizes on the host once per step (the one host sync of the step).

    python benchmarks/dmtet.py --device cpu                      # CPU presets 32, 48, 64
    python benchmarks/dmtet.py --device cuda                     # the paper-scale grid (+ 64)
    python benchmarks/dmtet.py --device cuda --write             # update docs/PERFORMANCE.md
    python benchmarks/dmtet.py --from-json results.json --write  # write saved results

``--write`` replaces this device type's block of the "DMTet" section of docs/PERFORMANCE.md
(``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from _common import add_write_args, machine_line, sync, write_section_blocks
from havefun.body import canonical_to_pose
from havefun.geometry import (
    DMTet,
    TemplateMesh,
    lbs,
    require_nonempty,
    transfer_skinning,
)
from havefun.geometry._synthetic import SyntheticLimbModel

STAGES = ("extract", "transfer", "lbs", "backward")
TITLE = "DMTet geometry step"
INTRO = (
    "One step = marching tets (Warp) + skinning transfer (Warp BVH) + LBS of `views` poses + backward to the "
    "SDF and displacement. Median of timed steps after warm-up, device-synchronised; stage columns are medians "
    "of their own (CUDA events on the GPU). The marching tets read the output size on the host once per step "
    "(the only host sync). Warp's CPU kernels run single-threaded."
)


def load_template(kind: str, device, views: int, template_file: Path | None = None) -> dict:
    """The template of the step: canonical mesh, skinning weights, blendshapes and ``views`` pose
    transforms (canonical -> pose, :func:`havefun.body.canonical_to_pose` of random poses).

    From ``havefun.body`` (Anny body / hand), the synthetic limb, or a file written by
    ``--export-template`` (for machines without the model assets).
    """
    if template_file is not None:
        t = torch.load(template_file, map_location=device)
        t["transforms"] = t["transforms"][:views]
        if t["transforms"].shape[0] < views:
            raise SystemExit(f"{template_file} holds {t['transforms'].shape[0]} poses, fewer than --views {views}")
        return t
    name, model = None, None
    if kind in ("body", "hand"):
        try:
            import havefun.body as body

            name, model = f"anny-{kind}", body.load_model(kind).to(device)
        except Exception as exc:  # noqa: BLE001 - fall back, and say so
            print(f"[dmtet bench] could not load the {kind} model ({exc}); using the synthetic limb", file=sys.stderr)
    if model is None:
        name = "synthetic-limb"
        model = SyntheticLimbModel(num_bones=3, num_expr=2, length=1.7, radius=0.25, n_around=64, n_cap=16, n_body=64)
        model = model.to(device)
    tv, tf = model.template()
    j = model.skin_weights.shape[1]
    gen = torch.Generator().manual_seed(0)
    pose = (model.canonical_pose()[None] + 0.2 * torch.randn(views, j, 3, generator=gen).to(device)).detach()
    with torch.no_grad():
        transforms = canonical_to_pose(model, pose)
    return {
        "name": name,
        "verts": tv.detach().to(device),
        "faces": tf.to(device),
        "skin_weights": model.skin_weights.to(device),
        "expr_dirs": model.expr_dirs.to(device),
        "transforms": transforms,
    }


class Timer:
    """Stage marks within a step: CUDA events on the GPU, ``perf_counter`` on the CPU."""

    def __init__(self, device):
        self.device = device
        self.cuda = device.type == "cuda"

    def sync(self):
        sync(self.device)

    def mark(self):
        if self.cuda:
            ev = torch.cuda.Event(enable_timing=True)
            ev.record()
            return ev
        return time.perf_counter()

    def elapsed_ms(self, a, b):
        return a.elapsed_time(b) if self.cuda else (b - a) * 1e3


def bench_grid(grid: str, tpl: dict, device, iters: int, warmup: int) -> dict:
    """``grid``: a preset name for the cubic grid, or ``box:<cells>`` for :func:`box_grid`."""
    tv, tf = tpl["verts"], tpl["faces"]
    if grid.startswith("box:"):
        dm = DMTet.from_mesh(tv, tf, grid=int(grid[4:]), shape="box", margin=0.1)
    else:
        dm = DMTet.from_mesh(tv, tf, grid=grid, margin=0.1)
    tm = TemplateMesh(tv, tf)
    weights = tpl["skin_weights"]
    expr = tpl["expr_dirs"] if tpl["expr_dirs"].shape[-1] else None
    j = weights.shape[1]
    T = tpl["transforms"]
    views = T.shape[0]
    gen = torch.Generator().manual_seed(1)
    psi = torch.randn(views, expr.shape[-1], generator=gen).to(device) if expr is not None else None
    timer = Timer(device)
    totals, stages, sizes = [], {s: [] for s in STAGES}, None
    for it in range(warmup + iters):
        dm.zero_grad(set_to_none=True)
        timer.sync()
        t0 = time.perf_counter()
        m0 = timer.mark()
        mesh = require_nonempty(dm(), where="benchmark")
        m1 = timer.mark()
        W, E, _, _ = transfer_skinning(mesh.verts.detach(), tm, weights, expr)
        m2 = timer.mark()
        posed = lbs(mesh.verts, W, T, E, psi)
        m3 = timer.mark()
        posed.square().mean().backward()
        m4 = timer.mark()
        timer.sync()
        t1 = time.perf_counter()
        if it >= warmup:
            totals.append((t1 - t0) * 1e3)
            for s, (a, b) in zip(STAGES, ((m0, m1), (m1, m2), (m2, m3), (m3, m4))):
                stages[s].append(timer.elapsed_ms(a, b))
        sizes = (mesh.num_verts, mesh.num_faces)
    g = dm.grid
    return {
        "grid": grid if not grid.startswith("box:") else f"box {'x'.join(map(str, g.res))}",
        "cell_cm": 100 * g.cell_size,
        "grid_verts": g.num_verts,
        "grid_tets": g.num_tets,
        "mesh_verts": sizes[0],
        "mesh_faces": sizes[1],
        "bones": j,
        "expr": 0 if expr is None else int(expr.shape[-1]),
        "views": views,
        "step_ms": statistics.median(totals),
        **{f"{s}_ms": statistics.median(v) for s, v in stages.items()},
    }


def _legacy_line(info: dict) -> str:
    """The machine line of a ``--json`` file saved before the shared machine line (its ``info`` dict)."""
    return (f"Device **{info['device']}**: {info['machine']}; torch {info['torch']}, warp {info['warp']}, "
            f"Python {info['python']}; commit `{info['commit']}`, {info['date']}.")


def to_markdown(info: dict, rows: list[dict], template: str) -> str:
    """This device's block: the machine line (``info["line"]``), the template and the table."""
    line = info["line"] if "line" in info else _legacy_line(info)
    lines = [
        f"{line} Template: {template}.",
        "",
        "| grid | cell cm | grid verts | tets | mesh verts | mesh faces | bones | views | extract ms | transfer ms | LBS ms | backward ms | **step ms** |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['grid']} | {r.get('cell_cm', float('nan')):.2f} | {r['grid_verts']:,} | {r['grid_tets']:,} | {r['mesh_verts']:,} | {r['mesh_faces']:,} | "
            f"{r['bones']} | {r['views']} | {r['extract_ms']:.2f} | {r['transfer_ms']:.2f} | {r['lbs_ms']:.2f} | "
            f"{r['backward_ms']:.2f} | **{r['step_ms']:.2f}** |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--grids", nargs="*", default=None, help="cubic grid presets, or box:<cells> (default: 32 48 64 on cpu, paper 64 box:76 on cuda)")
    p.add_argument("--template", default="body", choices=["body", "hand", "synthetic"])
    p.add_argument("--views", type=int, default=1, help="poses skinned per step (batch)")
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--template-file", type=Path, default=None, help="a template saved by --export-template")
    p.add_argument("--export-template", type=Path, default=None, help="save the template (+ poses) for another machine and exit")
    p.add_argument("--json", type=Path, default=None, help="also save the results as JSON")
    p.add_argument("--from-json", type=Path, default=None, help="render saved results instead of running")
    add_write_args(p)
    args = p.parse_args(argv)

    if args.from_json:
        saved = json.loads(args.from_json.read_text())
        info, rows, template = saved["info"], saved["rows"], saved["template"]
    else:
        device = torch.device(args.device)
        if device.type == "cuda" and not torch.cuda.is_available():
            p.error("--device cuda: no CUDA device")
        grids = args.grids or (["32", "48", "64"] if device.type == "cpu" else ["paper", "64", "box:76"])
        iters = args.iters or (5 if device.type == "cpu" else 50)
        tpl = load_template(args.template, device, args.views, args.template_file)
        template = tpl["name"]
        if args.export_template:
            torch.save({k: (v.cpu() if isinstance(v, torch.Tensor) else v) for k, v in tpl.items()}, args.export_template)
            print(f"[dmtet bench] wrote {args.export_template}", file=sys.stderr)
            return 0
        rows = []
        for g in grids:
            rows.append(bench_grid(g, tpl, device, iters, args.warmup))
            print(f"[dmtet bench] {g}: {rows[-1]['step_ms']:.2f} ms/step", file=sys.stderr)
        info = {"device": device.type, "line": machine_line(device)}
    md = to_markdown(info, rows, template)
    print(md)
    if args.json:
        args.json.write_text(json.dumps({"info": info, "rows": rows, "template": template}, indent=1))
    if args.write:
        write_section_blocks("dmtet", TITLE, INTRO, info["device"], md, args.perf_file)
        print(f"[dmtet bench] wrote {args.perf_file}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
