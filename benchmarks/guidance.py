"""Benchmark of one SDS step (paper Eq. 12) with the project's prior and with a Zero123-XL-sized network.

One step = ``prior.sds(render, cond, delta_view)`` + ``loss.backward()`` into the render: for Zero123, the
VAE encoder forward + backward at 256², one UNet call of batch 2N (classifier-free guidance) and the
reparameterised loss; for the project's prior, one network call of batch 2N in image space. N = 1 and
N = 8 references (all in one batched call). Also timed: the prior's forward alone (batch 2N, no grad),
eager and replayed from a captured CUDA graph (``--cuda-graph``, CUDA only), which is what DESIGN.md's
reference figures (30 ms eager, 5.4 / 14.9 ms as a graph at batch 2 / 16) measure.

Networks: the own prior from ``--own-checkpoint`` or, by default, randomly initialised with the
architecture of ``--own-preset`` (cpu: 64², gpu: 128²); Zero123-XL = ``UNet2DConditionModel`` with
Stable Diffusion 1.x's configuration (block_out_channels 320/640/1280/1280, cross-attention 768, 8 input
channels), the SD VAE and a CLIP ViT-L/14 image encoder, randomly initialised (architecture only; timing).
CUDA runs fp16 (weights and autocast); CPU runs fp32, and the XL network only with ``--xl-on-cpu`` (1 iteration).

Times are medians over ``--iters`` runs after ``--warmup`` runs, wall clock with the device synchronised.

    python benchmarks/guidance.py --device cpu
    python benchmarks/guidance.py --device cuda --cuda-graph --write      # docs/PERFORMANCE.md

``--write`` replaces this device type's block of the "Guidance" section of docs/PERFORMANCE.md
(``--perf-file`` names another file).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from _common import add_write_args, machine_line, median_ms, write_section_blocks
from havefun.guidance import relative_view
from havefun.guidance.base import GraphedForward

TITLE = "Guidance: one SDS step"
INTRO = (
    "`prior.sds(render, cond, ΔR)` + backward into the render (Zero123: VAE encoder at 256² forward + backward, "
    "one UNet call of batch 2N with classifier-free guidance; own prior: one image-space call of batch 2N), and "
    "the prior's forward alone (batch 2N, no grad), eager and replayed as a CUDA graph. Zero123-XL: randomly "
    "initialised (architecture only; UNet2DConditionModel with SD 1.x's config and 8 input channels, the SD VAE, "
    "CLIP ViT-L/14); own prior: its checkpoint or random weights of a preset's architecture. Parameters: of the "
    "denoiser called per step. Median wall time, device synchronised."
)


# ------------------------------------------------------------------------------------------ priors
def own_prior(device: torch.device, checkpoint: str | None, preset_name: str, precision: str):
    from havefun.guidance.own_prior import OwnPrior, OwnPriorUNet
    from havefun.guidance.train_prior import preset

    if checkpoint:
        return OwnPrior.from_checkpoint(checkpoint, device=device, precision=precision), f"own prior ({Path(checkpoint).name})"
    torch.manual_seed(0)
    net = OwnPriorUNet(preset(preset_name).model)
    return OwnPrior(net, precision=precision).to(device), f"own prior ({preset_name} preset arch., random)"


def xl_prior(device: torch.device, precision: str):
    from havefun.guidance.zero123 import Zero123Prior, build_random_zero123

    parts = build_random_zero123("xl", seed=0)
    cc = torch.nn.Linear(parts["cc_projection"].projection.in_features, parts["cc_projection"].projection.out_features)
    cc.load_state_dict(parts["cc_projection"].projection.state_dict())
    prior = Zero123Prior(parts["unet"], parts["vae"], parts["image_encoder"], cc, parts["scheduler"].alphas_cumprod,
                         precision=precision)
    return prior.to_device(device), "Zero123-XL architecture (random)"


def time_prior(prior, name: str, n: int, device: torch.device, warmup: int, iters: int, graph: bool) -> dict:
    R = prior.resolution
    g = torch.Generator(device="cpu").manual_seed(0)
    ref = torch.rand(n, R, R, 3, generator=g).to(device)
    cond = prior.encode_reference(ref)
    dv = relative_view([90.0] * n, 0.0, 3.2, torch.linspace(60, 120, n), torch.linspace(-180, 180, n + 1)[:n], 3.3,
                       radius_mode=prior.radius_mode).to(device)
    render = torch.rand(n, R, R, 3, generator=g).to(device).requires_grad_(True)
    gen = torch.Generator(device="cpu").manual_seed(1)

    def sds_step():
        render.grad = None
        out = prior.sds(render, cond, dv, guidance_scale=3.0, generator=gen)
        out["loss"].backward()

    denoiser = prior.unet if hasattr(prior, "unet") else prior.net
    row = {"prior": name, "res": R, "n": n, "batch": 2 * n,
           "params": sum(p.numel() for p in denoiser.parameters()) / 1e6}
    row["sds_ms"], row["sds_min_ms"] = median_ms(sds_step, device, warmup, iters)
    # the prior's forward alone: batch 2N, no grad
    if hasattr(prior, "unet"):
        zc = prior.latent_size
        x_in = torch.randn(2 * n, prior.unet.config.in_channels, zc, zc, device=device)
        t_in = torch.randint(20, 980, (2 * n,), device=device)
        ctx = torch.randn(2 * n, 1, prior.unet.config.cross_attention_dim, device=device)
        args, fwd = (x_in, t_in, ctx), prior._unet_eps
    else:
        x_in = torch.randn(2 * n, 3, R, R, device=device)
        t_in = torch.randint(20, 980, (2 * n,), device=device)
        ref_in = torch.randn(2 * n, 3, R, R, device=device)
        args, fwd = (x_in, t_in, ref_in, torch.randn(2 * n, 4, device=device), torch.ones(2 * n, device=device)), prior._forward
    with torch.no_grad():
        row["fwd_ms"], _ = median_ms(lambda: fwd(*args), device, warmup, iters)
        if graph and device.type == "cuda":
            gf = GraphedForward(fwd)
            row["graph_ms"], _ = median_ms(lambda: gf(*args), device, max(warmup, 1), iters)
    return row


# ------------------------------------------------------------------------------------------ report
def markdown(rows: list[dict], device: torch.device, precision: str) -> str:
    """This device's block: precision, the machine line and the table."""
    lines = [
        f"Precision: {precision}."
        + (" The Zero123-XL rows on the CPU are a single run without warm-up (`--xl-on-cpu`)."
           if device.type == "cpu" and any("XL" in r["prior"] for r in rows) else ""),
        "",
        machine_line(device, packages=("diffusers",)),
        "",
        "| prior | parameters | image | references N | prior batch | SDS step fwd + bwd (ms) | fastest (ms) | prior forward (ms) | as CUDA graph (ms) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        graph = f"{r['graph_ms']:.2f}" if "graph_ms" in r else "–"
        lines.append(f"| {r['prior']} | {r['params']:.1f}M | {r['res']}² | {r['n']} | {r['batch']} | {r['sds_ms']:.2f} "
                     f"| {r['sds_min_ms']:.2f} | {r['fwd_ms']:.2f} | {graph} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--refs", type=int, nargs="+", default=[1, 8], help="numbers of references N")
    ap.add_argument("--iters", type=int, default=None, help="timed runs (default 20 on CUDA, 3 on CPU)")
    ap.add_argument("--warmup", type=int, default=None, help="untimed runs first (default 5 on CUDA, 1 on CPU)")
    ap.add_argument("--own-checkpoint", default=None, help="a trained own-prior checkpoint (default: random weights)")
    ap.add_argument("--own-preset", choices=["cpu", "gpu"], default=None, help="own-prior architecture (default: cpu on CPU, gpu on CUDA)")
    ap.add_argument("--no-own", action="store_true")
    ap.add_argument("--no-xl", action="store_true", help="skip the Zero123-XL-sized network")
    ap.add_argument("--xl-on-cpu", action="store_true", help="time the XL network on the CPU too (1 iteration)")
    ap.add_argument("--cuda-graph", action="store_true", help="also time the prior forward replayed as a CUDA graph")
    ap.add_argument("--precision", choices=["auto", "fp32", "fp16", "bf16"], default="auto",
                    help="auto: fp16 on CUDA, fp32 on CPU")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads on CPU")
    add_write_args(ap)
    a = ap.parse_args(argv)
    device = torch.device(a.device)
    if a.threads:
        torch.set_num_threads(a.threads)
    cuda = device.type == "cuda"
    iters = a.iters or (20 if cuda else 3)
    warmup = a.warmup if a.warmup is not None else (5 if cuda else 1)
    precision = a.precision if a.precision != "auto" else ("fp16" if cuda else "fp32")
    rows = []
    if not a.no_own:
        prior, name = own_prior(device, a.own_checkpoint, a.own_preset or ("gpu" if cuda else "cpu"), precision)
        for n in a.refs:
            rows.append(time_prior(prior, name, n, device, warmup, iters, a.cuda_graph))
            print(rows[-1], file=sys.stderr)
        del prior
    if not a.no_xl and (cuda or a.xl_on_cpu):
        prior, name = xl_prior(device, precision)
        it, wu = (iters, warmup) if cuda else (1, 0)
        for n in a.refs:
            rows.append(time_prior(prior, name, n, device, wu, it, a.cuda_graph))
            print(rows[-1], file=sys.stderr)
        del prior
    text = markdown(rows, device, precision)
    print(text)
    if a.write:
        write_section_blocks("guidance", TITLE, INTRO, device, text, a.perf_file)
        print(f"wrote {a.perf_file}")


if __name__ == "__main__":
    main()
