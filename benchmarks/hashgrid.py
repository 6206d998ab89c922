"""Benchmark the multi-resolution hash encoding (forward and backward) on CPU or CUDA.

Times :func:`havefun.texture.hash_encode` for N points (65,536 and 262,144: the pixels of a 256²
and a 512² render) at the texture field's configuration (16 levels from 16 to 2048, T = 2^19 rows
of 2 features per level). Points are uniform in the unit cube, the worst case for caches (the
pixels of a render are spatially coherent, and read the table more locally).

Each figure is the median over ``--repeats`` timed runs after ``--warmup`` untimed ones, with the
device synchronised around every run. "backward" (timed on its own, after an untimed forward)
is the table gradient only (what training needs: the zero-filled 64 MB gradient table
included); the last column also computes the gradient w.r.t. the points.

    python benchmarks/hashgrid.py --device cpu
    python benchmarks/hashgrid.py --device cuda --write     # updates docs/PERFORMANCE.md

``--write`` replaces this device type's block of the "Hash-grid" section of docs/PERFORMANCE.md
(``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse
import sys

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks
from havefun.texture import dense_levels, hash_encode, level_resolutions

TITLE = "Hash-grid encoding"
INTRO = (
    "`havefun.texture.hash_encode` (Warp kernels) at the texture field's configuration, for N = 65,536 and "
    "262,144 points (the pixels of a 256² and a 512² render). Points are uniform in the unit cube, the worst "
    "case for caches (a render's pixels are spatially coherent). Median of timed runs after warm-up, the "
    "device synchronised around each run. *backward (table)* is timed on its own (after an untimed forward): "
    "the table gradient only, what training needs, the zero-filled gradient table included; the last "
    "column also computes the gradient w.r.t. the points. Each column is its own median, so the columns "
    "need not add up exactly. Warp's CPU backend runs one thread."
)


def bench(
    n: int, device: torch.device, backend: str, n_levels: int, log2_t: int, n_feat: int, warmup: int, repeats: int,
    check_nan: bool = True,
):
    g = torch.Generator().manual_seed(0)
    res = level_resolutions(n_levels, 16, 2048)
    table = (torch.rand(n_levels, 2**log2_t, n_feat, generator=g) * 2e-4 - 1e-4).to(device).requires_grad_(True)
    x = torch.rand(n, 3, generator=g).to(device)
    x_req = x.clone().requires_grad_(True)
    cot = torch.randn(n, n_levels * n_feat, generator=g).to(device)

    def fwd():
        with torch.no_grad():
            hash_encode(x, table, res, backend=backend, check_nan=check_nan)

    def fwd_bwd():
        out = hash_encode(x, table, res, backend=backend, check_nan=check_nan)
        torch.autograd.grad(out, (table,), cot)

    def fwd_bwd_x():
        out = hash_encode(x_req, table, res, backend=backend, check_nan=check_nan)
        torch.autograd.grad(out, (x_req, table), cot)

    def bwd(out):
        torch.autograd.grad(out, (table,), cot)

    def make_out():
        return hash_encode(x, table, res, backend=backend, check_nan=check_nan)

    t_fwd, _ = median_ms(fwd, device, warmup, repeats)
    t_bwd, _ = median_ms(bwd, device, warmup, repeats, setup=make_out)
    t_fb, _ = median_ms(fwd_bwd, device, warmup, repeats)
    t_fbx, _ = median_ms(fwd_bwd_x, device, warmup, repeats)
    return dict(n=n, backend=backend, fwd=t_fwd, bwd=t_bwd, fwd_bwd=t_fb, fwd_bwd_x=t_fbx)


def markdown(rows, device, n_levels, log2_t, n_feat, check_nan: bool = True) -> str:
    res = level_resolutions(n_levels, 16, 2048)
    n_dense = sum(dense_levels(res, 2**log2_t))
    lines = [
        machine_line(device, load=True),
        f"{n_levels} levels (16 to 2048, {n_dense} dense), T = 2^{log2_t}, F = {n_feat}, "
        "points uniform in the unit cube, "
        f"NaN check {'on' if check_nan else 'off'}; median ms.",
        "",
        "| N | backend | forward | backward (table) | forward + backward | forward + backward (+ x grad) |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']:,} | {r['backend']} | {r['fwd']:.2f} | {r['bwd']:.2f} | {r['fwd_bwd']:.2f} "
            f"| {r['fwd_bwd_x']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--n", type=int, nargs="+", default=[65536, 262144])
    p.add_argument("--backend", nargs="+", default=["warp"], choices=["warp", "torch"])
    p.add_argument("--levels", type=int, default=16)
    p.add_argument("--log2-t", type=int, default=19)
    p.add_argument("--features", type=int, default=2)
    p.add_argument("--warmup", type=int, default=None, help="untimed runs (default 2 on CPU, 10 on CUDA)")
    p.add_argument("--repeats", type=int, default=None, help="timed runs (default 7 on CPU, 50 on CUDA)")
    p.add_argument("--no-check-nan", action="store_true", help="pass check_nan=False (no device sync on CUDA)")
    add_write_args(p)
    a = p.parse_args(argv)
    if a.device == "cuda" and not torch.cuda.is_available():
        p.error("--device cuda: no CUDA device available")
    device = torch.device(a.device)
    warmup = a.warmup if a.warmup is not None else (2 if device.type == "cpu" else 10)
    repeats = a.repeats if a.repeats is not None else (7 if device.type == "cpu" else 50)

    rows = []
    for backend in a.backend:
        for n in a.n:
            rows.append(
                bench(n, device, backend, a.levels, a.log2_t, a.features, warmup, repeats, not a.no_check_nan)
            )
            print(f"  {backend} N={n}: {rows[-1]}", file=sys.stderr)
    text = markdown(rows, device, a.levels, a.log2_t, a.features, not a.no_check_nan)
    print(text)
    if a.write:
        write_section_blocks("hashgrid", TITLE, INTRO, device, text, a.perf_file)
        print(f"wrote {a.perf_file}", file=sys.stderr)


if __name__ == "__main__":
    main()
