"""Cost of the perceptual term of Eq. 10 per training iteration: 1 - SSIM, LPIPS-AlexNet and LPIPS-VGG16
at the resolutions and image counts the config allows (``loss.perceptual_resolution``,
``loss.perceptual_images``), in **thread CPU time** (``time.thread_time``: with one torch thread all
of the work runs on the calling thread, so a loaded shared machine inflates it far less than wall
time). Variants are timed interleaved, round after round, in one process; the median per variant.

A variant is ``KIND[@RES][xN]``: ``lpips_vgg@64x1`` = LPIPS-VGG16 on the images area-downsampled to
64 px, one image per call; ``ssim`` = 1 - SSIM; no suffix = as rendered, every image.

* the term alone (default): forward, and backward to the rendered image, of the N training views at
  128² and, for the body, of their 3N head/hand crops at 64² (``loss.crop_resolution``), random images
  (the targets' features cached, as in a reconstruction);
* ``--subject DIR``: one whole training iteration of the default preset on a benchmark subject
  (extract, render views and crops, every loss of Eq. 10, backward, an Adam step), as in
  ``havefun.reconstruct``.

    OMP_NUM_THREADS=1 python benchmarks/perceptual.py [--rounds 5] [--variants ssim lpips_vgg@64x1]
    OMP_NUM_THREADS=1 python benchmarks/perceptual.py --subject results/benchmark/body_val_000 --kind body --shots 4
"""

from __future__ import annotations

import argparse
import re
import statistics
import time
from pathlib import Path

import torch

from _common import machine_line
from havefun.losses import Perceptual

CASES = [  # (label, views at 128², crops at 64²)
    ("hand, 4 shots", 4, 0),
    ("body, 4 shots", 4, 12),
    ("body, 8 shots", 8, 24),
]
DEFAULT_VARIANTS = ["ssim", "lpips_alex", "lpips_vgg", "lpips_vgg@64", "lpips_vgg@64x1"]


def parse_variant(v: str) -> Perceptual:
    m = re.fullmatch(r"(lpips_vgg|lpips_alex|ssim)(?:@(\d+))?(?:x(\d+))?", v)
    if m is None:
        raise SystemExit(f"bad variant {v!r}: KIND[@RES][xN], KIND one of {Perceptual.KINDS}")
    return Perceptual(m.group(1), resolution=int(m.group(2) or 0), images=int(m.group(3) or 0), fallback=False)


def term_iteration(p: Perceptual, views, crops, step: int) -> float:
    """``views``, ``crops``: (rendered, target) pairs; the target tensors are the same objects every
    call, as a reconstruction's, so their LPIPS features are computed once."""
    p.step = step
    t0 = time.thread_time()
    pred = views[0].clone().requires_grad_(True)
    loss = p(pred, views[1])
    if crops is not None:
        pc = crops[0].clone().requires_grad_(True)
        loss = loss + p(pc, crops[1])
    loss.backward()
    return (time.thread_time() - t0) * 1e3


def whole_iterations(args, variants: dict) -> None:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from havefun import objective as O
    from havefun import reconstruct as R
    from havefun.avatar import Avatar, AvatarConfig
    from havefun.config import register_configs
    from havefun.data import load_subject

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(Path(__file__).resolve().parents[1] / "configs")):
        cfg = OmegaConf.to_object(compose("reconstruct", overrides=[
            f"data.subject_dir={args.subject}", "out_dir=unused", f"subject={args.kind}", "preset=default", f"data.shots={args.shots}"]))
    s = load_subject(args.subject, shots=args.shots, splits=("train",))
    batch = s.batch("train", n=args.shots)
    full = dict(batch)
    tgt = O.prepare_views(batch, cfg.data.resolution)
    model = R.load_parametric_model(cfg, torch.device("cpu"))
    model.check_inputs = False
    shape = torch.as_tensor(s.meta.shape, dtype=torch.float32)
    crops = O.crop_views(model, tgt, shape[None], cfg.loss.crop_resolution, full) if args.kind == "body" and cfg.loss.crops else None
    torch.manual_seed(0)
    avatar = Avatar(model, shape, AvatarConfig.of(cfg.model, cfg.method))
    opt = torch.optim.Adam(avatar.parameters(), lr=1e-3)

    def iteration(p: Perceptual, step: int) -> float:
        p.step = step
        t0 = time.thread_time()
        mesh = avatar.extract()
        out = avatar.render(tgt["cameras"], tgt["pose"], tgt["expression"], tgt["transl"], mesh=mesh)
        terms = O.view_losses(out, tgt, cfg.loss, p)
        if crops is not None:
            oc = avatar.render(crops["cameras"], crops["pose"], crops["expression"], crops["transl"], mesh=mesh)
            terms.update({"crop_" + k: v for k, v in O.view_losses(oc, crops, cfg.loss, p).items()})
        opt.zero_grad()
        sum(terms.values()).backward()
        opt.step()
        return (time.thread_time() - t0) * 1e3

    times = {k: [] for k in variants}
    for p in variants.values():
        iteration(p, 0)  # warm-up (and the targets' features)
    for r in range(args.rounds):
        for k, p in variants.items():
            times[k].append(iteration(p, r + 1))
    med = {k: statistics.median(v) for k, v in times.items()}
    base = med[next(iter(variants))]
    label = f"{args.kind}, {args.shots} shots ({len(tgt['cameras'])} × {cfg.data.resolution}²" + (
        f" + {len(crops['cameras'])} crops × {cfg.loss.crop_resolution}²)" if crops else ")")
    print(f"| whole iteration | {' | '.join(variants)} |")
    print("|---|" + "---:|" * len(variants))
    print(f"| {label} | " + " | ".join(f"{med[k]:.0f} ms ({med[k] / base:.2f}×)" for k in variants) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--crop-resolution", type=int, default=64)
    ap.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, help="KIND[@RES][xN]; the first is the reference")
    ap.add_argument("--cases", nargs="+", type=int, default=list(range(len(CASES))), help="indices into CASES")
    ap.add_argument("--subject", default=None, help="time whole training iterations on this benchmark subject")
    ap.add_argument("--kind", default="body", choices=["body", "hand"])
    ap.add_argument("--shots", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    variants = {v: parse_variant(v) for v in args.variants}
    if args.subject:
        whole_iterations(args, variants)
    else:
        g = torch.Generator().manual_seed(0)
        R, C = args.resolution, args.crop_resolution
        print(f"| perceptual term, forward + backward | {' | '.join(variants)} |")
        print("|---|" + "---:|" * len(variants))
        for label, n, nc in [CASES[i] for i in args.cases]:
            views = tuple(torch.rand(2, n, R, R, 3, generator=g).unbind(0))
            crops = tuple(torch.rand(2, nc, C, C, 3, generator=g).unbind(0)) if nc else None
            times = {k: [] for k in variants}
            for p in variants.values():  # warm-up (and the targets' features)
                term_iteration(p, views, crops, 0)
            for r in range(args.rounds):
                for k, p in variants.items():
                    times[k].append(term_iteration(p, views, crops, r + 1))
            med = {k: statistics.median(v) for k, v in times.items()}
            print(f"| {label} ({n}×{R}²" + (f" + {nc}×{C}²" if nc else "") + ") | "
                  + " | ".join(f"{med[k]:.0f} ms" for k in variants) + " |", flush=True)
    print(machine_line(torch.device("cpu"), packages=("torch",), load=True) + f"; torch threads {args.threads}; thread CPU time")


if __name__ == "__main__":
    main()
