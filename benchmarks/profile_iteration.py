"""Where the time of one reconstruction iteration goes (a script, not a test).

    python benchmarks/profile_iteration.py --subject DIR [--kind body] [--iterations 20] [--torch-profile]

Sets up the reconstruction exactly as ``havefun.reconstruct`` does (same config composition, same
preset), then runs its iteration (the same calls in the same order) with every stage wrapped in a
timer. Each timer accumulates the *exclusive* CPU time of its stage on this thread
(``time.thread_time``: what the stage costs, independent of other processes loading the machine;
nested stages are subtracted from their parent) and its wall time. Backward passes of the Warp ops
are timed through their autograd functions; the rest of ``total.backward()`` is torch's own
backward ("backward: torch ops"). ``--torch-profile`` also prints torch.profiler's op table.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

from _common import ROOT, cpu_name

_STACK: list = []
CPU = defaultdict(float)
WALL = defaultdict(float)
CALLS = defaultdict(int)


@contextlib.contextmanager
def section(name: str):
    """Exclusive thread-CPU and wall time of a stage (children subtracted from their parent)."""
    c0, w0 = time.thread_time(), time.perf_counter()
    _STACK.append([name, 0.0, 0.0])
    try:
        yield
    finally:
        _, cc, cw = _STACK.pop()
        dc, dw = time.thread_time() - c0, time.perf_counter() - w0
        CPU[name] += dc - cc
        WALL[name] += dw - cw
        CALLS[name] += 1
        if _STACK:
            _STACK[-1][1] += dc
            _STACK[-1][2] += dw


def wrap(owner, attr: str, name: str, static: bool = False, also=()):
    """Time ``owner.attr`` as stage ``name``; ``also``: modules that imported the same function by
    name (``from x import f``), whose binding is replaced too."""
    fn = owner.__dict__[attr] if static else getattr(owner, attr)
    fn = fn.__func__ if isinstance(fn, staticmethod) else fn

    @functools.wraps(fn)
    def timed(*a, **k):
        with section(name):
            return fn(*a, **k)

    setattr(owner, attr, staticmethod(timed) if static else timed)
    for mod in also:
        if getattr(mod, attr, None) is fn:
            setattr(mod, attr, timed)


def instrument() -> None:
    import havefun.avatar as A
    import havefun.geometry.dmtet as D
    import havefun.geometry.skinning as S
    import havefun.losses as L
    import havefun.reconstruct as R
    import havefun.render.mesh_renderer as MR
    import importlib

    RZ = importlib.import_module("havefun.render.rasterize")  # the package re-exports a function of that name
    TF = importlib.import_module("havefun.texture.field")
    HG = importlib.import_module("havefun.texture.hashgrid")
    from havefun.geometry import regularizers as REG
    import havefun.geometry as G

    wrap(D._dmtet_wp, "extract_topology", "extract: marching-tets topology")
    wrap(D._dmtet_wp._EdgeInterpFn, "forward", "extract: edge interpolation", static=True)
    wrap(D._dmtet_wp._EdgeInterpFn, "backward", "backward: edge interpolation", static=True)
    wrap(D.DMTet, "deformed_verts", "extract: deformed grid (tanh)")
    wrap(A, "transfer_skinning", "extract: skinning transfer")
    wrap(A.Avatar, "pose_vertices", "pose (rest)")
    wrap(A.Avatar, "_posed_mesh", "pose (rest)")
    wrap(A, "canonical_to_pose", "pose: bone transforms")
    wrap(A, "lbs", "pose: LBS")
    wrap(MR, "rasterize", "render: rasterize (+ checks)")
    wrap(MR, "interpolate", "render: interpolate (+ checks)")
    wrap(MR, "antialias", "render: antialias (+ checks)")
    wrap(MR, "vertex_normals", "render: vertex normals", also=(importlib.import_module("havefun.render"),))
    wrap(MR.Cameras, "project", "render: project")
    wrap(MR.Cameras, "world_to_camera", "render: project")
    wrap(TF.TextureField, "forward", "texture: MLP + normalise")
    wrap(HG, "hash_encode", "texture: hash encode fwd", also=(TF,))
    wrap(HG._HashEncodeFn, "backward", "backward: hash encode", static=True)
    wrap(RZ._RasterizeFn, "backward", "backward: rasterize", static=True)
    wrap(RZ._InterpolateFn, "backward", "backward: interpolate", static=True)
    wrap(RZ._AntialiasFn, "backward", "backward: antialias", static=True)
    wrap(L, "ssim_per_image", "loss: SSIM")
    wrap(L, "mse", "loss: mse/mask/normal/depth")
    wrap(L, "mask_loss", "loss: mse/mask/normal/depth")
    wrap(L, "normal_loss", "loss: mse/mask/normal/depth")
    wrap(L, "depth_loss", "loss: mse/mask/normal/depth")
    wrap(REG, "laplacian_normal_loss", "loss: Laplacian", also=(G,))
    wrap(REG, "sdf_reg_loss", "loss: sdf_reg", also=(G,))


def build(subject: str, kind: str, shots: int, overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from havefun.config import register_configs

    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose("reconstruct", overrides=[f"subject={kind}", f"data.subject_dir={subject}", "out_dir=/tmp/unused",
                                                f"data.shots={shots}", "progress=false", *overrides])
    return OmegaConf.to_object(cfg)


def setup(cfg):
    """Everything ``havefun.reconstruct.reconstruct`` builds before its loop (the same calls)."""
    import havefun.reconstruct as R
    from havefun.avatar import Avatar
    from havefun.data.loader import load_subject
    from havefun.losses import Perceptual

    device = R.resolve_device(cfg.device)
    if device.type == "cpu" and cfg.threads is not None:
        torch.set_num_threads(int(cfg.threads))
    subject = load_subject(cfg.data.subject_dir, shots=cfg.data.shots, splits=("train",))
    batch = subject.batch("train", n=cfg.data.shots, device=device)
    full = dict(batch)
    tgt = R.prepare_views(batch, cfg.data.resolution)
    model = R.load_parametric_model(cfg, device)
    model.check_inputs = False
    shape = torch.as_tensor(subject.meta.shape, dtype=torch.float32, device=device)
    crops = R.crop_views(model, tgt, shape[None], cfg.loss.crop_resolution, full) if cfg.kind == "body" and cfg.loss.crops else None
    torch.manual_seed(cfg.optim.seed)
    avatar = Avatar(model, shape, R._avatar_config(cfg)).to(device)
    perceptual = Perceptual.from_config(cfg.loss)
    groups = [{"params": [avatar.texture.table], "lr": cfg.optim.lr},
              {"params": list(avatar.texture.mlp.parameters()), "lr": cfg.optim.lr_mlp}]
    if avatar.geometry_parameters():
        groups.append({"params": avatar.geometry_parameters(), "lr": cfg.optim.lr_geometry})
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-15, fused=device.type in ("cpu", "cuda"))  # as havefun.reconstruct
    return dict(avatar=avatar, tgt=tgt, crops=crops, perceptual=perceptual, opt=opt)


def iteration(cfg, s, step: int, iters: int) -> None:
    """The body of havefun.reconstruct's loop (no guidance, no logging), stage by stage."""
    import havefun.reconstruct as R
    from havefun.geometry import laplacian_normal_loss, sdf_reg_loss

    avatar, tgt, crops, perceptual, opt = s["avatar"], s["tgt"], s["crops"], s["perceptual"], s["opt"]
    with section("iteration (rest: Python, glue)"):
        with section("extract (rest)"):
            mesh = avatar.extract(where=f"iteration {step}")
        terms = {}
        with section("render: views (rest)"):
            out = avatar.render(tgt["cameras"], tgt["pose"], tgt["expression"], tgt["transl"], mesh=mesh)
        with section("loss: views (rest)"):
            terms.update(R._view_losses(out, tgt, cfg, perceptual))
        if crops is not None:
            with section("render: crops (rest)"):
                oc = avatar.render(crops["cameras"], crops["pose"], crops["expression"], crops["transl"], mesh=mesh)
            with section("loss: crops (rest)"):
                for k, v in R._view_losses(oc, crops, cfg, perceptual).items():
                    terms["crop_" + k] = cfg.loss.crop_weight * v
        if cfg.loss.lap > 0:
            terms["lap"] = cfg.loss.lap * laplacian_normal_loss(mesh.verts, mesh.faces)
        if cfg.loss.sdf_reg > 0:
            w = cfg.loss.sdf_reg * max(0.0, 1.0 - step / iters)
            terms["sdf_reg"] = w * sdf_reg_loss(avatar.dmtet.sdf, avatar.dmtet.edges)
        with section("loss: sum + isfinite"):
            total = sum(terms.values())
            torch.isfinite(total).item()
        with section("backward: torch ops (rest)"):
            opt.zero_grad(set_to_none=True)
            total.backward()
        with section("optimizer step (Adam)"):
            opt.step()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--subject", required=True)
    p.add_argument("--kind", default="body", choices=["body", "hand"])
    p.add_argument("--shots", type=int, default=4)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--torch-profile", action="store_true")
    p.add_argument("overrides", nargs="*", help="Hydra overrides of the reconstruct config")
    a = p.parse_args(argv)
    cfg = build(a.subject, a.kind, a.shots, a.overrides)
    s = setup(cfg)
    instrument()
    iters = a.warmup + a.iterations
    for step in range(a.warmup):
        iteration(cfg, s, step, iters)
    CPU.clear(), WALL.clear(), CALLS.clear()
    per_cpu, per_wall = [], []
    for step in range(a.warmup, iters):
        c0, w0 = time.thread_time(), time.perf_counter()
        iteration(cfg, s, step, iters)
        per_cpu.append(time.thread_time() - c0)
        per_wall.append(time.perf_counter() - w0)
    n = a.iterations
    tot = sum(CPU.values())
    print(f"# {cpu_name()}, torch {torch.__version__}, threads {torch.get_num_threads()}; {a.kind}, {a.shots} shots, {n} iterations")
    print(f"# per iteration: thread CPU median {1e3 * statistics.median(per_cpu):.1f} ms (min {1e3 * min(per_cpu):.1f}); "
          f"wall median {1e3 * statistics.median(per_wall):.1f} ms (min {1e3 * min(per_wall):.1f})")
    print(f"{'stage':45s} {'CPU ms/it':>10s} {'share':>6s} {'wall ms/it':>11s} {'calls/it':>9s}")
    for k in sorted(CPU, key=lambda k: -CPU[k]):
        print(f"{k:45s} {1e3 * CPU[k] / n:10.2f} {100 * CPU[k] / tot:5.1f}% {1e3 * WALL[k] / n:11.2f} {CALLS[k] / n:9.1f}")
    if a.torch_profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for step in range(3):
                iteration(cfg, s, iters + step, iters + 3)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=40))
        print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=40))


if __name__ == "__main__":
    sys.exit(main())
