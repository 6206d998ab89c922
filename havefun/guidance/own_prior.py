"""The project's own view-conditioned image diffusion prior (no pretrained weights needed).

A compact UNet in plain torch under a DDPM cosine schedule (Nichol & Dhariwal 2021), predicting ε or
``v`` (``OwnPriorConfig.prediction``; the presets train v, which keeps ``x̂_0`` well conditioned at high
noise for a briefly trained model; SDS always gets ``ε̂``), conditioned like Zero123 but in image space:

* **concat conditioning**: the input is ``cat(x_t (3), reference (3), has_ref (1))`` at the prior's
  resolution (images in ``[-1, 1]``);
* **global conditioning** (Zero123's CLIP embedding + ΔR, here learned from scratch): the timestep
  embedding, an MLP of ``ΔR = (Δpolar, sin Δaz, cos Δaz, Δradius)`` and a pooled CNN embedding of the
  reference are summed and modulate every residual block (FiLM: ``h = norm(h)(1 + γ) + β``);
* self-attention at the coarse levels, so a view change can move content across the image;
* optionally a pixel-(un)shuffle stem (``patch``) with a thin full-resolution stem and FiLM head, so
  a 64² prior costs about as much as a 16² UNet;
* classifier-free guidance: training drops the reference (image, ``has_ref`` flag, ΔR and the pooled
  embedding all zeroed) with probability ``p_uncond`` (10%); the unconditional rows of an SDS step do
  the same.

``Δradius`` is relative (``r_novel / r_ref - 1``, :attr:`OwnPrior.radius_mode` = ``"relative"``), so one
prior serves bodies (3.2 m cameras) and hands (0.5 m).

Checkpoint (one ``torch.save`` file, written atomically by :func:`save_checkpoint`)::

    {"format": "havefun-own-prior", "version": 1, "model_config": {...}, "state_dict": {...},
     "ema_state_dict": {...} | None, "metadata": {...training config, data, losses, timings...}}
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import torch
import torch.nn.functional as F
from torch import nn

from havefun.guidance.base import GraphedForward, _check_sds_args, autocast_dtype, score_distillation, to_bchw
from havefun.io.atomic import atomic_path

__all__ = [
    "OwnPriorConfig",
    "OwnPriorUNet",
    "OwnCond",
    "OwnPrior",
    "cosine_alphas_cumprod",
    "ddim_timesteps",
    "save_checkpoint",
    "load_checkpoint",
    "CHECKPOINT_FORMAT",
]

CHECKPOINT_FORMAT = "havefun-own-prior"


def cosine_alphas_cumprod(num_timesteps: int = 1000, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """``ᾱ_t`` for ``t = 0..T-1`` of the cosine schedule (``ᾱ(u) = cos²((u + s)/(1 + s) · π/2)``,
    betas clipped at ``max_beta``), float64 ``[T]``; index ``t`` is the noise level after ``t + 1`` steps."""
    T = int(num_timesteps)
    u = torch.arange(T + 1, dtype=torch.float64) / T
    f = torch.cos((u + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=max_beta)
    return torch.cumprod(1 - betas, dim=0)


def ddim_timesteps(num_train_timesteps: int, steps: int) -> torch.Tensor:
    """``steps`` decreasing timesteps from ``T-1`` to 0 (evenly spaced), int64."""
    if not (1 <= steps <= num_train_timesteps):
        raise ValueError(f"ddim_timesteps(): steps must be in [1, {num_train_timesteps}], got {steps}")
    return torch.linspace(num_train_timesteps - 1, 0, steps).round().long()


@dataclass
class OwnPriorConfig:
    """Architecture of :class:`OwnPriorUNet` (stored in the checkpoint).

    Attributes:
        resolution: square image size (pixels); a multiple of ``2^(len(channel_mults) - 1)``.
        base_channels: channels of the first level; level ``i`` has ``base × channel_mults[i]``.
        num_res_blocks: residual blocks per level (the decoder has one more, as in DDPM).
        attn_resolutions: feature-map sizes (pixels) with a self-attention block.
        emb_dim: width of the conditioning embedding (timestep + ΔR + pooled reference).
        dropout: inside the residual blocks.
        num_timesteps: ``T`` of the cosine schedule.
        heads: attention heads.
        patch: pixel-(un)shuffle factor: the UNet runs at ``resolution / patch`` (``patch = 4`` makes a
            64² prior cost about as much as a 16² one). With ``patch > 1`` a thin full-resolution stem
            (``stem_channels``, one 3×3 conv) feeds the pixel-unshuffle and is concatenated again before
            a full-resolution FiLM residual block and the output conv, so fine detail of ``x_t`` and the
            reference is not lost and the full-resolution path gets the timestep-dependent gain that
            low-noise prediction needs.
        stem_channels: width of that full-resolution stem / head.
        prediction: what the network outputs: ``"eps"`` (ε) or ``"v"`` (``v = √ᾱ ε − √(1−ᾱ) x_0``,
            Salimans & Ho 2022). Either way :meth:`OwnPrior.predict_eps` gives SDS the noise estimate
            ``ε̂`` (for v: ``ε̂ = √ᾱ v̂ + √(1−ᾱ) x_t``); v-prediction keeps ``x̂_0`` well conditioned at high
            noise, which a briefly trained model needs for sampling (an ε error δ becomes an ``x̂_0``
            error ``δ √(1−ᾱ)/√ᾱ``: ×6 at t = 900 of the cosine schedule).
    """

    resolution: int = 64
    base_channels: int = 32
    channel_mults: Sequence[int] = (1, 2, 2, 4)
    num_res_blocks: int = 1
    attn_resolutions: Sequence[int] = (8, 16)
    emb_dim: int = 128
    dropout: float = 0.0
    num_timesteps: int = 1000
    heads: int = 4
    patch: int = 1
    stem_channels: int = 16
    prediction: str = "eps"

    def __post_init__(self) -> None:
        self.channel_mults = tuple(int(m) for m in self.channel_mults)
        self.attn_resolutions = tuple(int(r) for r in self.attn_resolutions)
        if self.prediction not in ("eps", "v"):
            raise ValueError(f"OwnPriorConfig: prediction must be 'eps' or 'v', got {self.prediction!r}")
        if int(self.patch) not in (1, 2, 4):
            raise ValueError(f"OwnPriorConfig: patch must be 1, 2 or 4, got {self.patch}")
        down = 2 ** (len(self.channel_mults) - 1) * int(self.patch)
        if self.resolution < 8 or self.resolution % down:
            raise ValueError(f"OwnPriorConfig: resolution must be >= 8 and a multiple of {down}, got {self.resolution}")
        if self.base_channels < 8 or self.base_channels % 8:
            raise ValueError(f"OwnPriorConfig: base_channels must be a positive multiple of 8, got {self.base_channels}")
        if not self.channel_mults or min(self.channel_mults) < 1:
            raise ValueError(f"OwnPriorConfig: channel_mults must be positive ints, got {self.channel_mults}")


def _groups(c: int) -> int:
    for g in (32, 16, 8, 4, 2, 1):
        if c % g == 0 and c // g >= 2:
            return g
    return 1


def _zero(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        nn.init.zeros_(p)
    return module


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, emb_dim: int, dropout: float):
        super().__init__()
        self.norm1 = nn.GroupNorm(_groups(cin), cin)
        self.conv1 = nn.Conv2d(cin, cout, 3, padding=1)
        self.film = nn.Linear(emb_dim, 2 * cout)
        self.norm2 = nn.GroupNorm(_groups(cout), cout)
        self.drop = nn.Dropout(dropout)
        self.conv2 = _zero(nn.Conv2d(cout, cout, 3, padding=1))
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        gamma, beta = self.film(F.silu(emb))[:, :, None, None].chunk(2, dim=1)
        h = self.norm2(h) * (1 + gamma) + beta
        h = self.conv2(self.drop(F.silu(h)))
        return self.skip(x) + h


class _Attn(nn.Module):
    def __init__(self, c: int, heads: int):
        super().__init__()
        self.heads = heads if c % heads == 0 else 1
        self.norm = nn.GroupNorm(_groups(c), c)
        self.qkv = nn.Conv2d(c, 3 * c, 1)
        self.proj = _zero(nn.Conv2d(c, c, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape
        q, k, v = self.qkv(self.norm(x)).reshape(B, 3, self.heads, C // self.heads, H * W).transpose(-1, -2).unbind(1)
        o = F.scaled_dot_product_attention(q, k, v)  # [B, heads, HW, C/heads]
        return x + self.proj(o.transpose(-1, -2).reshape(B, C, H, W))


class _Level(nn.Module):
    def __init__(self, blocks: list, attns: list):
        super().__init__()
        self.blocks = nn.ModuleList(blocks)
        self.attns = nn.ModuleList(attns)


def _timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(a), torch.sin(a)], dim=-1)


class OwnPriorUNet(nn.Module):
    """``ε̂`` or ``v̂`` (``cfg.prediction``) ``= net(x_t, t, ref, delta_view, has_ref)``.

    Shapes: ``x_t``, ``ref`` float ``[B, 3, R, R]`` in ``[-1, 1]`` (R = ``cfg.resolution``), ``t`` int64
    ``[B]`` in ``[0, T)``, ``delta_view [B, 4]``, ``has_ref [B]`` (1 = conditional, 0 = unconditional:
    the caller zeroes ``ref`` and ``delta_view`` too). Returns ``ε̂ [B, 3, R, R]``.
    """

    def __init__(self, cfg: OwnPriorConfig):
        super().__init__()
        self.cfg = cfg
        C, E = cfg.base_channels, cfg.emb_dim
        self.time_mlp = nn.Sequential(nn.Linear(C, E), nn.SiLU(), nn.Linear(E, E))
        self.view_mlp = nn.Sequential(nn.Linear(4, E), nn.SiLU(), nn.Linear(E, E))
        self.ref_enc = nn.Sequential(
            nn.Conv2d(3, C, 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(C, 2 * C, 3, stride=2, padding=1), nn.SiLU(),
            nn.Conv2d(2 * C, 2 * C, 3, stride=2, padding=1), nn.SiLU(),
        )
        self.ref_proj = nn.Linear(2 * C, E)
        P = int(cfg.patch)
        S = int(cfg.stem_channels)
        if P > 1:
            self.stem = nn.Conv2d(7, S, 3, padding=1)
            self.conv_in = nn.Conv2d(S * P * P, C, 1)
        else:
            self.conv_in = nn.Conv2d(7, C, 3, padding=1)
        chans = [C * m for m in cfg.channel_mults]
        res = cfg.resolution // P
        self.down, self.downsample = nn.ModuleList(), nn.ModuleList()
        skips = [C]
        cur = C
        for i, ch in enumerate(chans):
            blocks, attns = [], []
            for _ in range(cfg.num_res_blocks):
                blocks.append(_ResBlock(cur, ch, E, cfg.dropout))
                attns.append(_Attn(ch, cfg.heads) if res in cfg.attn_resolutions else nn.Identity())
                cur = ch
                skips.append(cur)
            self.down.append(_Level(blocks, attns))
            if i < len(chans) - 1:
                self.downsample.append(nn.Conv2d(cur, cur, 3, stride=2, padding=1))
                skips.append(cur)
                res //= 2
        self.mid1 = _ResBlock(cur, cur, E, cfg.dropout)
        self.mid_attn = _Attn(cur, cfg.heads)
        self.mid2 = _ResBlock(cur, cur, E, cfg.dropout)
        self.up, self.upsample = nn.ModuleList(), nn.ModuleList()
        for i, ch in reversed(list(enumerate(chans))):
            blocks, attns = [], []
            for _ in range(cfg.num_res_blocks + 1):
                blocks.append(_ResBlock(cur + skips.pop(), ch, E, cfg.dropout))
                attns.append(_Attn(ch, cfg.heads) if res in cfg.attn_resolutions else nn.Identity())
                cur = ch
            self.up.append(_Level(blocks, attns))
            if i > 0:
                self.upsample.append(nn.Conv2d(cur, cur, 3, padding=1))
                res *= 2
        self.norm_out = nn.GroupNorm(_groups(cur), cur)
        if P > 1:
            self.head_up = nn.Conv2d(cur, S * P * P, 1)
            self.head_mid = _ResBlock(2 * S, S, E, 0.0)  # FiLM: the full-res path needs the t-dependent gain
            self.head_norm = nn.GroupNorm(_groups(S), S)
            self.conv_out = _zero(nn.Conv2d(S, 3, 3, padding=1))
        else:
            self.conv_out = _zero(nn.Conv2d(cur, 3, 3, padding=1))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, ref: torch.Tensor, delta_view: torch.Tensor,
                has_ref: torch.Tensor) -> torch.Tensor:
        flag = has_ref.to(x_t.dtype).view(-1, 1)
        emb = self.time_mlp(_timestep_embedding(t, self.cfg.base_channels).to(x_t.dtype))
        emb = emb + flag * (self.view_mlp(delta_view.to(x_t.dtype)) + self.ref_proj(self.ref_enc(ref).mean(dim=(2, 3))))
        h = torch.cat([x_t, ref, flag[:, :, None, None].expand(-1, 1, *x_t.shape[2:])], dim=1)
        P = int(self.cfg.patch)
        if P > 1:
            stem = F.silu(self.stem(h))
            h = self.conv_in(F.pixel_unshuffle(stem, P))
        else:
            h = self.conv_in(h)
        hs = [h]
        for i, level in enumerate(self.down):
            for blk, attn in zip(level.blocks, level.attns):
                h = attn(blk(h, emb))
                hs.append(h)
            if i < len(self.downsample):
                h = self.downsample[i](h)
                hs.append(h)
        h = self.mid2(self.mid_attn(self.mid1(h, emb)), emb)
        for i, level in enumerate(self.up):
            for blk, attn in zip(level.blocks, level.attns):
                h = attn(blk(torch.cat([h, hs.pop()], dim=1), emb))
            if i < len(self.upsample):
                h = self.upsample[i](F.interpolate(h, scale_factor=2.0, mode="nearest"))
        h = F.silu(self.norm_out(h))
        if P > 1:
            u = F.pixel_shuffle(self.head_up(h), P)
            return self.conv_out(F.silu(self.head_norm(self.head_mid(torch.cat([u, stem], dim=1), emb))))
        return self.conv_out(h)


# ------------------------------------------------------------------------------------------ checkpoint
def save_checkpoint(path: Union[str, Path], net: OwnPriorUNet, ema: Optional[dict] = None,
                    metadata: Optional[dict] = None) -> Path:
    """Write ``net`` (+ EMA weights, + metadata) to ``path`` atomically (temp file + rename)."""
    path = Path(path)
    obj = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "model_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(net.cfg).items()},
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "ema_state_dict": None if ema is None else {k: v.detach().cpu() for k, v in ema.items()},
        "metadata": metadata or {},
    }
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return path


def train_hint(path, kind: Optional[str] = None) -> str:
    """The command that trains a prior checkpoint at ``path`` (for ``kind``; both kinds when None)."""
    return f"python -m havefun.guidance.train_prior kind={kind or 'body|hand'} out={path}"


def load_checkpoint(path: Union[str, Path], use_ema: bool = True, kind: Optional[str] = None) -> tuple[OwnPriorUNet, dict]:
    """``(net, metadata)`` from a checkpoint file (EMA weights when present and ``use_ema``), on the CPU.

    Raises:
        FileNotFoundError: no such file; ValueError: not a readable checkpoint of this prior. Both
            messages name the file and the command that trains one (for ``kind``, when given).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"OwnPrior: checkpoint file {str(p)!r} does not exist (train one: {train_hint(p, kind)})")
    try:
        obj = torch.load(str(p), map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - UnpicklingError, EOFError, RuntimeError of a truncated zip...
        why = " ".join(str(e).split())[:160] or type(e).__name__
        raise ValueError(f"OwnPrior: {str(p)!r} is not a readable checkpoint ({type(e).__name__}: {why}); "
                         f"train one: {train_hint(p, kind)}") from None
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"OwnPrior: {str(p)!r} is not a {CHECKPOINT_FORMAT} checkpoint (train one: {train_hint(p, kind)})")
    net = OwnPriorUNet(OwnPriorConfig(**obj["model_config"]))
    sd = obj["ema_state_dict"] if (use_ema and obj.get("ema_state_dict")) else obj["state_dict"]
    net.load_state_dict(sd)
    return net.eval(), dict(obj.get("metadata") or {})


# ------------------------------------------------------------------------------------------ prior
@dataclass
class OwnCond:
    """Encoded references: ``ref [N, 3, R, R]`` in ``[-1, 1]`` at the prior's resolution."""

    ref: torch.Tensor

    def __len__(self) -> int:
        return self.ref.shape[0]

    def __getitem__(self, idx) -> "OwnCond":
        if not isinstance(idx, slice):
            idx = torch.as_tensor(idx, dtype=torch.long, device=self.ref.device).reshape(-1)
        return OwnCond(self.ref[idx])


class OwnPrior(nn.Module):
    """:class:`~havefun.guidance.base.ViewConditionedPrior` over :class:`OwnPriorUNet` (image-space SDS).

    Args:
        net: the trained network (frozen here).
        precision: ``"auto"`` (fp16 autocast on CUDA), ``"fp32"``, ``"fp16"``, ``"bf16"``.
        weighting, grad_clip: defaults for :meth:`sds`.
        cuda_graph: replay the network forward from a CUDA graph (CUDA only).
        metadata: the checkpoint's training metadata.
    """

    radius_mode = "relative"

    def __init__(self, net: OwnPriorUNet, *, precision: str = "auto", weighting: str = "sds",
                 grad_clip: Optional[float] = None, cuda_graph: bool = False, metadata: Optional[dict] = None):
        super().__init__()
        self.net = net.eval()
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.register_buffer("alphas_cumprod", cosine_alphas_cumprod(net.cfg.num_timesteps).float(), persistent=False)
        self.resolution = int(net.cfg.resolution)
        self.num_train_timesteps = int(net.cfg.num_timesteps)
        self.precision = precision
        self.weighting = weighting
        self.grad_clip = grad_clip
        self.metadata = metadata or {}
        self.prediction = net.cfg.prediction
        self._graphed = GraphedForward(self._forward) if cuda_graph else None

    @classmethod
    def from_checkpoint(cls, path: Union[str, Path], device: Union[str, torch.device] = "cpu", use_ema: bool = True,
                        kind: Optional[str] = None, **kw) -> "OwnPrior":
        net, meta = load_checkpoint(path, use_ema=use_ema, kind=kind)
        return cls(net, metadata=meta, **kw).to(device)

    @property
    def device(self) -> torch.device:
        return self.alphas_cumprod.device

    def _forward(self, x_t, t, ref, dv, has_ref) -> torch.Tensor:
        dt = autocast_dtype(self.precision, x_t.device)
        # cache_enabled=False: safe under CUDA-graph capture (frozen weights are never cached anyway)
        with torch.autocast(device_type="cuda", dtype=dt, cache_enabled=False) if dt is not None else torch.autocast(x_t.device.type, enabled=False):
            return self.net(x_t, t, ref, dv, has_ref)

    def predict_eps(self, x_t: torch.Tensor, t: torch.Tensor, cond: OwnCond, delta_view: torch.Tensor,
                    cfg: bool) -> torch.Tensor:
        """``ε̂`` for ``x_t [B, 3, R, R]``: with ``cfg`` ``B = 2N`` (rows ``:N`` unconditional), else ``B = N``."""
        return self.eps_x0(x_t, t, self.raw_output(x_t, t, cond, delta_view, cfg))[0]

    def eps_x0(self, x_t: torch.Tensor, t: torch.Tensor, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(ε̂, x̂_0)`` from the network output ``out`` (ε or v) at ``x_t``, ``t [B]``, each in its stable form."""
        a = self.alphas_cumprod[t.to(self.device)].view(-1, 1, 1, 1)
        sa, s1a = a.sqrt(), (1 - a).sqrt()
        if self.prediction == "v":
            return sa * out + s1a * x_t, sa * x_t - s1a * out
        return out, (x_t - s1a * out) / sa

    def raw_output(self, x_t: torch.Tensor, t: torch.Tensor, cond: OwnCond, delta_view: torch.Tensor,
                   cfg: bool) -> torch.Tensor:
        """The network output (ε̂ or v̂) for ``x_t [B, 3, R, R]`` (rows as :meth:`predict_eps`), fp32."""
        ref = cond.ref.to(x_t.device)
        dv = delta_view.to(x_t.device, torch.float32)
        ones = torch.ones(ref.shape[0], device=x_t.device)
        if cfg:
            ref = torch.cat([torch.zeros_like(ref), ref])
            dv = torch.cat([torch.zeros_like(dv), dv])
            ones = torch.cat([torch.zeros_like(ones), ones])
        fwd = self._graphed if self._graphed is not None else self._forward
        return fwd(x_t, t, ref, dv, ones).float()

    @torch.no_grad()
    def encode_reference(self, ref_rgb: torch.Tensor) -> OwnCond:
        """References ``[N, H, W, 3]`` in ``[0, 1]`` → :class:`OwnCond` at the prior's resolution."""
        return OwnCond(to_bchw(ref_rgb.to(self.device), self.resolution, "OwnPrior.encode_reference()", "ref_rgb").contiguous())

    def sds(self, render_rgb: torch.Tensor, cond: OwnCond, delta_view: torch.Tensor,
            t_range: tuple[float, float] = (0.02, 0.98), guidance_scale: float = 3.0,
            generator: Optional[torch.Generator] = None, **kw) -> dict:
        """Image-space SDS for ``N`` renders ``[N, H, W, 3]`` in ``[0, 1]`` (resized to the prior's
        resolution, mapped to ``[-1, 1]``); one network call of batch ``2N``. See
        :meth:`havefun.guidance.zero123.Zero123Prior.sds` for the arguments and the returned dict."""
        _check_sds_args(render_rgb, len(cond), delta_view, "OwnPrior.sds()")
        z = to_bchw(render_rgb.to(self.device), self.resolution, "OwnPrior.sds()")
        return score_distillation(
            z, lambda x, t, cfg: self.predict_eps(x, t, cond, delta_view, cfg), self.alphas_cumprod,
            t_range=t_range, guidance_scale=guidance_scale, weighting=kw.pop("weighting", self.weighting),
            grad_clip=kw.pop("grad_clip", self.grad_clip), generator=generator, **kw,
        )

    @torch.no_grad()
    def sample(self, cond: OwnCond, delta_view: torch.Tensor, steps: int = 50, guidance_scale: float = 1.0,
               generator: Optional[torch.Generator] = None, eta: float = 0.0) -> torch.Tensor:
        """DDIM novel views ``[N, R, R, 3]`` in ``[0, 1]`` of the references in ``cond`` at ``delta_view [N, 4]``."""
        N = len(cond)
        if delta_view.shape != (N, 4):
            raise ValueError(f"OwnPrior.sample(): delta_view must be [{N}, 4], got {tuple(delta_view.shape)}")
        R = self.resolution
        gdev = generator.device if generator is not None else torch.device("cpu")
        x = torch.randn((N, 3, R, R), generator=generator, device=gdev).to(self.device)
        a = self.alphas_cumprod
        ts = ddim_timesteps(self.num_train_timesteps, steps).to(self.device)
        for i, t in enumerate(ts):
            tt = t.expand(N)
            if guidance_scale == 1.0:
                out = self.raw_output(x, tt, cond, delta_view, False)
            else:
                ou, oc = self.raw_output(torch.cat([x, x]), torch.cat([tt, tt]), cond, delta_view, True).chunk(2)
                out = ou + guidance_scale * (oc - ou)  # linear in the output, so the same in ε or v
            a_t = a[t]
            a_prev = a[ts[i + 1]] if i + 1 < len(ts) else torch.ones((), device=self.device)
            x0 = self.eps_x0(x, tt, out)[1].clamp(-1, 1)
            eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()  # consistent with the clipped x0
            sigma = eta * ((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)).clamp_min(0).sqrt()
            x = a_prev.sqrt() * x0 + (1 - a_prev - sigma ** 2).clamp_min(0).sqrt() * eps
            if eta > 0 and i + 1 < len(ts):
                x = x + sigma * torch.randn(x.shape, generator=generator, device=gdev).to(self.device)
        return ((x.clamp(-1, 1) + 1) / 2).permute(0, 2, 3, 1).contiguous()
