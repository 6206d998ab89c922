"""Time the enclosed-void fill of the outputs' extraction (``model.fill_voids``) and the detached-island drop of
every extraction (``model.drop_islands``), havefun/geometry/voids.py.

For the Anny body and hand templates on the CPU default's box grids (48 cells along the longest side, the
avatar's; 64 the body's at 2 photos), each grid's SDF the template's signed distance with one void put in (the grid
vertex deepest inside made outside, a pocket the surface encloses) and one island (the vertex furthest outside made
inside, a speck beside the surface):

* ``enclosed_outside``, ``detached_inside``: the connected-components passes over the grid's edges alone;
* ``extract``: ``DMTet()`` without either;
* ``extract + drop``: ``DMTet(drop_islands=True)`` as the training loop extracts with ``model.drop_islands``;
* ``extract + drop + fill``: ``DMTet(fill_voids=True, drop_islands=True)`` as the outputs extract then (the final
  mesh, evaluation, export).

Median of timed calls after warm-up, device-synchronised.

    python benchmarks/voids.py [--device cpu|cuda] [--grids 48 64] [--write]
"""

from __future__ import annotations

import argparse
import sys

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks
from havefun.geometry import DMTet, detached_inside

TITLE = "Enclosed-void fill and detached-island drop of the extraction"
INTRO = (
    "`model.fill_voids` (docs/GEOMETRY.md): the grid's enclosed outside vertices are found by a connected-components "
    "pass over its edges and counted inside before marching tets, in the outputs' extraction only (the training loop "
    "extracts without it). `model.drop_islands`: the inside vertices not joined to the largest inside region, found "
    "by the same pass over the inside vertices and counted outside, in every extraction (training and outputs). The "
    "Anny templates' own signed distance on the CPU default's box grids, one void and one island put in; median of "
    "timed calls after warm-up, device-synchronised."
)


def bench(kind: str, cells: int, device, warmup: int, iters: int) -> dict:
    import havefun.body as body

    model = body.load_model(kind).to(device)
    tv, tf = model.template()
    dm = DMTet.from_mesh(tv.detach(), tf, grid=cells, shape="box", margin=0.1).to(device)
    with torch.no_grad():
        dm.sdf[int(torch.argmin(dm.sdf))] = 0.5 * dm.cell_size  # a pocket inside the surface
        dm.sdf[int(torch.argmax(dm.sdf))] = -0.5 * dm.cell_size  # a speck outside it
    if int(dm.enclosed_voids().sum()) < 1 or int(detached_inside(dm.sdf.detach(), dm.edges).sum()) < 1:
        raise SystemExit(f"voids bench: no void or no island on the {kind} at {cells} cells")
    with torch.no_grad():
        t_cc, _ = median_ms(lambda: dm.enclosed_voids(), device, warmup, iters)
        t_isl, _ = median_ms(lambda: detached_inside(dm.sdf, dm.edges), device, warmup, iters)
        t_plain, _ = median_ms(lambda: dm(), device, warmup, iters)
        t_drop, _ = median_ms(lambda: dm(drop_islands=True), device, warmup, iters)
        t_both, _ = median_ms(lambda: dm(fill_voids=True, drop_islands=True), device, warmup, iters)
        plain, both = dm(), dm(fill_voids=True, drop_islands=True)
    g = dm.grid
    return {"kind": kind, "grid": "x".join(map(str, g.res)), "grid_verts": g.num_verts, "grid_edges": int(dm.edges.shape[0]),
            "faces": plain.num_faces, "faces_both": both.num_faces, "cc_ms": t_cc, "isl_ms": t_isl, "extract_ms": t_plain,
            "drop_ms": t_drop, "both_ms": t_both}


def to_markdown(line: str, rows: list[dict]) -> str:
    out = [line, "", "| template | box grid | grid verts | grid edges | mesh faces (dropped + filled) | enclosed_outside ms | "
                     "detached_inside ms | extract ms | **extract + drop ms** | extract + drop + fill ms |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| anny-{r['kind']} | {r['grid']} | {r['grid_verts']:,} | {r['grid_edges']:,} | {r['faces']:,} ({r['faces_both']:,}) | "
                   f"{r['cc_ms']:.1f} | {r['isl_ms']:.1f} | {r['extract_ms']:.1f} | **{r['drop_ms']:.1f}** | {r['both_ms']:.1f} |")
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
            r = rows[-1]
            print(f"[voids bench] {kind} {cells}: extract {r['extract_ms']:.1f} ms, + drop {r['drop_ms']:.1f}, + drop + fill {r['both_ms']:.1f}", file=sys.stderr)
    md = to_markdown(machine_line(device, load=True), rows)
    print(md)
    if a.write:
        write_section_blocks("voids", TITLE, INTRO, device, md, a.perf_file)
        print(f"[voids bench] wrote {a.perf_file}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
