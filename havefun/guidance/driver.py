"""Few-shot guidance inside the reconstruction loop (paper Eq. 12).

Per guided step: for every reference image ``i`` a novel viewpoint is drawn
(:func:`~havefun.guidance.base.sample_novel_views`), the avatar is rendered from it **in the pose
of image i** (``Î_i^novel = G(R^novel, θ_i, ψ_i)``, paper Eq. 9), and all renders go through one
batched SDS call of the prior conditioned on reference ``i`` and the relative viewpoint ΔR. The
returned loss is ``λ_sds · L_sds`` (its gradient is ``λ_sds · w(t)(ε̂ − ε)`` into the renders).

Reference viewpoints are measured from the cameras themselves (their position relative to the
subject's centre), so real photos without a stored view work as the benchmarks do.

A prior whose references are re-framed (Zero123: :func:`~havefun.guidance.zero123.recenter_reference`,
``cond.frame_scale``) gets novel views framed the same way (focal length × that reference's
``frame_scale``), and ``Δradius`` in its units (``prior.radius_unit``, times
``guidance.delta_radius_scale``).

No host synchronisation per step: the views, timesteps and noise come from the run's CPU generator
and the fixed reference data are kept on the CPU, so the few numbers go to the device through pinned
memory without waiting for it.
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from havefun.guidance.base import GuidanceConfig, relative_view, sample_novel_views, to_device_async
from havefun.guidance.priors import make_prior
from havefun.render import Cameras, cameras_from_spherical

__all__ = ["SDSDriver", "reference_views"]


def _spherical(offset: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(polar°, azimuth°, radius) of offsets ``[N, 3]`` (conventions of havefun.render.camera)."""
    r = offset.norm(dim=-1).clamp_min(1e-9)
    polar = torch.rad2deg(torch.arccos((offset[:, 1] / r).clamp(-1, 1)))
    azim = torch.rad2deg(torch.atan2(offset[:, 0], offset[:, 2]))
    return polar, azim, r


def reference_views(cameras, centres: torch.Tensor) -> torch.Tensor:
    """``[N, 3]`` (polar°, azimuth°, radius) of each camera around its subject centre ``[N, 3]``."""
    p, a, r = _spherical(cameras.centers - centres)
    return torch.stack([p, a, r], -1)


class SDSDriver:
    """Owns the prior, the encoded references and the novel-view sampling of one run."""

    def __init__(self, guidance: GuidanceConfig, tgt: dict, device, *, shots: int, lambda_sds: Optional[float] = None,
                 kind: Optional[str] = None) -> None:
        """``guidance``: the settings; ``tgt``: the run's training batch (``rgb``, ``cameras``, ``mask``...);
        ``shots``: its image count, for the paper's default λ_sds; ``lambda_sds``: the run's λ_sds
        (``loss.lambda_sds``; None: the paper's value for ``shots``); ``kind``: body | hand
        (the own prior's hint when its checkpoint is missing)."""
        self.gcfg = guidance
        self.device = torch.device(device)
        self.prior = make_prior(self.gcfg, self.device, kind=kind)
        self.lambda_sds = float(lambda_sds) if lambda_sds is not None else guidance.lambda_for(int(shots))
        if getattr(self.prior, "reframes_reference", False) and tgt.get("mask") is not None:
            self.cond = self.prior.encode_reference(tgt["rgb"], mask=tgt["mask"])  # re-framed as the prior expects
        else:
            self.cond = self.prior.encode_reference(tgt["rgb"])
        fs = getattr(self.cond, "frame_scale", None)
        self.frame_scale = fs.detach().float().cpu() if fs is not None else torch.ones(len(tgt["cameras"]))
        self.radius_scale = float(self.gcfg.delta_radius_scale) * float(getattr(self.prior, "radius_unit", 1.0) or 1.0)
        self.resolution = int(self.gcfg.resolution or self.prior.resolution)
        self._centres: Optional[torch.Tensor] = None  # per image: the posed model's box centre
        self._ref: Optional[torch.Tensor] = None  # [N, 3] reference views (CPU), fixed for the run
        cams = tgt["cameras"]
        self._fov = 2.0 * math.degrees(math.atan(0.5 * cams.height / float(cams.K[0, 1, 1])))

    def _centres_of(self, avatar, mesh, tgt) -> torch.Tensor:
        """Per image, the box centre of the parametric model posed as in that image: a function of
        the data alone (not of the evolving surface), so a resumed run draws the same views."""
        if self._centres is None:
            model = avatar.model
            with torch.no_grad():
                expr = tgt["expression"] if model.num_expr > 0 else None
                posed = model(tgt["pose"], shape=avatar.shape, expression=expr, transl=tgt["transl"]).vertices
                lo, hi = posed.min(1).values, posed.max(1).values
                self._centres = (lo + hi) / 2
        return self._centres

    def step(self, avatar, mesh, tgt: dict, step: int, total: int, gen: torch.Generator) -> torch.Tensor:
        """``λ_sds · L_sds`` for this iteration (a scalar with the SDS gradient)."""
        from dataclasses import replace

        if self.lambda_sds == 0.0:
            return torch.zeros((), device=self.device)
        cams = tgt["cameras"]
        if self._ref is None:  # once: a function of the data alone (the only device reads of the run)
            centres = self._centres_of(avatar, mesh, tgt)
            self._ref = reference_views(cams, centres).detach().cpu()
            self._centres_cpu = centres.detach().cpu()
        ref, centres = self._ref, self._centres_cpu
        polar, azim, radius = sample_novel_views(ref, None, gen, self.gcfg)
        half = math.tan(math.radians(self._fov) / 2.0)
        novel = []
        for i in range(len(cams)):  # the reference's framing: focal length x frame_scale
            fov_i = 2.0 * math.degrees(math.atan(half / float(self.frame_scale[i])))
            novel.append(cameras_from_spherical(float(polar[i]), float(azim[i]), float(radius[i]), target=tuple(centres[i].tolist()),
                                                fov_y_deg=fov_i, width=self.resolution, height=self.resolution,
                                                near=cams.near, far=cams.far))
        nc = Cameras.cat(novel)  # one novel view per reference, in its pose
        ncams = replace(nc, K=to_device_async(nc.K, self.device), w2c=to_device_async(nc.w2c, self.device))
        out = avatar.render(ncams, tgt["pose"], tgt["expression"], tgt["transl"], mesh=mesh)
        dv = relative_view(ref[:, 0], ref[:, 1], ref[:, 2], polar, azim, radius, radius_mode=self.prior.radius_mode,
                           radius_scale=self.radius_scale)
        dv = to_device_async(dv, self.device)
        # t and ε come from the run's (CPU) generator on every device, so a run, and its resume from a
        # checkpoint, draw the same noise; the few numbers travel to the device
        res = self.prior.sds(out.rgb, self.cond, dv, t_range=self.gcfg.t_range_at(step, total),
                             guidance_scale=self.gcfg.guidance_scale, generator=gen, reduction=self.gcfg.reduction)
        return self.lambda_sds * res["loss"]
