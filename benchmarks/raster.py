"""Benchmark of the Warp rasterizer: rasterize + interpolate + antialias, forward and backward.

One step = ``rast = rasterize(pos_clip, tri, (H, W))``, ``color = interpolate(vertex_rgb, rast, tri)``,
``out = antialias(color, rast, pos_clip, tri)``, ``loss = out.mean()``, ``loss.backward()`` (to
``pos_clip`` and ``vertex_rgb``). Scenes: (a) the Anny body (13,718 vertices, 27,420 triangles),
whole body in view, and (b) a noisy UV sphere of about 500k triangles; B views orbit the mesh.
Times are medians over ``--iters`` runs after ``--warmup`` runs, wall clock with the device
synchronised before and after each run (so host overhead is included).

    python benchmarks/raster.py --device cpu                      # print a Markdown table
    python benchmarks/raster.py --device cuda --write             # and write docs/PERFORMANCE.md

``--write`` replaces this device type's block of the "Rasterizer" section of docs/PERFORMANCE.md
(``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks
from havefun.render.rasterize import antialias, interpolate, rasterize

ANNY_VERTS, ANNY_FACES = 13718, 27420
TITLE = "Rasterizer"
INTRO = (
    "Rasterize + interpolate (3-channel vertex colour) + antialias, loss = mean of the antialiased colour, "
    "backward to pos_clip and the colours; median wall time per step with the device synchronised (host "
    "overhead included)."
)


# ------------------------------------------------------------------------------------------ meshes
def uv_sphere(n_lat: int, n_lon: int, noise: float = 0.0, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed UV sphere: ``verts [2 + (n_lat-1) n_lon, 3]``, ``faces [2 n_lon (n_lat-1), 3]`` int32."""
    g = torch.Generator().manual_seed(seed)
    theta = torch.arange(1, n_lat, dtype=torch.float64) * math.pi / n_lat
    phi = torch.arange(n_lon, dtype=torch.float64) * 2 * math.pi / n_lon
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    ring = torch.stack([t.sin() * p.cos(), t.cos(), t.sin() * p.sin()], -1).reshape(-1, 3)
    verts = torch.cat([torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64), ring, torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64)])
    if noise > 0:
        verts = verts * (1.0 + noise * torch.randn(verts.shape[0], 1, generator=g, dtype=torch.float64))
    n_ring = n_lat - 1
    idx = lambda r, c: 1 + r * n_lon + (c % n_lon)  # noqa: E731
    c = torch.arange(n_lon)
    faces = [torch.stack([torch.zeros_like(c), idx(0, c + 1), idx(0, c)], -1)]
    for r in range(n_ring - 1):
        a, b, cc, d = idx(r, c), idx(r, c + 1), idx(r + 1, c), idx(r + 1, c + 1)
        faces += [torch.stack([a, b, cc], -1), torch.stack([b, d, cc], -1)]
    last = verts.shape[0] - 1
    faces.append(torch.stack([torch.full_like(c, last), idx(n_ring - 1, c), idx(n_ring - 1, c + 1)], -1))
    return verts.float(), torch.cat(faces).int()


def anny_body(mesh_file: str | None = None) -> tuple[torch.Tensor, torch.Tensor, str]:
    """(verts [V, 3] metres, faces [F, 3] int32, source) of the Anny body in its default pose.

    ``mesh_file``: a ``torch.save``d ``{"verts", "faces"}`` (see ``--export-mesh``), for machines
    without Anny's model data."""
    if mesh_file:
        d = torch.load(mesh_file)
        return d["verts"].float(), d["faces"].int(), "anny, from file"
    try:
        from havefun.body import asset_path, load_model

        if asset_path("body").exists():
            model = load_model("body")
            with torch.no_grad():
                out = model(model.canonical_pose()[None])
            return out.vertices[0].float(), model.faces.int(), "havefun.body"
    except Exception as exc:  # pragma: no cover - depends on the lead's module state
        warnings.warn(f"havefun.body unavailable ({exc}); trying anny directly")
    try:
        os.environ.setdefault("ANNY_CACHE_DIR", "/tmp/anny_cache")
        import anny

        m = anny.Anny()
        with torch.no_grad():
            verts = m()["vertices"][0].float()
        # Anny is Z-up facing -Y; our frame is Y-up facing +Z: x' = Rx(-90 deg) x
        verts = torch.stack([verts[:, 0], verts[:, 2], -verts[:, 1]], -1)
        return verts, m.get_triangular_faces().int(), "anny"
    except Exception as exc:
        print(f"WARNING: Anny unavailable ({exc}); using a synthetic mesh of the same size", file=sys.stderr)
        v, f = uv_sphere(118, 117)  # 2 + 117*117 = 13,691 verts, 27,378 faces
        return v * torch.tensor([0.25, 0.9, 0.15]), f, "synthetic"


# ----------------------------------------------------------------------------------------- cameras
def orbit_clip(verts: torch.Tensor, n_views: int, width: int, height: int, fov_deg: float = 40.0) -> torch.Tensor:
    """Clip-space positions ``[B, V, 4]`` of ``verts`` seen by ``n_views`` cameras on a horizontal
    orbit around the mesh, framing it whole (OpenCV camera, docs/conventions.md projection)."""
    lo, hi = verts.amin(0), verts.amax(0)
    centre = 0.5 * (lo + hi)
    ext = hi - lo
    half_xz = 0.5 * float(max(ext[0], ext[2]))
    half = max(0.5 * float(ext[1]), half_xz)  # the orbit keeps y up: frame the height and the width
    dist = 1.1 * half / math.tan(math.radians(fov_deg) / 2) + half_xz
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    near, far = 0.1 * dist, 10.0 * dist
    P = torch.tensor(
        [
            [2 * f / width, 0, 0, 0],
            [0, 2 * f / height, 0, 0],
            [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, 1, 0],
        ]
    )
    out = []
    for k in range(n_views):
        az = 2 * math.pi * k / n_views
        eye = centre + dist * torch.tensor([math.sin(az), 0.0, math.cos(az)])
        fwd = (centre - eye) / (centre - eye).norm()
        right = torch.linalg.cross(fwd, torch.tensor([0.0, 1.0, 0.0]))
        right = right / right.norm()
        down = torch.linalg.cross(fwd, right)  # camera +y points down (OpenCV)
        R = torch.stack([right, down, fwd])
        w2c = torch.eye(4)
        w2c[:3, :3] = R
        w2c[:3, 3] = -R @ eye
        homo = torch.cat([verts, torch.ones_like(verts[:, :1])], -1)
        out.append(homo @ (P @ w2c).T)
    return torch.stack(out).contiguous()


# ------------------------------------------------------------------------------------------ timing
def time_case(verts, faces, res: int, batch: int, device: torch.device, warmup: int, iters: int) -> dict:
    pos0 = orbit_clip(verts, batch, res, res).to(device)
    tri = faces.to(device)
    g = torch.Generator().manual_seed(0)
    rgb0 = torch.rand(verts.shape[0], 3, generator=g).to(device)

    def step(backward: bool):
        pos = pos0.detach().requires_grad_(backward)
        rgb = rgb0.detach().requires_grad_(backward)
        rast = rasterize(pos, tri, (res, res))
        color = interpolate(rgb, rast, tri)
        out = antialias(color, rast, pos, tri)
        loss = out.mean()
        if backward:
            loss.backward()
        return rast

    with torch.no_grad():
        rast = step(False)
    coverage = float((rast[..., 3] > 0).float().mean())
    fwd, _ = median_ms(lambda: step(False), device, warmup, iters)
    fwd_bwd, fwd_bwd_min = median_ms(lambda: step(True), device, warmup, iters)
    return {"fwd_ms": fwd, "fwd_bwd_ms": fwd_bwd, "fwd_bwd_min_ms": fwd_bwd_min, "coverage": coverage}


# ------------------------------------------------------------------------------------------ report
def markdown(rows: list[dict], device: torch.device) -> str:
    """This device's block: the machine line and the table."""
    lines = [
        machine_line(device),
        "",
        "| mesh | triangles | resolution | views | coverage | forward (ms) | forward + backward (ms) | fwd + bwd, fastest (ms) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r['mesh']} | {r['faces']:,} | {r['res']}² | {r['batch']} | {100 * r['coverage']:.0f}% "
            f"| {r['fwd_ms']:.2f} | {r['fwd_bwd_ms']:.2f} | {r['fwd_bwd_min_ms']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--anny-res", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--big-res", type=int, nargs="+", default=[512])
    ap.add_argument("--big-tris", type=int, default=500_000, help="triangles of the big sphere (0: skip)")
    ap.add_argument("--warmup", type=int, default=None, help="default 3 (cpu) / 10 (cuda)")
    ap.add_argument("--iters", type=int, default=None, help="default 10 (cpu) / 50 (cuda)")
    ap.add_argument("--mesh-file", default=None, help="load the body mesh from this file (see --export-mesh)")
    ap.add_argument("--export-mesh", default=None, help="save the body mesh to this file and exit")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch intra-op threads on the CPU (default 1: Warp's CPU backend is single-threaded, "
                         "and a second torch thread stalls on a busy machine)")
    add_write_args(ap)
    args = ap.parse_args(argv)
    if args.export_mesh:
        v, f, _ = anny_body()
        torch.save({"verts": v, "faces": f}, args.export_mesh)
        print(f"saved {tuple(v.shape)} verts, {tuple(f.shape)} faces to {args.export_mesh}")
        return

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        sys.exit("raster.py: --device cuda but torch.cuda.is_available() is False")
    warmup = args.warmup if args.warmup is not None else (3 if device.type == "cpu" else 10)
    iters = args.iters if args.iters is not None else (10 if device.type == "cpu" else 50)

    if device.type == "cpu":
        torch.set_num_threads(args.torch_threads)
    cases = []
    verts, faces, source = anny_body(args.mesh_file)
    for res in args.anny_res:
        cases.append((f"Anny body ({source})", verts, faces, res))
    if args.big_tris > 0:
        n_lat = max(4, int(round(math.sqrt(args.big_tris / 4))))
        bv, bf = uv_sphere(n_lat, 2 * n_lat, noise=0.002)
        for res in args.big_res:
            cases.append(("noisy UV sphere", bv, bf, res))

    rows = []
    for name, v, f, res in cases:
        for batch in args.batches:
            r = time_case(v, f, res, batch, device, warmup, iters)
            rows.append({"mesh": name, "faces": f.shape[0], "res": res, "batch": batch, **r})
            print(
                f"{name:28s} F={f.shape[0]:>7,} {res:4d}² B={batch}: fwd {r['fwd_ms']:8.2f} ms, "
                f"fwd+bwd {r['fwd_bwd_ms']:8.2f} ms (coverage {100 * r['coverage']:.0f}%)",
                flush=True,
            )
    text = markdown(rows, device)
    print()
    print(text)
    if args.write:
        write_section_blocks("raster", TITLE, INTRO, device, text, args.perf_file)
        print(f"wrote {args.perf_file}")


if __name__ == "__main__":
    main()
