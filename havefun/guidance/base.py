"""Few-shot guidance (paper Sec. 3.3, Eq. 12): score distillation from a view-conditioned prior.

One interface, several backends (as threestudio's guidance modules):

* :class:`ViewConditionedPrior` — ``encode_reference(ref_rgb) -> cond`` once per run, then
  ``sds(render_rgb, cond, delta_view, ...) -> dict(loss, grad_norm, t, ...)`` every guided step.
  Backends: :class:`havefun.guidance.zero123.Zero123Prior` (a Zero123 / Zero123-XL checkpoint in the
  diffusers layout, latent-space SDS) and :class:`havefun.guidance.own_prior.OwnPrior` (the project's
  own image-space prior, trained by :mod:`havefun.guidance.train_prior`).
* :func:`score_distillation` — the SDS step both backends share: noise ``z`` at ``t ~ U[t_min, t_max]``,
  predict the noise with classifier-free guidance in ONE batched prior call (batch ``2N``: the
  ``N`` unconditional rows first, then the ``N`` conditional rows), weight ``w(t)``, and return the
  loss ``0.5 * ||z - sg(z - g)||² / N`` with ``g = w(t) (ε̂ - ε)`` so that ``∂loss/∂z = g / N``
  (the gradient of the mean over the ``N`` references; threestudio's reparameterisation).
* :func:`relative_view` — the Zero123 camera condition ``ΔR = (Δpolar [rad], sin Δaz, cos Δaz, Δradius)``
  from spherical viewpoints in the convention of :mod:`havefun.render.camera` (polar from world +Y,
  azimuth about +Y from +Z towards +X, degrees). Zero123 was trained on Objaverse renders with the
  polar angle from +Z (Blender's up) and ``azimuth = atan2(y, x)``: both are right-handed turns
  about the up axis, so the two conventions agree with no sign flip.
* :class:`GuidanceConfig`, :func:`default_lambda_sds` (paper: λ_sds = 0.05 / 0.01 / 0.01 for 2 / 4 / 8
  shots), :func:`sample_novel_views`; the backends are loaded by :func:`havefun.guidance.priors.make_prior`.

Images are float ``[N, H, W, 3]`` in ``[0, 1]`` (docs/conventions.md); a prior resizes them to its
own resolution (differentiably, antialiased when shrinking).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F

# the paper's λ_sds per shot count: one table, beside the workflow's runs (re-exported here)
from havefun.variants import PAPER_LAMBDA_SDS, default_lambda_sds

__all__ = [
    "ViewConditionedPrior",
    "GuidanceConfig",
    "PAPER_LAMBDA_SDS",
    "default_lambda_sds",
    "relative_view",
    "sample_novel_views",
    "sample_timesteps",
    "sds_weight",
    "score_distillation",
    "to_bchw",
    "autocast_dtype",
    "to_device_async",
    "GraphedForward",
    "WEIGHTINGS",
    "BACKENDS",
]

WEIGHTINGS = ("sds", "fantasia", "uniform")
REDUCTIONS = ("mean", "sum")
BACKENDS = ("none", "zero123", "own")


# ------------------------------------------------------------------------------------------ protocol
@runtime_checkable
class ViewConditionedPrior(Protocol):
    """A diffusion prior ``ε̂(z_t, t, reference, ΔR)`` usable for score distillation.

    Attributes:
        resolution: the square image size (pixels) the prior works at; inputs are resized to it.
        num_train_timesteps: ``T`` of its discrete noise schedule.
        radius_mode: how the prior reads ``delta_view[:, 3]``: ``"absolute"`` (``r_novel - r_ref``,
            scaled) or ``"relative"`` (``r_novel / r_ref - 1``); pass it to :func:`relative_view`.
    """

    resolution: int
    num_train_timesteps: int
    radius_mode: str

    def encode_reference(self, ref_rgb: torch.Tensor) -> Any:
        """Encode the ``N`` reference images ``[N, H, W, 3]`` in ``[0, 1]`` once (no gradient)."""
        ...

    def sds(
        self,
        render_rgb: torch.Tensor,
        cond: Any,
        delta_view: torch.Tensor,
        t_range: tuple[float, float] = (0.02, 0.98),
        guidance_scale: float = 3.0,
        generator: Optional[torch.Generator] = None,
        **kw,
    ) -> dict:
        """One SDS step for ``N`` renders ``[N, H, W, 3]`` (row ``i`` guided by reference ``i``)."""
        ...


# ------------------------------------------------------------------------------------------ config
@dataclass
class GuidanceConfig:
    """Few-shot guidance settings (a plain dataclass; Hydra schema ``guidance``).

    Attributes:
        backend: ``"none"`` (no SDS), ``"zero123"`` (diffusers-layout folder) or ``"own"`` (a
            checkpoint file written by :func:`havefun.guidance.train_prior.train_prior`).
        checkpoint: path of the checkpoint folder (zero123) or file (own); required unless ``none``.
        resolution: the render size used for SDS (pixels, square); None = the prior's own.
        guidance_scale: classifier-free guidance scale (threestudio's zero123 config: 3.0).
        weighting: ``w(t)``: ``"sds"`` = ``1 - ᾱ_t`` (threestudio / DreamFusion), ``"fantasia"`` =
            ``ᾱ_t^0.5 (1 - ᾱ_t)``, ``"uniform"`` = 1.
        t_min, t_max: the timestep range as fractions of ``T`` (threestudio: 0.02, 0.98).
        t_max_final: ``t_max`` is annealed linearly to this between the fractions ``anneal_start``
            and ``anneal_end`` of the run (set it equal to ``t_max`` for no annealing).
        grad_clip: clamp each element of ``w(t)(ε̂ - ε)`` to ``±grad_clip`` (None = no clipping).
        reduction: how the SDS loss reduces over the elements of a sample: ``"mean"`` (default:
            ``∂loss/∂z = g / (N·C·h·w)``, as the reconstruction losses, which are per-pixel means, so
            ``λ_sds`` weighs SDS against them on the same footing) or ``"sum"`` (threestudio's
            convention, ``∂loss/∂z = g / N``; with it ``λ_sds = 0.01`` let SDS overwhelm the texture of
            the default-preset runs, docs/RESULTS.md).
        every_k: apply the guidance every ``k``-th optimisation step.
        polar_min_deg, polar_max_deg: novel-view polar angles (degrees from +Y).
        azimuth_min_deg, azimuth_max_deg: novel-view azimuths (degrees); absolute, or offsets from
            the reference view's azimuth when ``azimuth_relative``.
        radius_jitter: novel-view radius = reference radius × (1 + U(-jitter, jitter)).
        delta_radius_scale: multiplies ``ΔR[3]`` on top of the prior's own unit (``prior.radius_unit``:
            Zero123's ≈ 1.40, docs/GUIDANCE.md); 1 = the prior's convention.
        precision: ``"auto"`` (fp16 autocast on CUDA, fp32 on CPU), ``"fp32"``, ``"fp16"``, ``"bf16"``.
        cuda_graph: replay the prior's forward from a captured CUDA graph (CUDA only).
    """

    backend: str = "none"
    checkpoint: Optional[str] = None
    resolution: Optional[int] = None
    guidance_scale: float = 3.0
    weighting: str = "sds"
    t_min: float = 0.02
    t_max: float = 0.98
    t_max_final: float = 0.5
    anneal_start: float = 0.0
    anneal_end: float = 0.5
    grad_clip: Optional[float] = None
    reduction: str = "mean"
    every_k: int = 1
    polar_min_deg: float = 45.0
    polar_max_deg: float = 135.0
    azimuth_min_deg: float = -180.0
    azimuth_max_deg: float = 180.0
    azimuth_relative: bool = False
    radius_jitter: float = 0.05
    delta_radius_scale: float = 1.0
    precision: str = "auto"
    cuda_graph: bool = False

    def __post_init__(self) -> None:
        def bad(field: str, expected: str, got) -> ValueError:
            return ValueError(f"GuidanceConfig: {field} must be {expected}, got {got!r}")

        if self.backend not in BACKENDS:
            raise bad("backend", f"one of {BACKENDS}", self.backend)
        if self.weighting not in WEIGHTINGS:
            raise bad("weighting", f"one of {WEIGHTINGS}", self.weighting)
        if self.reduction not in REDUCTIONS:
            raise bad("reduction", f"one of {REDUCTIONS}", self.reduction)
        if self.precision not in ("auto", "fp32", "fp16", "bf16"):
            raise bad("precision", "'auto', 'fp32', 'fp16' or 'bf16'", self.precision)
        for name in ("t_min", "t_max", "t_max_final"):
            v = getattr(self, name)
            if not (0.0 <= float(v) <= 1.0):
                raise bad(name, "in [0, 1]", v)
        if not (self.t_min < self.t_max) or not (self.t_min < self.t_max_final):
            raise ValueError(
                f"GuidanceConfig: need t_min < t_max and t_min < t_max_final, got t_min={self.t_min}, "
                f"t_max={self.t_max}, t_max_final={self.t_max_final}"
            )
        if not (0.0 <= self.anneal_start <= self.anneal_end <= 1.0):
            raise bad("(anneal_start, anneal_end)", "0 <= start <= end <= 1", (self.anneal_start, self.anneal_end))
        if self.guidance_scale < 0:
            raise bad("guidance_scale", ">= 0", self.guidance_scale)
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise bad("grad_clip", "None or > 0", self.grad_clip)
        if int(self.every_k) < 1:
            raise bad("every_k", ">= 1", self.every_k)
        if not (0.0 <= self.polar_min_deg < self.polar_max_deg <= 180.0):
            raise bad("(polar_min_deg, polar_max_deg)", "0 <= min < max <= 180", (self.polar_min_deg, self.polar_max_deg))
        if not (self.azimuth_min_deg <= self.azimuth_max_deg):
            raise bad("(azimuth_min_deg, azimuth_max_deg)", "min <= max", (self.azimuth_min_deg, self.azimuth_max_deg))
        if not (0.0 <= self.radius_jitter < 1.0):
            raise bad("radius_jitter", "in [0, 1)", self.radius_jitter)
        if self.resolution is not None and int(self.resolution) < 8:
            raise bad("resolution", "None or >= 8", self.resolution)
        if self.backend != "none" and not self.checkpoint:
            raise ValueError(f"GuidanceConfig: backend={self.backend!r} needs a checkpoint path, got {self.checkpoint!r}")

    # -------------------------------------------------------------------------------- helpers
    def lambda_for(self, n_shots: int) -> float:
        """λ_sds for ``n_shots`` (0 when the backend is ``"none"``)."""
        if self.backend == "none":
            return 0.0
        return default_lambda_sds(n_shots)

    def t_range_at(self, step: int, total_steps: int) -> tuple[float, float]:
        """``(t_min, t_max)`` (fractions of ``T``) at optimisation ``step`` of ``total_steps``."""
        if total_steps <= 0:
            raise ValueError(f"GuidanceConfig.t_range_at(): total_steps must be positive, got {total_steps}")
        frac = min(max(step / total_steps, 0.0), 1.0)
        if self.anneal_end <= self.anneal_start:
            a = 1.0 if frac >= self.anneal_end else 0.0
        else:
            a = min(max((frac - self.anneal_start) / (self.anneal_end - self.anneal_start), 0.0), 1.0)
        return float(self.t_min), float(self.t_max + a * (self.t_max_final - self.t_max))

    def active_at(self, step: int) -> bool:
        """Whether the guidance runs at ``step`` (every ``every_k``-th step, backend not none)."""
        return self.backend != "none" and step % int(self.every_k) == 0


# ------------------------------------------------------------------------------------------ views
def relative_view(
    ref_polar,
    ref_az,
    ref_r,
    novel_polar,
    novel_az,
    novel_r,
    *,
    radius_mode: str = "absolute",
    radius_scale: float = 1.0,
    device=None,
) -> torch.Tensor:
    """Zero123's relative camera ``ΔR [N, 4] = (Δpolar, sin Δaz, cos Δaz, Δradius)``, float32.

    Inputs are spherical viewpoints in the convention of :mod:`havefun.render.camera` (``polar``
    degrees from world +Y, ``azimuth`` degrees about +Y from +Z towards +X, ``radius`` in metres),
    scalars or ``[N]`` (broadcast). ``Δpolar = radians(novel_polar - ref_polar)`` (positive = the
    novel camera is lower), ``Δaz = radians(novel_az - ref_az)``; ``Δradius = (novel_r - ref_r) ×
    radius_scale`` (``radius_mode="absolute"``) or ``(novel_r / ref_r - 1) ×
    radius_scale`` (``"relative"``: both backends, with ``radius_scale = prior.radius_unit`` for Zero123).
    """
    if radius_mode not in ("absolute", "relative"):
        raise ValueError(f"relative_view(): radius_mode must be 'absolute' or 'relative', got {radius_mode!r}")
    vals = [torch.as_tensor(v, dtype=torch.float64, device=device).reshape(-1) for v in
            (ref_polar, ref_az, ref_r, novel_polar, novel_az, novel_r)]
    try:
        rp, ra, rr, npol, na, nr = torch.broadcast_tensors(*vals)
    except RuntimeError as exc:
        raise ValueError(f"relative_view(): inputs must be scalars or [N] of one N, got shapes {[tuple(v.shape) for v in vals]}") from exc
    if not all(bool(torch.isfinite(v).all()) for v in (rp, ra, rr, npol, na, nr)):
        raise ValueError("relative_view(): viewpoints must be finite")
    if bool((rr <= 0).any()) or bool((nr <= 0).any()):
        raise ValueError("relative_view(): radii must be positive")
    dpol = torch.deg2rad(npol - rp)
    daz = torch.deg2rad(na - ra)
    dr = (nr - rr) if radius_mode == "absolute" else (nr / rr - 1.0)
    return torch.stack([dpol, torch.sin(daz), torch.cos(daz), dr * radius_scale], dim=-1).float()


def _ref_view_arrays(ref_views) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if isinstance(ref_views, (torch.Tensor, np.ndarray)):
        a = np.asarray(torch.as_tensor(ref_views).detach().cpu().double())
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"sample_novel_views(): ref_views must be [N, 3] (polar, azimuth, radius), got {a.shape}")
        return a[:, 0], a[:, 1], a[:, 2]
    try:
        rows = [(float(v.polar), float(v.azimuth), float(v.radius)) if hasattr(v, "polar") else tuple(map(float, v)) for v in ref_views]
    except (TypeError, ValueError) as exc:
        raise ValueError("sample_novel_views(): ref_views must be [N, 3] or a sequence of View(polar, azimuth, radius)") from exc
    if not rows or any(len(r) != 3 for r in rows):
        raise ValueError("sample_novel_views(): ref_views must hold at least one (polar, azimuth, radius)")
    a = np.asarray(rows, dtype=np.float64)
    return a[:, 0], a[:, 1], a[:, 2]


def _uniform(rng, n: int) -> np.ndarray:
    if isinstance(rng, torch.Generator):
        return torch.rand(n, generator=rng, dtype=torch.float64, device=rng.device).cpu().numpy()
    if isinstance(rng, np.random.Generator):
        return rng.random(n)
    raise TypeError(f"sample_novel_views(): rng must be a numpy Generator or a torch Generator, got {type(rng).__name__}")


def sample_novel_views(ref_views, n: Optional[int], rng, cfg: GuidanceConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random novel viewpoints for SDS: ``(polar_deg [n], azimuth_deg [n], radius [n])`` float32.

    ``ref_views``: ``[N, 3]`` (polar°, azimuth°, radius) or a sequence of
    :class:`havefun.data.format.View`. Novel view ``k`` belongs to reference ``k % N`` (render it in
    that reference's pose; ``n=None`` gives one per reference). Polar angles are uniform in
    ``[polar_min_deg, polar_max_deg]``; azimuths uniform in ``[azimuth_min_deg, azimuth_max_deg]``
    (offsets from the reference's when ``cfg.azimuth_relative``), wrapped to ``(-180, 180]``;
    radii = the reference's × ``(1 + U(-radius_jitter, radius_jitter))``.
    """
    rp, ra, rr = _ref_view_arrays(ref_views)
    N = len(rp)
    n = N if n is None else int(n)
    if n < 1:
        raise ValueError(f"sample_novel_views(): n must be positive, got {n}")
    u = _uniform(rng, 3 * n).reshape(3, n)
    idx = np.arange(n) % N
    polar = cfg.polar_min_deg + u[0] * (cfg.polar_max_deg - cfg.polar_min_deg)
    az = cfg.azimuth_min_deg + u[1] * (cfg.azimuth_max_deg - cfg.azimuth_min_deg)
    if cfg.azimuth_relative:
        az = az + ra[idx]
    az = -np.remainder(-az + 180.0, 360.0) + 180.0  # wrap to (-180, 180]
    radius = rr[idx] * (1.0 + cfg.radius_jitter * (2.0 * u[2] - 1.0))
    return (torch.as_tensor(polar, dtype=torch.float32), torch.as_tensor(az, dtype=torch.float32),
            torch.as_tensor(radius, dtype=torch.float32))


# ------------------------------------------------------------------------------------------ SDS core
def to_bchw(rgb: torch.Tensor, size: int, fn: str, arg: str = "render_rgb") -> torch.Tensor:
    """Validate ``rgb [N, H, W, 3]`` (square, float) and return ``[N, 3, size, size]`` in ``[-1, 1]``.

    Resizing is bilinear, antialiased when shrinking; differentiable.
    """
    if not isinstance(rgb, torch.Tensor):
        raise TypeError(f"{fn}: {arg} must be a torch.Tensor [N, H, W, 3], got {type(rgb).__name__}")
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.shape[0] < 1:
        raise ValueError(f"{fn}: {arg} must be [N, H, W, 3], got {tuple(rgb.shape)}")
    if not rgb.is_floating_point():
        raise ValueError(f"{fn}: {arg} must be a float tensor in [0, 1], got {rgb.dtype}")
    H, W = rgb.shape[1], rgb.shape[2]
    if H != W or H < 8:
        raise ValueError(f"{fn}: {arg} must be square images of at least 8x8 pixels, got {H}x{W}")
    x = rgb.permute(0, 3, 1, 2).float()
    if H != size:
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=H > size)
    return x * 2.0 - 1.0


def to_device_async(x: torch.Tensor, device) -> torch.Tensor:
    """``x`` on ``device``; a CPU tensor goes to a CUDA device through pinned memory without blocking
    the host (a pageable copy would wait for every queued kernel: a synchronisation per step)."""
    device = torch.device(device)
    if device.type == "cuda" and x.device.type == "cpu":
        return x.pin_memory().to(device, non_blocking=True)
    return x.to(device)


def autocast_dtype(precision: str, device: torch.device) -> Optional[torch.dtype]:
    """The autocast dtype for ``precision`` on ``device`` (None = run in fp32). CUDA only."""
    if device.type != "cuda" or precision == "fp32":
        return None
    return torch.bfloat16 if precision == "bf16" else torch.float16


def sample_timesteps(n: int, t_range: tuple[float, float], num_train_timesteps: int,
                     generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """``n`` integer timesteps uniform in ``[int(T t_min), int(T t_max)]`` (threestudio), int64 on the generator's device."""
    lo, hi = float(t_range[0]), float(t_range[1])
    if not (0.0 <= lo <= hi <= 1.0):
        raise ValueError(f"sample_timesteps(): t_range must satisfy 0 <= t_min <= t_max <= 1, got {t_range}")
    T = int(num_train_timesteps)
    a = min(int(T * lo), T - 1)
    b = min(int(T * hi), T - 1)
    dev = generator.device if generator is not None else "cpu"
    return torch.randint(a, b + 1, (n,), generator=generator, device=dev, dtype=torch.long)


def sds_weight(alphas_cumprod_t: torch.Tensor, weighting: str) -> torch.Tensor:
    """``w(t)`` from ``ᾱ_t``: ``"sds"`` = ``1 - ᾱ``, ``"fantasia"`` = ``ᾱ^0.5 (1 - ᾱ)``, ``"uniform"`` = 1."""
    a = alphas_cumprod_t
    if weighting == "sds":
        return 1.0 - a
    if weighting == "fantasia":
        return a.sqrt() * (1.0 - a)
    if weighting == "uniform":
        return torch.ones_like(a)
    raise ValueError(f"sds_weight(): weighting must be one of {WEIGHTINGS}, got {weighting!r}")


def score_distillation(
    z: torch.Tensor,
    predict_eps: Callable[[torch.Tensor, torch.Tensor, bool], torch.Tensor],
    alphas_cumprod: torch.Tensor,
    *,
    t_range: tuple[float, float] = (0.02, 0.98),
    guidance_scale: float = 3.0,
    weighting: str = "sds",
    grad_clip: Optional[float] = None,
    generator: Optional[torch.Generator] = None,
    t: Optional[torch.Tensor] = None,
    noise: Optional[torch.Tensor] = None,
    reduction: str = "sum",
) -> dict:
    """The SDS step (paper Eq. 12) on clean samples ``z [N, C, h, w]`` (latents or images, with grad).

    ``predict_eps(z_t_in, t_in, cfg)`` is the backend's ONE batched prior call: with ``cfg`` it gets
    ``[2N, C, h, w]`` / ``[2N]`` (rows ``0..N-1`` unconditional, ``N..2N-1`` conditioned on reference
    ``i``) and returns ``ε̂ [2N, C, h, w]``; without (``guidance_scale == 1``) ``[N]`` rows, all
    conditional. ``ε̂ = ε̂_u + s (ε̂_c - ε̂_u)``; ``g = nan_to_num(w(t) (ε̂ - ε))``, clamped to
    ``±grad_clip``; ``loss = 0.5 Σ (z - sg(z - g))² / N`` so ``∂loss/∂z = g / N`` (``reduction="sum"``,
    threestudio's), or divided by every element, ``∂loss/∂z = g / (N·C·h·w)`` (``"mean"``).

    ``t`` / ``noise`` may be given (tests); otherwise drawn from ``generator`` (``t ~
    U[T t_min, T t_max]`` per sample, ``ε ~ N(0, I)``), on the generator's device, then moved.

    Returns a dict: ``loss`` (scalar, grad to ``z``), ``grad_norm`` (‖g‖, detached), ``t [N]``,
    ``w [N]``, ``grad`` (g, detached), ``noise_pred`` (ε̂), ``noise`` (ε), ``z_t`` (noisy input).
    """
    if z.ndim != 4:
        raise ValueError(f"score_distillation(): z must be [N, C, h, w], got {tuple(z.shape)}")
    if reduction not in REDUCTIONS:
        raise ValueError(f"score_distillation(): reduction must be one of {REDUCTIONS}, got {reduction!r}")
    N = z.shape[0]
    T = alphas_cumprod.shape[0]
    dev = z.device
    if t is None:
        t = sample_timesteps(N, t_range, T, generator)
    # validated where it was drawn (the CPU generator: no device read), then sent without blocking
    if t.shape != (N,) or bool((t < 0).any()) or bool((t >= T).any()):
        raise ValueError(f"score_distillation(): t must be int [N={N}] in [0, {T}), got {tuple(t.shape)}")
    t = to_device_async(t.long(), dev)
    if noise is None:
        gdev = generator.device if generator is not None else torch.device("cpu")
        noise = torch.randn(z.shape, generator=generator, device=gdev, dtype=torch.float32)
    noise = to_device_async(noise.float(), dev)
    a_t = alphas_cumprod.to(dev, torch.float32)[t]  # [N]
    zf = z.float()
    with torch.no_grad():
        z_t = a_t.sqrt().view(-1, 1, 1, 1) * zf.detach() + (1.0 - a_t).sqrt().view(-1, 1, 1, 1) * noise
        use_cfg = float(guidance_scale) != 1.0
        if use_cfg:
            eps = predict_eps(torch.cat([z_t, z_t]), torch.cat([t, t]), True).float()
            if eps.shape[0] != 2 * N:
                raise ValueError(f"score_distillation(): predict_eps returned {eps.shape[0]} rows, expected {2 * N}")
            eps_u, eps_c = eps.chunk(2)
            noise_pred = eps_u + float(guidance_scale) * (eps_c - eps_u)
        else:
            noise_pred = predict_eps(z_t, t, False).float()
        w = sds_weight(a_t, weighting)
        grad = torch.nan_to_num(w.view(-1, 1, 1, 1) * (noise_pred - noise), nan=0.0, posinf=0.0, neginf=0.0)
        if grad_clip is not None:
            grad = grad.clamp(-float(grad_clip), float(grad_clip))
    target = (zf - grad).detach()
    loss = 0.5 * F.mse_loss(zf, target, reduction="sum") / (N if reduction == "sum" else zf.numel())
    return {
        "loss": loss,
        "grad_norm": grad.norm().detach(),
        "t": t,
        "w": w,
        "grad": grad,
        "noise_pred": noise_pred,
        "noise": noise,
        "z_t": z_t,
    }


# ------------------------------------------------------------------------------------------ CUDA graphs
class GraphedForward:
    """Replay a no-grad forward ``fn(*tensors) -> tensor`` from captured CUDA graphs.

    One graph per input signature (shapes, dtypes); inputs are copied into static buffers and the
    static output is cloned. Only for CUDA tensors and pure tensor functions (no Python-side
    randomness or data-dependent control flow); falls back to eager on CPU.
    """

    def __init__(self, fn: Callable[..., torch.Tensor], warmup: int = 3):
        self.fn = fn
        self.warmup = int(warmup)
        self._graphs: dict = {}

    def __call__(self, *args: torch.Tensor) -> torch.Tensor:
        if not args or args[0].device.type != "cuda":
            return self.fn(*args)
        key = tuple((tuple(a.shape), a.dtype, a.device) for a in args)
        entry = self._graphs.get(key)
        if entry is None:
            entry = self._capture(args)
            self._graphs[key] = entry
        graph, static_in, static_out = entry
        for s, a in zip(static_in, args):
            s.copy_(a)
        graph.replay()
        return static_out.clone()

    def _capture(self, args):
        static_in = [a.detach().clone() for a in args]
        stream = torch.cuda.Stream(device=args[0].device)
        stream.wait_stream(torch.cuda.current_stream(args[0].device))
        with torch.no_grad(), torch.cuda.stream(stream):
            for _ in range(max(self.warmup, 1)):
                self.fn(*static_in)
        torch.cuda.current_stream(args[0].device).wait_stream(stream)
        graph = torch.cuda.CUDAGraph()
        with torch.no_grad(), torch.cuda.graph(graph):
            static_out = self.fn(*static_in)
        return graph, static_in, static_out


# ------------------------------------------------------------------------------------------ checks
def _check_sds_args(render_rgb: torch.Tensor, n_cond: int, delta_view: torch.Tensor, fn: str) -> int:
    if not isinstance(render_rgb, torch.Tensor) or render_rgb.ndim != 4:
        raise ValueError(f"{fn}: render_rgb must be [N, H, W, 3], got {getattr(render_rgb, 'shape', type(render_rgb))}")
    N = render_rgb.shape[0]
    if n_cond != N:
        raise ValueError(f"{fn}: cond holds {n_cond} references but render_rgb has {N} images; index cond (cond[idx]) to pair them")
    if not isinstance(delta_view, torch.Tensor) or delta_view.shape != (N, 4):
        raise ValueError(f"{fn}: delta_view must be [N={N}, 4] (Δpolar, sin Δaz, cos Δaz, Δradius), got "
                         f"{tuple(delta_view.shape) if isinstance(delta_view, torch.Tensor) else type(delta_view).__name__}")
    if delta_view.device.type == "cpu" and not bool(torch.isfinite(delta_view).all()):  # (no device read per step:
        raise ValueError(f"{fn}: delta_view must be finite")                            # relative_view checks first)
    return N
