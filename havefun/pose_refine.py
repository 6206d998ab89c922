"""Per-view refinement of the estimated pose and translation of the training images.

The photos' poses come from an estimator (a body/hand fitter on real photos; the benchmark's
simulated one): a few degrees off per bone, a few centimetres off in place. Rendered in those
poses, the avatar misses the photos' silhouettes where the error accumulates (finger tips, hands
and feet), and the colour field learns the background there (white specks along the outline) or
the geometry bends to make up for the pose. Field practice (HumanNeRF, Vid2Avatar, InstantAvatar)
optimises a small correction of each image's pose together with the avatar; so does this module:
for every training view ``i`` and bone ``j`` a rotation ``δR_ij`` (axis-angle, composed before
the estimated local rotation) and for every view a translation ``δt_i``, both starting at zero and
kept small by a quadratic penalty (:meth:`PoseRefinement.penalty`).

The translation is a parameter in units of ``transl_scale`` (a tenth of the template's size), so
that one learning rate means about the same for a body and a hand. Evaluation and animation never
see the corrections: they belong to the training photos, not to the avatar.
"""

from __future__ import annotations

import math

import roma
import torch

__all__ = ["PoseRefinement"]


class PoseRefinement(torch.nn.Module):
    """Corrections of ``n_views`` estimated poses ``[V, J, 3]`` and translations ``[V, 3]``."""

    def __init__(self, n_views: int, n_joints: int, transl_scale: float, device=None):
        super().__init__()
        if n_views < 1 or n_joints < 1:
            raise ValueError(f"PoseRefinement(): n_views and n_joints must be >= 1, got {n_views}, {n_joints}")
        if not transl_scale > 0:
            raise ValueError(f"PoseRefinement(): transl_scale must be > 0, got {transl_scale!r}")
        self.rot = torch.nn.Parameter(torch.zeros(n_views, n_joints, 3, device=device))
        self.transl = torch.nn.Parameter(torch.zeros(n_views, 3, device=device))
        self.transl_scale = float(transl_scale)

    def forward(self, pose_vj3: torch.Tensor, transl_v3: torch.Tensor, index: torch.Tensor | None = None):
        """``(pose, transl)`` corrected; ``index`` [M] picks the view of each row (crops of a view)."""
        rot, tr = self.rot, self.transl
        if index is not None:
            rot, tr = rot[index], tr[index]
        if pose_vj3.shape != rot.shape or transl_v3.shape != tr.shape:
            raise ValueError(f"PoseRefinement(): expected pose {tuple(rot.shape)} and transl {tuple(tr.shape)}, "
                             f"got {tuple(pose_vj3.shape)} and {tuple(transl_v3.shape)}")
        pose = roma.rotvec_composition([rot, pose_vj3])
        return pose, transl_v3 + tr * self.transl_scale

    def penalty(self) -> torch.Tensor:
        """Mean squared correction: rotation (rad², per bone) + translation (per view, in
        ``transl_scale`` units)."""
        return self.rot.square().sum(-1).mean() + self.transl.square().sum(-1).mean()

    @torch.no_grad()
    def describe(self) -> dict:
        """Sizes of the corrections (``meta.json["pose_refinement"]``)."""
        ang = self.rot.norm(dim=-1) * (180.0 / math.pi)
        tr = self.transl.norm(dim=-1) * self.transl_scale
        return {"mean_deg": float(ang.mean()), "max_deg": float(ang.max()),
                "mean_transl": float(tr.mean()), "max_transl": float(tr.max()), "views": int(self.rot.shape[0])}
