"""The Warp rasterizer beside nvdiffrast on the same meshes, cameras and card, in one process.

One step, for each library: rasterize + interpolate (3-channel vertex colour) + antialias, loss = mean
of the antialiased colour, backward to the clip-space positions and the colours (benchmarks/raster.py's
step). Meshes: the Anny body (27k triangles) and noisy UV spheres of about 55k, 500k and 1M triangles,
B views orbiting the mesh at 512². The two libraries' steps are timed alternately (median over
``--iters`` after ``--warmup``, device synchronised around each run, host overhead included), and
their coverage masks and antialiased colours compared.

nvdiffrast is not a dependency: it is not on PyPI; for the benchmark only, build its public source
on the GPU machine (``pip install --no-build-isolation`` of github.com/NVlabs/nvdiffrast) and put it
on ``PYTHONPATH``. None of its code is in this project.

    python benchmarks/raster_nvdiffrast.py [--res 512] [--views 1 8] [--write]

``--write`` puts the table in the "Rasterizer vs nvdiffrast" section of docs/PERFORMANCE.md.
"""

from __future__ import annotations

import argparse

import torch

from _common import add_write_args, machine_line, median_ms, write_block
from havefun.render.rasterize import antialias, interpolate, rasterize
from raster import anny_body, orbit_clip, uv_sphere

TITLE = "Rasterizer vs nvdiffrast (`benchmarks/raster_nvdiffrast.py`)"
INTRO = (
    "Rasterize + interpolate + antialias forward + backward (benchmarks/raster.py's step) with the project's Warp "
    "rasterizer and with nvdiffrast (built from its public source on the same machine for this benchmark only), "
    "same meshes, cameras and card, timed alternately in one process. Median wall time per step, device "
    "synchronised (host overhead included). ratio = ours / nvdiffrast (goal: ≤ 1.5)."
)


def scenes(mesh_file: str | None = None):
    v, f, src = anny_body(mesh_file)
    yield f"Anny body ({src})", v, f
    for n_lat, n_lon in ((166, 166), (500, 500), (708, 708)):
        v, f = uv_sphere(n_lat, n_lon, noise=0.01)
        yield f"sphere {f.shape[0] / 1e3:.0f}k", v, f


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--views", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--mesh-file", default=None, help="the body mesh from this file (benchmarks/raster.py --export-mesh)")
    add_write_args(ap)
    a = ap.parse_args(argv)
    import nvdiffrast.torch as dr

    device = torch.device("cuda")
    ctx = dr.RasterizeCudaContext(device=device)
    res = a.res
    rows = []
    for name, verts, faces in scenes(a.mesh_file):
        for B in a.views:
            pos0 = orbit_clip(verts, B, res, res).to(device)
            tri = faces.to(device).int().contiguous()
            rgb0 = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(0)).to(device)

            def ours():
                pos = pos0.detach().requires_grad_(True)
                rgb = rgb0.detach().requires_grad_(True)
                rast = rasterize(pos, tri, (res, res))
                out = antialias(interpolate(rgb, rast, tri), rast, pos, tri)
                out.mean().backward()
                return rast, out

            def theirs():
                pos = pos0.detach().requires_grad_(True)
                rgb = rgb0.detach().requires_grad_(True)
                rast, _ = dr.rasterize(ctx, pos, tri, resolution=[res, res])
                col, _ = dr.interpolate(rgb[None].expand(B, -1, -1).contiguous(), rast, tri)
                out = dr.antialias(col, rast, pos, tri)
                out.mean().backward()
                return rast, out

            ra, oa = ours()
            rb, ob = theirs()
            cov_a, cov_b = (ra[..., 3] > 0), (rb[..., 3] > 0)
            agree = float((cov_a == cov_b).float().mean())
            both = (cov_a & cov_b)[..., None].expand_as(oa)
            diff = float((oa - ob).abs()[both].mean()) if bool(both.any()) else float("nan")
            t_a, t_b = [], []
            for _ in range(3):  # alternate: drift of clocks or host load hits both
                t_a.append(median_ms(ours, device, a.warmup, a.iters // 3 or 1)[0])
                t_b.append(median_ms(theirs, device, a.warmup, a.iters // 3 or 1)[0])
            ms_a, ms_b = sorted(t_a)[1], sorted(t_b)[1]
            rows.append(dict(scene=name, tris=faces.shape[0], views=B, ours=ms_a, nvdr=ms_b, agree=agree, diff=diff))
            print(rows[-1], flush=True)
    lines = [machine_line(device, packages=("warp", "nvdiffrast")), "",
             f"| mesh | triangles | views | image | ours fwd+bwd (ms) | nvdiffrast fwd+bwd (ms) | ratio | coverage agreement | mean abs colour diff |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['tris']:,} | {r['views']} | {res}² | {r['ours']:.2f} | {r['nvdr']:.2f} | "
                     f"{r['ours'] / r['nvdr']:.2f} | {100 * r['agree']:.2f}% | {r['diff']:.4f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.write:
        write_block("raster_nvdiffrast:intro", INTRO, a.perf_file, section=TITLE, first=True)
        write_block("raster_nvdiffrast:cuda", "### CUDA\n\n" + text.strip(), a.perf_file, section=TITLE)


if __name__ == "__main__":
    main()
