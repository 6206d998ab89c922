"""Time the enclosed-void fill of the outputs' extraction (``model.fill_voids``, havefun/geometry/voids.py).

For the Anny body and hand templates on the CPU default's box grids (48 cells along the longest side, the
avatar's), each grid's SDF the template's signed distance with one void put in (the grid vertex deepest inside made
outside, a pocket the surface encloses):

* ``enclosed_outside``: the connected-components pass over the grid's edges alone;
* ``extract``: ``DMTet()`` as the training loop extracts (no fill);
* ``extract + fill``: ``DMTet(fill_voids=True)`` as the outputs extract (the final mesh, evaluation, export).

Median of timed calls after warm-up, device-synchronised.

    python benchmarks/voids.py [--device cpu|cuda] [--grids 48 64] [--write]
"""

from __future__ import annotations

import argparse
import sys

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks
from havefun.geometry import DMTet

TITLE = "Enclosed-void fill of the outputs' extraction"
INTRO = (
    "`model.fill_voids` (docs/GEOMETRY.md): the grid's enclosed outside vertices are found by a connected-components "
    "pass over its edges and counted inside before marching tets, in the outputs' extraction only (the training loop "
    "extracts without it). The Anny templates' own signed distance on the CPU default's box grids, one void put in; "
    "median of timed calls after warm-up, device-synchronised."
)


def bench(kind: str, cells: int, device, warmup: int, iters: int) -> dict:
    import havefun.body as body

    model = body.load_model(kind).to(device)
    tv, tf = model.template()
    dm = DMTet.from_mesh(tv.detach(), tf, grid=cells, shape="box", margin=0.1).to(device)
    with torch.no_grad():
        dm.sdf[int(torch.argmin(dm.sdf))] = 0.5 * dm.cell_size  # a pocket inside the surface
    voids = int(dm.enclosed_voids().sum())
    if voids < 1:
        raise SystemExit(f"voids bench: no void on the {kind} at {cells} cells")
    with torch.no_grad():
        t_cc, _ = median_ms(lambda: dm.enclosed_voids(), device, warmup, iters)
        t_plain, _ = median_ms(lambda: dm(), device, warmup, iters)
        t_fill, _ = median_ms(lambda: dm(fill_voids=True), device, warmup, iters)
        plain, filled = dm(), dm(fill_voids=True)
    g = dm.grid
    return {"kind": kind, "grid": "x".join(map(str, g.res)), "grid_verts": g.num_verts, "grid_edges": int(dm.edges.shape[0]),
            "faces": plain.num_faces, "faces_filled": filled.num_faces, "cc_ms": t_cc, "extract_ms": t_plain, "fill_ms": t_fill}


def to_markdown(line: str, rows: list[dict]) -> str:
    out = [line, "", "| template | box grid | grid verts | grid edges | mesh faces (filled) | enclosed_outside ms | extract ms | **extract + fill ms** |",
           "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| anny-{r['kind']} | {r['grid']} | {r['grid_verts']:,} | {r['grid_edges']:,} | {r['faces']:,} ({r['faces_filled']:,}) | "
                   f"{r['cc_ms']:.1f} | {r['extract_ms']:.1f} | **{r['fill_ms']:.1f}** |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--grids", nargs="*", type=int, default=[48, 64], help="cells along the longest side (box grids)")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--iters", type=int, default=None)
    add_write_args(p)
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: no CUDA device")
    iters = a.iters or (7 if device.type == "cpu" else 50)
    rows = []
    for kind in ("body", "hand"):
        for cells in a.grids:
            rows.append(bench(kind, cells, device, a.warmup, iters))
            print(f"[voids bench] {kind} {cells}: fill {rows[-1]['fill_ms']:.1f} ms, extract {rows[-1]['extract_ms']:.1f} ms", file=sys.stderr)
    md = to_markdown(machine_line(device, load=True), rows)
    print(md)
    if a.write:
        write_section_blocks("voids", TITLE, INTRO, device, md, a.perf_file)
        print(f"[voids bench] wrote {a.perf_file}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
