"""Refinement of the estimated body/hand shape on the photos' silhouettes, before the avatar is built.

The subject's shape parameters come from an estimator (a fitter on real photos; the benchmark's
simulated one) and are a little off: on FS-Anny-Hand a shape error of ~0.02 per parameter makes the
template's outline miss the photos' by a share of a pixel all round (its rendered area ~1.5 % below
the truth's on ``hand_val_000``). Everything the avatar is built from follows that shape: the
template, the DMTet's initial SDF and its prior, the skinning. Field practice (SelfRecon, Vid2Avatar,
the fitters of ICON and ECON) refines the parametric model's shape together with the poses against
the images before or while it fits the surface; here a short stage of its own does so, on the
template alone (a few thousand triangles, cheap), with the photos' pose corrections
(:class:`havefun.pose_refine.PoseRefinement`) optimised jointly, so that the shape does not absorb
a view's pose error. The shape is a handful of numbers seen from every photo: it averages one
photo's mask noise out, but not an error all the masks share. Off by default (``optim.shape_steps=0``):
the benchmark's estimated masks are eroded at thin parts (docs/DATA.md), the refined hand's fingers
follow them, and on the val hands masked PSNR falls (docs/RESULTS.md, round 5).

The objective: the mask term of the reconstruction (mean squared difference of the antialiased
coverage and the photo's mask), plus ``shape_reg`` × the mean squared shape change and ``pose_reg``
× the pose corrections' penalty. Adam at ``lr`` (shape units per step); the result is clamped to the
model's shape range.
"""

from __future__ import annotations

import torch

from havefun.losses import mask_loss
from havefun.render import render_mesh

__all__ = ["refine_shape"]


def refine_shape(model, shape: torch.Tensor, tgt: dict, *, steps: int, lr: float, shape_reg: float = 0.0,
                 pose_refine=None, lr_pose: float = 0.0, pose_reg: float = 0.0) -> tuple[torch.Tensor, dict]:
    """``(shape [S], info)``: ``shape`` refined on the masks of the training views ``tgt`` (``pose``
    ``[V, J, 3]``, ``transl`` ``[V, 3]``, ``expression``, ``cameras``, ``mask`` ``[V, H, W, 1]``).
    ``pose_refine`` (optional) is optimised in place at ``lr_pose``. ``info``: the shape change and
    the mask term before and after. ``steps = 0`` returns ``shape`` unchanged."""
    if steps < 0 or lr <= 0:
        raise ValueError(f"refine_shape(): steps must be >= 0 and lr > 0, got {steps!r}, {lr!r}")
    shape = shape.detach()
    if steps == 0:
        return shape, {}
    delta = torch.zeros_like(shape, requires_grad=True)
    groups = [{"params": [delta], "lr": float(lr)}]
    if pose_refine is not None and lr_pose > 0:
        groups.append({"params": list(pose_refine.parameters()), "lr": float(lr_pose)})
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99))
    lo, hi = model.shape_range
    faces = model.faces.to(device=shape.device, dtype=torch.int32).contiguous()
    expr = tgt["expression"] if model.num_expr else None
    target = tgt["mask"]
    first = last = None
    for step in range(steps + 1):
        pose, transl = tgt["pose"], tgt["transl"]
        if pose_refine is not None:
            pose, transl = pose_refine(pose, transl)
        s = (shape + delta).clamp(lo, hi)
        verts = model(pose, shape=s[None].expand(pose.shape[0], -1), expression=expr, transl=transl).vertices
        out = render_mesh(verts, faces, tgt["cameras"])
        mask = mask_loss(out.mask, target)  # the reconstruction's mask term (Eq. 10), unweighted
        last = float(mask.detach())
        first = last if first is None else first
        if step == steps:
            break
        loss = mask + shape_reg * delta.square().mean()
        if pose_refine is not None and pose_reg > 0:
            loss = loss + pose_reg * pose_refine.penalty()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    new = (shape + delta.detach()).clamp(lo, hi)
    return new, {"steps": int(steps), "mask_before": first, "mask_after": last,
                 "change": [float(x) for x in (new - shape)], "change_rms": float((new - shape).square().mean().sqrt())}
