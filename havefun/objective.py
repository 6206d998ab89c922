"""The few-shot reconstruction objective (paper Sec. 3.3, Eq. 10–11): targets, per-view losses, regularisers.

Per training image the avatar is rendered in that image's (refined) pose and camera and compared
with the image (:func:`view_losses`): texture (MSE + perceptual), mask (MSE), normal (1 − cos) and
depth (1 − Pearson). For the body, 256² renders of the head and hand regions (:func:`crop_views`)
get the same losses, weighted by ``loss.crop_weight``. The regularisers: the Laplacian normal loss
(``lap``), the SDF regulariser (``sdf_reg``, decaying linearly to 0 over the run), the SDF residual
prior (``sdf_residual``, weighted by :func:`sdf_prior_weights` where no view sees the template),
texture smoothness (``tex_smooth``, :func:`texture_smoothness`), colour carried from the observed
surface where no photo looks (``tex_carry``, :func:`texture_carry`) and the pose refinement's penalty
(``pose_reg``). :class:`Objective` returns these weighted terms for one step, as the loop of
:func:`havefun.reconstruct.reconstruct` sums and logs them (``losses.csv``'s columns, in this
order); the SDS term of Eq. 12 is added there (:mod:`havefun.guidance.driver`).
"""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F

from havefun import losses as L
from havefun.config import LossConfig
from havefun.geometry import closest_faces, laplacian_normal_loss, sdf_reg_loss
from havefun.io.errors import ReconstructionError
from havefun.render import Cameras, rasterize

__all__ = ["Objective", "prepare_views", "crop_views", "view_losses", "texture_smoothness", "texture_carry", "template_face_views",
           "carry_targets", "sdf_prior_weights"]


def _resize(img: torch.Tensor, size: int, mode: str) -> torch.Tensor:
    """[N,H,W,C] -> [N,size,size,C]."""
    x = img.permute(0, 3, 1, 2)
    if mode == "area":
        x = F.interpolate(x, size=(size, size), mode="area")
    else:
        x = F.interpolate(x, size=(size, size), mode="nearest")
    return x.permute(0, 2, 3, 1).contiguous()


def prepare_views(batch: dict, resolution: Optional[int]) -> dict:
    """The training targets at the training resolution (images resized, cameras rescaled)."""
    cams = batch["cameras"]
    out = dict(batch)
    if resolution is not None and (cams.width, cams.height) != (resolution, resolution):
        if cams.width != cams.height:
            raise ReconstructionError(f"data.resolution={resolution} needs square images, got {cams.width}x{cams.height}")
        for key, mode in (("rgb", "area"), ("mask", "area"), ("normal", "nearest"), ("depth", "nearest")):
            if out.get(key) is not None:
                out[key] = _resize(out[key], resolution, mode)
        out["cameras"] = cams.resize(resolution, resolution)
    return out


def _region_vertices(model, names_prefixes: tuple[str, ...], side: str | None = None) -> torch.Tensor:
    """Template vertex indices dominated (weight > 0.5) by the bones whose reference (Anny) names
    have these prefixes (``model.reference_names()``: SMPL-X's ``left_wrist`` is ``wrist.L``)."""
    names = model.reference_names() if hasattr(model, "reference_names") else list(model.joint_names)
    cols = [b for b, n in enumerate(names) if n.startswith(names_prefixes) and (side is None or n.endswith("." + side))]
    if not cols:
        return torch.zeros(0, dtype=torch.long)
    w = model.skin_weights[:, cols].sum(1)
    return torch.nonzero(w > 0.5).flatten()


def crop_views(model, batch: dict, shape: torch.Tensor, resolution: int, full: dict) -> Optional[dict]:
    """Head and hand crops (paper: 256² renders of the hand/head regions) of the body images.

    The boxes come from the projected posed template vertices of each region (bounding box, 1.25×,
    squared); the targets are resampled from the full-resolution images ``full`` (bilinear for RGB
    and masks, nearest for normal and depth). Returns a batch-like dict of 3N crop views, or None
    for the hand model.
    """
    if model.kind != "body":
        return None
    regions = [_region_vertices(model, ("head", "jaw")), _region_vertices(model, ("wrist", "finger", "metacarpal"), "L"),
               _region_vertices(model, ("wrist", "finger", "metacarpal"), "R")]
    if any(len(r) == 0 for r in regions):
        return None
    cams_full = full["cameras"]
    with torch.no_grad():
        posed = model(batch["pose"], shape=shape, expression=batch["expression"] if model.num_expr else None, transl=batch["transl"]).vertices
        uv = cams_full.project_pixels(posed)  # [N, V, 2] at full resolution
    n = posed.shape[0]
    views, idx = [], []
    keys = {k: [] for k in ("rgb", "mask", "normal", "depth")}
    H, W = cams_full.height, cams_full.width
    for i in range(n):
        for r in regions:
            p = uv[i, r.to(uv.device)]
            lo, hi = p.min(0).values, p.max(0).values
            c = (lo + hi) / 2
            half = float((hi - lo).max()) * 0.625 + 2.0
            x0, y0 = float(c[0]) - half, float(c[1]) - half
            views.append(cams_full[i].crop(x0, y0, 2 * half, 2 * half, resolution, resolution))
            idx.append(i)
            # sampling grid in normalised coords of the full image (align_corners=False)
            t = (torch.arange(resolution, device=uv.device, dtype=torch.float32) + 0.5) / resolution
            xs = (x0 + t * 2 * half) / W * 2 - 1
            ys = (y0 + t * 2 * half) / H * 2 - 1
            grid = torch.stack(torch.meshgrid(ys, xs, indexing="ij")[::-1], -1)[None]
            for k in keys:
                src = full.get(k)
                if src is None:
                    continue
                mode = "bilinear" if k in ("rgb", "mask") else "nearest"
                pad = "border" if k == "rgb" else "zeros"
                img = F.grid_sample(src[i:i + 1].permute(0, 3, 1, 2), grid, mode=mode, padding_mode=pad, align_corners=False)
                if k == "rgb":  # outside the photo: white background
                    inside = ((grid.abs() <= 1).all(-1)).float()[:, None]
                    img = img * inside + (1 - inside)
                keys[k].append(img.permute(0, 2, 3, 1)[0])
    out = {k: (torch.stack(v) if v else None) for k, v in keys.items()}
    out["cameras"] = Cameras.cat(views)
    idx = torch.tensor(idx, device=batch["pose"].device)
    for k in ("pose", "expression", "transl"):
        out[k] = batch[k][idx]
    out["view_index"] = idx  # the training view each crop is cut from
    out["has_normal"] = batch["has_normal"][idx] if batch.get("has_normal") is not None else None
    out["has_depth"] = batch["has_depth"][idx] if batch.get("has_depth") is not None else None
    return out


def view_losses(out, tgt: dict, lw: LossConfig, perceptual) -> dict[str, torch.Tensor]:
    """The weighted per-view terms of Eq. 10 for the renders ``out`` (a :class:`havefun.render.RenderOutput`
    or anything with ``rgb``, ``mask``, ``normal``, ``depth`` ``[N,H,W,C]``) against the targets ``tgt``
    (``rgb``, ``mask``, optional ``normal`` / ``depth`` with ``has_normal`` / ``has_depth`` per view).

    Keys, in this order, those whose weight in ``lw`` is > 0: ``rgb`` (``lw.rgb`` · MSE),
    ``perceptual`` (``lw.perceptual`` · ``perceptual(rgb, target)``), ``mask`` (MSE, without the
    outline band with ``lw.mask_band``), ``normal`` and ``depth`` (where both masks cover the pixel
    and the view has that map). The colour terms see the render only where ``lw.rgb_region`` and
    ``lw.rgb_band`` allow (elsewhere the target's colour is pasted in: no gradient)."""
    terms = {}
    rgb = out.rgb
    if lw.rgb_region == "subject" or lw.rgb_band > 0:  # colours compared on the subject only (LossConfig.rgb_region)
        inside = (tgt["mask"] > 0.5).to(rgb.dtype) if lw.rgb_region == "subject" else torch.ones_like(tgt["mask"])
        if lw.rgb_band > 0:  # ... and not on the estimated outline, where the photo's colour is the background's
            inside = inside * L.mask_boundary_weight(tgt["mask"], lw.rgb_band)
        rgb = inside * rgb + (1.0 - inside) * tgt["rgb"]
    if lw.rgb > 0:
        terms["rgb"] = lw.rgb * L.mse(rgb, tgt["rgb"])
    if lw.perceptual > 0:
        terms["perceptual"] = lw.perceptual * perceptual(rgb, tgt["rgb"])
    if lw.mask > 0:
        weight = L.mask_boundary_weight(tgt["mask"], lw.mask_band) if lw.mask_band > 0 else None
        terms["mask"] = lw.mask * L.mask_loss(out.mask, tgt["mask"], weight)
    if lw.normal > 0 and tgt.get("normal") is not None:
        valid = (tgt["mask"] > 0.5).float() * (out.mask.detach() > 0.5).float()
        if tgt.get("has_normal") is not None:
            valid = valid * tgt["has_normal"].float().reshape(-1, 1, 1, 1)
        terms["normal"] = lw.normal * L.normal_loss(out.normal, tgt["normal"], valid)
    if lw.depth > 0 and tgt.get("depth") is not None:
        valid = (tgt["mask"] > 0.5).float() * (out.mask.detach() > 0.5).float() * (tgt["depth"] > 0).float()
        if tgt.get("has_depth") is not None:
            valid = valid * tgt["has_depth"].float().reshape(-1, 1, 1, 1)
        terms["depth"] = lw.depth * L.depth_loss(out.depth, tgt["depth"], valid)
    return terms


def _surface_samples(mesh, n: int, gen: torch.Generator) -> torch.Tensor:
    """``n`` area-uniform random points ``[n, 3]`` of ``mesh``'s canonical surface (detached)."""
    v, f = mesh.verts.detach(), mesh.faces.long()
    tri = v[f]
    area = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=-1)
    face = torch.multinomial(area.cpu() + 1e-20, n, replacement=True, generator=gen).to(v.device)
    uv = torch.rand(n, 2, generator=gen).to(v.device)
    flip = uv.sum(1, keepdim=True) > 1
    uv = torch.where(flip, 1 - uv, uv)
    t = tri[face]
    return t[:, 0] + uv[:, :1] * (t[:, 1] - t[:, 0]) + uv[:, 1:] * (t[:, 2] - t[:, 0])


def texture_smoothness(avatar, mesh, lw: LossConfig, gen: torch.Generator) -> torch.Tensor:
    """Mean ``|C(p) - C(p + δ)|`` over ``lw.tex_smooth_points`` area-uniform random points ``p`` of the
    canonical surface, ``δ ~ N(0, σ²)`` with ``σ = lw.tex_smooth_radius`` grid cells (the template's box
    / 48 for ``method=template``). Gradients reach the texture field only (points detached)."""
    with torch.no_grad():
        n = int(lw.tex_smooth_points)
        p = _surface_samples(mesh, n, gen)
        v = mesh.verts.detach()
        cell = avatar.dmtet.cell_size if avatar.dmtet is not None else float((v.max(0).values - v.min(0).values).max()) / 48
        q = p + torch.randn(n, 3, generator=gen).to(v.device) * (lw.tex_smooth_radius * cell)
    return (avatar.texture(p) - avatar.texture(q)).abs().mean()


def _posed_template_raster(model, tgt: dict, shape: torch.Tensor, cams: Cameras):
    """``(posed [B, V, 3], faces int32 [F, 3], rast [B, H, W, 4])``: the template in the training views'
    (estimated) poses, rasterised in ``cams`` (face id + 1 in ``rast[..., 3]``, 0 = background)."""
    posed = model(tgt["pose"], shape=shape, expression=tgt["expression"] if model.num_expr else None, transl=tgt["transl"]).vertices
    faces = model.faces.to(device=posed.device, dtype=torch.int32).contiguous()
    return posed, faces, rasterize(cams.project(posed).contiguous(), faces, cams.resolution)


@torch.no_grad()
def template_face_views(model, tgt: dict, shape: torch.Tensor) -> torch.Tensor:
    """float ``[F]``: per template triangle, the largest cosine between its posed normal and the direction
    to the camera over the training views in which it is front-most at some pixel (the posed template
    rasterised in each view's camera, at 512² at least); 0 where no view sees it."""
    cams = tgt["cameras"]
    if cams.width == cams.height and cams.width < 512:  # at a low training resolution small triangles fall between pixels
        cams = cams.resize(512, 512)
    posed, faces, rast = _posed_template_raster(model, tgt, shape, cams)
    tri = posed[:, faces.long()]  # [B, F, 3, 3]
    normal = F.normalize(torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1), dim=-1)
    to_cam = F.normalize(cams.centers.to(posed)[:, None] - tri.mean(2), dim=-1)
    cos = (normal * to_cam).sum(-1).clamp(min=0.0)  # [B, F]
    best = torch.zeros(faces.shape[0], device=posed.device)
    for b in range(posed.shape[0]):
        seen = torch.zeros(faces.shape[0] + 1, dtype=torch.bool, device=posed.device)
        seen[rast[b, ..., 3].reshape(-1).round().long()] = True
        best = torch.maximum(best, torch.where(seen[1:], cos[b], torch.zeros_like(cos[b])))
    return best


@torch.no_grad()
def carry_targets(avatar, face_cos: torch.Tensor, min_cos: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(unseen [Fs] bool, target [Fs, 3])`` over the avatar's canonical surface triangles
    (``avatar.surface``: the template, its openings capped): unseen where ``face_cos`` (of the template's
    own triangles, :func:`template_face_views`) is below ``min_cos`` (the caps: always), and the centroid
    of the nearest seen triangle (canonical space; the triangle's own where it is seen)."""
    sv = avatar.surface.verts(face_cos.device)
    sf = avatar.surface.faces(face_cos.device).long()
    cen = sv[sf].mean(1)
    seen = torch.zeros(sf.shape[0], dtype=torch.bool, device=face_cos.device)
    seen[: face_cos.shape[0]] = face_cos >= min_cos
    target = cen.clone()
    if not bool(seen.any()):
        return torch.zeros_like(seen), target
    src = cen[seen]
    idx = (~seen).nonzero().squeeze(1)
    for i in range(0, idx.shape[0], 4096):
        j = idx[i:i + 4096]
        target[j] = src[torch.cdist(cen[j], src).argmin(1)]
    return ~seen, target


def texture_carry(avatar, mesh, lw: LossConfig, gen: torch.Generator, unseen: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Colour carried from the observed surface: mean ``|C(p) - sg(C(q))|`` over the ``lw.tex_carry_points``
    area-uniform random surface points ``p`` whose closest canonical surface triangle is ``unseen``, ``q`` the
    ``target`` of that triangle (:func:`carry_targets`). 0 when no sample is unseen."""
    with torch.no_grad():
        p = _surface_samples(mesh, int(lw.tex_carry_points), gen)
        fi, _ = closest_faces(p, avatar.surface)
        sel = unseen[fi.long()]
        if not bool(sel.any()):
            return mesh.verts.new_zeros(())
        p = p[sel]
        cq = avatar.texture(target[fi.long()[sel]])
    return (avatar.texture(p) - cq).abs().mean()


@torch.no_grad()
def sdf_prior_weights(avatar, model, tgt: dict, shape: torch.Tensor, unseen_weight: float) -> torch.Tensor:
    """Per grid vertex ``[Nv]``: 1 where the nearest template triangle is seen by a training view
    (front-most at some pixel of the posed template in that view's camera), ``unseen_weight``
    elsewhere: the weight of the SDF residual prior (``loss.sdf_unseen_weight``)."""
    posed, faces, rast = _posed_template_raster(model, tgt, shape, tgt["cameras"])
    seen = torch.zeros(faces.shape[0] + 1, dtype=torch.bool, device=posed.device)
    seen[rast[..., 3].reshape(-1).round().long()] = True
    face_idx, _ = closest_faces(avatar.dmtet.grid_verts, avatar.surface)
    # the surface's faces past the template's own are the caps of its openings (model.cap): unseen
    seen = torch.cat([seen[1:], seen.new_zeros(max(int(avatar.surface.num_faces) - faces.shape[0], 0))])
    seen_v = seen[face_idx.long()]
    return torch.where(seen_v, torch.ones_like(avatar.dmtet.sdf_init), torch.full_like(avatar.dmtet.sdf_init, float(unseen_weight)))


class Objective:
    """The reconstruction objective of one run (Eq. 10–11): called with the step's extracted mesh,
    returns the weighted terms the loop sums, backpropagates and logs.

    Args:
        lw: the loss weights (``cfg.loss``).
        avatar: the :class:`havefun.avatar.Avatar` being fitted.
        views: the training targets (:func:`prepare_views`).
        crops: the body's region crops (:func:`crop_views`) or None.
        pose_refine: the pose corrections (:class:`havefun.pose_refine.PoseRefinement`) or None.
        perceptual: the perceptual term (:class:`havefun.losses.Perceptual`, or any ``f(pred, target)``).
        iterations: the run's length (``sdf_reg`` decays linearly to 0 over it).
        model, shape: the parametric model and its shape ``[1, S]``: given, and with ``lw.sdf_residual > 0``
            and ``lw.sdf_unseen_weight != 1``, the SDF residual is weighted by :func:`sdf_prior_weights`.

    The terms, in this order (each where its weight is > 0 and it applies): ``pose_reg``,
    the views' :func:`view_losses`, the crops' as ``crop_<key>`` (× ``lw.crop_weight``), ``lap``,
    ``sdf_reg``, ``sdf_residual`` (these three with a DMTet only), ``tex_smooth``, ``tex_carry`` (with ``model``).
    """

    def __init__(self, lw: LossConfig, avatar, views: dict, *, crops: Optional[dict] = None, pose_refine=None, perceptual,
                 iterations: int, model=None, shape: Optional[torch.Tensor] = None):
        self.lw, self.avatar, self.views, self.crops, self.pose_refine = lw, avatar, views, crops, pose_refine
        self.perceptual, self.iterations = perceptual, iterations
        self.sdf_weights = None
        if model is not None and lw.sdf_residual > 0 and avatar.dmtet is not None and lw.sdf_unseen_weight != 1.0:
            self.sdf_weights = sdf_prior_weights(avatar, model, views, shape, lw.sdf_unseen_weight)
        self.carry = None
        if model is not None and lw.tex_carry > 0:
            self.carry = carry_targets(avatar, template_face_views(model, views, shape), lw.tex_carry_cos)

    def __call__(self, mesh, step: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
        """The weighted terms at iteration ``step`` for ``mesh`` (``avatar.extract()``); ``gen`` draws
        the texture-smoothness points."""
        lw, avatar, tgt, crops, pose_refine = self.lw, self.avatar, self.views, self.crops, self.pose_refine
        terms = {}
        self.perceptual.step = step  # which images LPIPS sees this step, when loss.perceptual_images > 0
        pose, transl = tgt["pose"], tgt["transl"]
        if pose_refine is not None:  # (the guidance keeps the estimates: its novel views are a function of the data)
            pose, transl = pose_refine(tgt["pose"], tgt["transl"])
            terms["pose_reg"] = lw.pose_reg * pose_refine.penalty()
        out = avatar.render(tgt["cameras"], pose, tgt["expression"], transl, mesh=mesh)
        terms.update(view_losses(out, tgt, lw, self.perceptual))
        if crops is not None:
            cpose, ctransl = crops["pose"], crops["transl"]
            if pose_refine is not None:
                cpose, ctransl = pose_refine(crops["pose"], crops["transl"], index=crops["view_index"])
            oc = avatar.render(crops["cameras"], cpose, crops["expression"], ctransl, mesh=mesh)
            for k, v in view_losses(oc, crops, lw, self.perceptual).items():
                terms["crop_" + k] = lw.crop_weight * v
        if lw.lap > 0 and avatar.dmtet is not None:
            terms["lap"] = lw.lap * laplacian_normal_loss(mesh.verts, mesh.faces)
        if lw.sdf_reg > 0 and avatar.dmtet is not None:
            w = lw.sdf_reg * max(0.0, 1.0 - step / self.iterations)
            terms["sdf_reg"] = w * sdf_reg_loss(avatar.dmtet.sdf, avatar.dmtet.edges)
        if lw.sdf_residual > 0 and avatar.dmtet is not None:
            r2 = avatar.dmtet.sdf_residual_cells().square()
            terms["sdf_residual"] = lw.sdf_residual * (r2 if self.sdf_weights is None else self.sdf_weights * r2).mean()
        if lw.tex_smooth > 0:
            terms["tex_smooth"] = lw.tex_smooth * texture_smoothness(avatar, mesh, lw, gen)
        if lw.tex_carry > 0 and self.carry is not None:
            terms["tex_carry"] = lw.tex_carry * texture_carry(avatar, mesh, lw, gen, *self.carry)
        return terms
