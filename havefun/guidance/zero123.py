"""Zero123 / Zero123-XL as the view-conditioned prior, from a local checkpoint in the diffusers layout.

Expected folder (the layout of the community conversions ``kxic/zero123-xl``,
``bennyguo/zero123-xl-diffusers``, ``ashawkey/zero123-xl-diffusers``, written by diffusers'
``scripts/convert_zero123_to_diffusers.py``; see docs/GUIDANCE.md)::

    CKPT/
      unet/              config.json + diffusion_pytorch_model.{safetensors,bin}   UNet2DConditionModel, in_channels 8
      vae/               config.json + diffusion_pytorch_model.{safetensors,bin}   AutoencoderKL
      image_encoder/     config.json + model.safetensors | pytorch_model.bin      CLIPVisionModelWithProjection
      cc_projection/     diffusion_pytorch_model.{safetensors,bin} (+ config.json) Linear(768 + 4 -> 768), keys projection.*
      scheduler/         scheduler_config.json                                      DDIMScheduler (scaled_linear 0.00085..0.012)
      feature_extractor/ preprocessor_config.json   (optional: CLIP size / mean / std; OpenAI's constants otherwise)

Conditioning (as Zero123's ``ldm`` code and the diffusers ``Zero1to3StableDiffusionPipeline``):

* cross-attention context ``c = cc_projection(cat(CLIP_image_embeds(ref) [N,1,768], ΔR [N,1,4]))``;
  CLIP input = the reference in ``[-1, 1]`` resized (bicubic, align_corners) to the encoder's size, mapped
  back to ``[0, 1]`` and normalised with CLIP's mean / std;
* concat input ``cat(z_t, vae.encode(ref).latent_dist.mode())`` — the reference latent is **not**
  multiplied by the VAE scaling factor (Zero123's ``encode_first_stage(...).mode()``; the diffusers
  pipeline carries the same note), whereas the noised render latent **is**
  (``vae.encode(render).latent_dist.sample() × 0.18215``, ``get_first_stage_encoding`` in ``ldm``);
* unconditional rows for classifier-free guidance: the context is zeroed *after* the projection
  and the concat latent is zeroed (threestudio's ``zero123_guidance.py``).

Framing and camera units (Zero123's ``ldm/util.py`` ``load_and_preprocess`` and its Objaverse renders):

* the reference is **re-centred and scaled** as Zero123 expects (:func:`recenter_reference`, when
  ``encode_reference`` gets the masks): the foreground's bounding box is centred and its longer side
  scaled to :data:`ZERO123_FOREGROUND` = 200/256 of a 256² frame, on a white background. The
  magnification ``frame_scale`` (per reference) is kept in the cond, so the novel views of that
  reference are rendered with the same framing (focal length × ``frame_scale``, camera aimed at the
  subject's centre; :class:`havefun.guidance.driver.SDSDriver`);
* ``Δradius`` is in Zero123's units, not metres: Zero123 was trained on objects normalised to a unit
  box, seen from 1.5–2.2 units with a 49.1° field of view (Blender lens 35 mm on a 32 mm sensor). A
  unit object fills 200/256 of that frame at :data:`ZERO123_REF_RADIUS` ≈ 1.40 units, which is
  therefore the re-centred reference's distance; a novel camera at ``r_novel`` metres is at
  ``1.40 · r_novel / r_ref`` units, so ``Δradius = 1.40 · (r_novel / r_ref − 1)``
  (:attr:`Zero123Prior.radius_mode` ``"relative"``, :attr:`Zero123Prior.radius_unit` 1.40).

``diffusers`` and ``transformers`` are imported lazily (only this backend needs them).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import torch
import torch.nn.functional as F
from torch import nn

from havefun.guidance.base import GraphedForward, _check_sds_args, autocast_dtype, score_distillation, to_bchw, to_device_async

__all__ = [
    "Zero123Cond",
    "Zero123Prior",
    "check_zero123_layout",
    "build_random_zero123",
    "save_zero123_layout",
    "ZERO123_SUBFOLDERS",
    "CLIP_MEAN",
    "CLIP_STD",
    "ZERO123_FOREGROUND",
    "ZERO123_FOV_DEG",
    "ZERO123_REF_RADIUS",
    "recenter_reference",
]

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

#: the foreground's longer side as a fraction of the frame (Zero123's preprocessing: fitted into 200 px of 256)
ZERO123_FOREGROUND = 200.0 / 256.0
#: the field of view of Zero123's Objaverse renders (Blender: lens 35 mm, sensor width 32 mm)
ZERO123_FOV_DEG = 2.0 * math.degrees(math.atan(16.0 / 35.0))
#: the camera distance (Zero123 units: the object normalised to a unit box) at which a unit object
#: fills ZERO123_FOREGROUND of the frame: the distance a re-centred reference corresponds to
ZERO123_REF_RADIUS = 1.0 / (2.0 * ZERO123_FOREGROUND * math.tan(math.radians(ZERO123_FOV_DEG) / 2.0))

# subfolder -> (required, [alternatives of the files it must hold, each alternative a tuple of names])
ZERO123_SUBFOLDERS = {
    "unet": (True, [("config.json",)], ["diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin",
                                         "diffusion_pytorch_model.fp16.safetensors", "diffusion_pytorch_model.fp16.bin"]),
    "vae": (True, [("config.json",)], ["diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin",
                                        "diffusion_pytorch_model.fp16.safetensors", "diffusion_pytorch_model.fp16.bin"]),
    "image_encoder": (True, [("config.json",)], ["model.safetensors", "pytorch_model.bin",
                                                  "model.fp16.safetensors", "pytorch_model.fp16.bin"]),
    "cc_projection": (True, [], ["diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin",
                                 "diffusion_pytorch_model.fp16.safetensors", "diffusion_pytorch_model.fp16.bin"]),
    "scheduler": (True, [("scheduler_config.json",)], []),
    "feature_extractor": (False, [("preprocessor_config.json",)], []),
}


def check_zero123_layout(path: Union[str, Path]) -> dict[str, Optional[Path]]:
    """Check a Zero123 checkpoint folder; return ``{subfolder: weights file or folder}``.

    Raises ``FileNotFoundError`` naming the first missing folder / subfolder / file and the
    expected layout (docs/GUIDANCE.md).
    """
    root = Path(path)
    hint = "see docs/GUIDANCE.md for the expected diffusers layout and how to convert zero123-xl.ckpt"
    if not root.is_dir():
        raise FileNotFoundError(f"Zero123Prior: checkpoint folder {str(root)!r} does not exist ({hint})")
    found: dict[str, Optional[Path]] = {}
    for sub, (required, needed, weights) in ZERO123_SUBFOLDERS.items():
        d = root / sub
        missing = None if d.is_dir() else f"subfolder '{sub}/'"
        if missing is None:
            for names in needed:
                if not any((d / n).is_file() for n in names):
                    missing = f"file '{sub}/{names[0]}'"
                    break
        if missing is None and weights:
            w = next((d / n for n in weights if (d / n).is_file()), None)
            if w is None:
                missing = f"weights in '{sub}/' (one of {weights})"
        if missing is not None:
            if required:
                raise FileNotFoundError(f"Zero123Prior: checkpoint {str(root)!r} has no {missing} ({hint})")
            found[sub] = None
            continue
        found[sub] = w if weights else d
    return found


def _load_state(file: Path) -> dict[str, torch.Tensor]:
    if file.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(file))
    return torch.load(str(file), map_location="cpu", weights_only=True)


def _load_cc_projection(file: Path) -> nn.Linear:
    sd = _load_state(file)
    for prefix in ("projection.", "cc_projection.", ""):
        if prefix + "weight" in sd:
            w = sd[prefix + "weight"]
            b = sd.get(prefix + "bias")
            break
    else:
        raise ValueError(f"Zero123Prior: {file} holds no projection.weight (keys: {sorted(sd)[:8]})")
    if w.ndim != 2:
        raise ValueError(f"Zero123Prior: cc_projection weight must be 2-D [out, in], got {tuple(w.shape)} in {file}")
    lin = nn.Linear(w.shape[1], w.shape[0], bias=b is not None)
    with torch.no_grad():
        lin.weight.copy_(w.float())
        if b is not None:
            lin.bias.copy_(b.float())
    return lin


def recenter_reference(rgb: torch.Tensor, mask: torch.Tensor, size: int = 256,
                       fraction: float = ZERO123_FOREGROUND, threshold: float = 0.5) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame references as Zero123 expects: ``(out [N, size, size, 3], frame_scale [N])``.

    ``rgb [N, H, W, 3]`` in ``[0, 1]`` (square), ``mask [N, H, W(, 1)]`` in ``[0, 1]``. The bounding box of
    ``mask > threshold`` is centred and its longer side scaled to ``fraction · size``; the subject is
    composited on white (``rgb · m + 1 − m``, resampled premultiplied). ``frame_scale = fraction · W / L``
    (``L`` the box's longer side in pixels): how much larger the subject appears, relative to the frame,
    than in the input; 1 for an image with an empty mask (left as it is).
    """
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.shape[1] != rgb.shape[2]:
        raise ValueError(f"recenter_reference(): rgb must be square [N, H, W, 3], got {tuple(rgb.shape)}")
    m = mask[..., 0] if mask.ndim == 4 else mask
    if m.shape != rgb.shape[:3]:
        raise ValueError(f"recenter_reference(): mask must be [N, H, W(, 1)] like rgb {tuple(rgb.shape[:3])}, got {tuple(mask.shape)}")
    N, H, W = m.shape
    fg = m > threshold
    ys = torch.arange(H, device=m.device, dtype=torch.float32)
    xs = torch.arange(W, device=m.device, dtype=torch.float32)
    big = float(max(H, W)) * 4
    rows, cols = fg.any(2), fg.any(1)  # [N, H], [N, W]
    y0 = torch.where(rows, ys, big).amin(1)
    y1 = torch.where(rows, ys, -big).amax(1) + 1
    x0 = torch.where(cols, xs, big).amin(1)
    x1 = torch.where(cols, xs, -big).amax(1) + 1
    empty = ~rows.any(1)
    L = torch.maximum(x1 - x0, y1 - y0)
    cx = torch.where(empty, W / 2.0, (x0 + x1) / 2)
    cy = torch.where(empty, H / 2.0, (y0 + y1) / 2)
    half = torch.where(empty, W / 2.0, L / (2.0 * fraction))  # source half-width shown by the output (pixels)
    scale = (W / 2.0) / half
    # output normalised coords u in [-1, 1] -> source normalised coords (align_corners=False)
    theta = torch.zeros(N, 2, 3, device=m.device, dtype=torch.float32)
    theta[:, 0, 0] = half / (W / 2.0)
    theta[:, 1, 1] = half / (H / 2.0)
    theta[:, 0, 2] = cx / (W / 2.0) - 1.0
    theta[:, 1, 2] = cy / (H / 2.0) - 1.0
    mf = m.float().clamp(0, 1)[:, None]
    src = torch.cat([rgb.permute(0, 3, 1, 2).float() * mf, mf], 1)  # premultiplied
    step = float((half * 2 / size).max())  # source pixels per output pixel
    if step > 1.0:  # shrink first (antialiased), so the resampling does not alias
        s = max(int(round(W / step)), size // 4, 1)
        src = F.interpolate(src, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
    grid = F.affine_grid(theta, (N, 4, size, size), align_corners=False)
    out = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    rgb_out = (out[:, :3] + (1.0 - out[:, 3:4])).clamp(0, 1)
    return rgb_out.permute(0, 2, 3, 1).contiguous(), scale


@dataclass
class Zero123Cond:
    """Encoded references: ``clip_embed [N, 1, D]`` (CLIP image embeds), ``ref_latent [N, 4, h, w]``
    (VAE posterior mode, unscaled) and ``frame_scale [N]`` (the re-centring's magnification, 1 when the
    references were not re-centred; :func:`recenter_reference`). Index it (``cond[idx]``) to pair
    renders with references."""

    clip_embed: torch.Tensor
    ref_latent: torch.Tensor
    frame_scale: Optional[torch.Tensor] = None

    def __len__(self) -> int:
        return self.clip_embed.shape[0]

    def __getitem__(self, idx) -> "Zero123Cond":
        if not isinstance(idx, slice):
            idx = torch.as_tensor(idx, dtype=torch.long, device=self.clip_embed.device).reshape(-1)
        fs = None if self.frame_scale is None else self.frame_scale[idx.to(self.frame_scale.device) if torch.is_tensor(idx) else idx]
        return Zero123Cond(self.clip_embed[idx], self.ref_latent[idx], fs)


class Zero123Prior(nn.Module):
    """Zero123 latent-space SDS (paper Eq. 12). Frozen weights; gradients flow only to the render.

    Args:
        unet: ``UNet2DConditionModel`` with ``in_channels = 2 × latent channels`` (noisy + reference).
        vae: ``AutoencoderKL`` (only the encoder is used).
        image_encoder: ``CLIPVisionModelWithProjection``.
        cc_projection: ``nn.Linear(D + 4, cross_attention_dim)``.
        alphas_cumprod: ``[T]`` float, the training noise schedule (from the scheduler config).
        clip_mean, clip_std: CLIP normalisation; clip_size: the encoder's input size.
        precision: ``"auto"`` (fp16 autocast on CUDA), ``"fp32"``, ``"fp16"``, ``"bf16"``.
        weighting, grad_clip: see :func:`havefun.guidance.base.score_distillation`.
        cuda_graph: replay the UNet forward from a CUDA graph (CUDA only; fixed N per graph).
        latent_sample: encode the render with the posterior sample (threestudio) or its mode.
    """

    radius_mode = "relative"
    reframes_reference = True  # encode_reference(rgb, mask) re-centres and scales as Zero123 expects
    radius_unit = ZERO123_REF_RADIUS  # Δradius = radius_unit · (r_novel / r_ref − 1): Zero123's units (module docstring)

    def __init__(self, unet, vae, image_encoder, cc_projection: nn.Linear, alphas_cumprod: torch.Tensor, *,
                 clip_mean=CLIP_MEAN, clip_std=CLIP_STD, clip_size: Optional[int] = None, precision: str = "auto",
                 weighting: str = "sds", grad_clip: Optional[float] = None, cuda_graph: bool = False,
                 latent_sample: bool = True):
        super().__init__()
        in_ch = int(unet.config.in_channels)
        lat_ch = int(vae.config.latent_channels)
        if in_ch != 2 * lat_ch:
            raise ValueError(f"Zero123Prior: unet.in_channels must be 2 x vae latent channels ({2 * lat_ch}), got {in_ch}")
        embed_dim = int(image_encoder.config.projection_dim)
        ctx_dim = int(unet.config.cross_attention_dim)
        if cc_projection.in_features != embed_dim + 4 or cc_projection.out_features != ctx_dim:
            raise ValueError(
                f"Zero123Prior: cc_projection must map {embed_dim} + 4 -> {ctx_dim}, got "
                f"{cc_projection.in_features} -> {cc_projection.out_features}"
            )
        self.unet, self.vae, self.image_encoder, self.cc_projection = unet, vae, image_encoder, cc_projection
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()
        self.register_buffer("alphas_cumprod", alphas_cumprod.float().clone(), persistent=False)
        self.register_buffer("clip_mean", torch.tensor(clip_mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("clip_std", torch.tensor(clip_std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.clip_size = int(clip_size or image_encoder.config.image_size)
        self.vae_scale = 2 ** (len(vae.config.block_out_channels) - 1)
        self.latent_size = int(unet.config.sample_size)
        self.resolution = self.latent_size * self.vae_scale
        self.scaling_factor = float(vae.config.scaling_factor)
        self.num_train_timesteps = int(alphas_cumprod.shape[0])
        self.precision = precision
        self.weighting = weighting
        self.grad_clip = grad_clip
        self.latent_sample = bool(latent_sample)
        self._graphed = GraphedForward(self._unet_eps) if cuda_graph else None

    # -------------------------------------------------------------------------------- loading
    @classmethod
    def from_pretrained(cls, path: Union[str, Path], device: Union[str, torch.device] = "cpu",
                        weights_dtype: Optional[torch.dtype] = None, **kw) -> "Zero123Prior":
        """Load a checkpoint folder (layout in the module docstring) onto ``device``.

        ``weights_dtype``: None = fp32 on the CPU and the autocast dtype (fp16 / bf16) on CUDA (frozen
        weights are re-cast by autocast at every call otherwise: 1.7 GB of copies per Zero123-XL UNet
        forward); the noise-prediction arithmetic of the SDS step stays in fp32.
        """
        files = check_zero123_layout(path)
        root = Path(path)
        try:
            from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
            from transformers import CLIPVisionModelWithProjection
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("Zero123Prior needs `diffusers` and `transformers`: pip install 'diffusers>=0.30' transformers") from exc
        import importlib.util

        lowmem = {} if importlib.util.find_spec("accelerate") else {"low_cpu_mem_usage": False}
        def variant(sub: str) -> dict:  # weights saved only as the fp16 variant (save_pretrained(variant="fp16"))
            return {"variant": "fp16"} if ".fp16." in files[sub].name else {}

        unet = UNet2DConditionModel.from_pretrained(str(root / "unet"), **lowmem, **variant("unet"))
        vae = AutoencoderKL.from_pretrained(str(root / "vae"), **lowmem, **variant("vae"))
        image_encoder = CLIPVisionModelWithProjection.from_pretrained(str(root / "image_encoder"), **variant("image_encoder"))
        scheduler = DDIMScheduler.from_pretrained(str(root / "scheduler"))
        cc = _load_cc_projection(files["cc_projection"])
        mean, std, size = CLIP_MEAN, CLIP_STD, None
        if files.get("feature_extractor") is not None:
            pc = json.loads((root / "feature_extractor" / "preprocessor_config.json").read_text())
            mean = tuple(pc.get("image_mean", mean))
            std = tuple(pc.get("image_std", std))
            crop = pc.get("crop_size")
            size = (crop.get("height") if isinstance(crop, dict) else crop) or None
        prior = cls(unet, vae, image_encoder, cc, scheduler.alphas_cumprod, clip_mean=mean, clip_std=std,
                    clip_size=size, **kw)
        return prior.to_device(device, weights_dtype)

    def to_device(self, device: Union[str, torch.device], weights_dtype: Optional[torch.dtype] = None) -> "Zero123Prior":
        """Move to ``device``; cast the networks to ``weights_dtype`` (None: see :meth:`from_pretrained`)."""
        device = torch.device(device)
        self.to(device)
        dt = weights_dtype if weights_dtype is not None else (autocast_dtype(self.precision, device) or torch.float32)
        for m in (self.unet, self.vae, self.image_encoder):  # cc_projection stays fp32 (tiny)
            if self._dtype(m) != dt:
                m.to(dtype=dt)
        return self

    @property
    def device(self) -> torch.device:
        return self.alphas_cumprod.device

    def _autocast(self):
        dt = autocast_dtype(self.precision, self.device)
        if dt is None:
            return torch.autocast(device_type=self.device.type, enabled=False)
        return torch.autocast(device_type="cuda", dtype=dt, cache_enabled=False)  # CUDA-graph safe

    # -------------------------------------------------------------------------------- encoders
    @torch.no_grad()
    def encode_reference(self, ref_rgb: torch.Tensor, mask: Optional[torch.Tensor] = None) -> Zero123Cond:
        """CLIP embeddings and VAE latents of the references ``[N, H, W, 3]`` in ``[0, 1]`` (once per run).

        With ``mask [N, H, W(, 1)]`` the references are first re-centred and scaled as Zero123 expects
        (:func:`recenter_reference`; ``cond.frame_scale`` says by how much); without, they are used as given.
        """
        frame_scale = torch.ones(ref_rgb.shape[0]) if isinstance(ref_rgb, torch.Tensor) and ref_rgb.ndim == 4 else None
        if mask is not None:
            _check_image(ref_rgb, "Zero123Prior.encode_reference()", "ref_rgb")
            ref_rgb, frame_scale = recenter_reference(ref_rgb.to(self.device), mask.to(self.device), self.resolution)
        x = to_bchw(ref_rgb.to(self.device), self.resolution, "Zero123Prior.encode_reference()", "ref_rgb")
        with self._autocast():
            clip_in = F.interpolate(x, size=(self.clip_size, self.clip_size), mode="bicubic", align_corners=True)
            clip_in = ((clip_in + 1.0) / 2.0 - self.clip_mean) / self.clip_std
            embed = self.image_encoder(pixel_values=clip_in.to(self._dtype(self.image_encoder))).image_embeds
            lat = self.vae.encode(x.to(self._dtype(self.vae))).latent_dist.mode()
        return Zero123Cond(clip_embed=embed.float()[:, None, :], ref_latent=lat.float(),
                           frame_scale=frame_scale.float().cpu() if frame_scale is not None else None)

    @staticmethod
    def _dtype(module: nn.Module) -> torch.dtype:
        return next(module.parameters()).dtype

    def encode_images(self, rgb: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Scaled VAE latents ``[N, 4, h, w]`` of ``rgb [N, H, W, 3]`` in ``[0, 1]``, differentiable."""
        x = to_bchw(rgb, self.resolution, "Zero123Prior.sds()")
        with self._autocast():
            dist = self.vae.encode(x.to(self._dtype(self.vae))).latent_dist
            if self.latent_sample:
                gdev = generator.device if generator is not None else torch.device("cpu")
                eps = to_device_async(torch.randn(dist.mean.shape, generator=generator, device=gdev), dist.mean.device).to(dist.mean.dtype)
                lat = dist.mean + dist.std * eps
            else:
                lat = dist.mode()
        return lat.float() * self.scaling_factor

    def context(self, cond: Zero123Cond, delta_view: torch.Tensor) -> torch.Tensor:
        """Cross-attention context ``[N, 1, ctx]`` = ``cc_projection(cat(clip_embed, ΔR))``."""
        dv = delta_view.to(self.device, torch.float32)[:, None, :]
        return self.cc_projection(torch.cat([cond.clip_embed.to(self.device), dv], dim=-1).to(self.cc_projection.weight.dtype))

    def _unet_eps(self, x_in: torch.Tensor, t_in: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        with self._autocast():
            dt = self._dtype(self.unet)
            return self.unet(x_in.to(dt), t_in, encoder_hidden_states=ctx.to(dt)).sample

    # -------------------------------------------------------------------------------- SDS
    def sds(self, render_rgb: torch.Tensor, cond: Zero123Cond, delta_view: torch.Tensor,
            t_range: tuple[float, float] = (0.02, 0.98), guidance_scale: float = 3.0,
            generator: Optional[torch.Generator] = None, **kw) -> dict:
        """Latent SDS for ``N`` renders ``[N, H, W, 3]`` in ``[0, 1]`` (grad required), ``cond`` of N
        references (``cond[idx]`` to re-pair), ``delta_view [N, 4]`` (:func:`~havefun.guidance.relative_view`).

        One UNet call of batch ``2N`` (``N`` with ``guidance_scale == 1``). Extra keywords go to
        :func:`~havefun.guidance.base.score_distillation` (``t``, ``noise``); ``weighting`` and
        ``grad_clip`` default to the prior's. Returns its dict (``loss``, ``grad_norm``, ``t``, ...).
        """
        _check_sds_args(render_rgb, len(cond), delta_view, "Zero123Prior.sds()")
        z = self.encode_images(render_rgb.to(self.device), generator)
        ctx = self.context(cond, delta_view)
        ref_lat = cond.ref_latent.to(self.device)
        fwd = self._graphed if self._graphed is not None else self._unet_eps

        def predict_eps(z_t_in: torch.Tensor, t_in: torch.Tensor, cfg: bool) -> torch.Tensor:
            if cfg:
                concat = torch.cat([torch.zeros_like(ref_lat), ref_lat])
                c = torch.cat([torch.zeros_like(ctx), ctx])
            else:
                concat, c = ref_lat, ctx
            return fwd(torch.cat([z_t_in, concat], dim=1), t_in, c)

        out = score_distillation(
            z, predict_eps, self.alphas_cumprod, t_range=t_range, guidance_scale=guidance_scale,
            weighting=kw.pop("weighting", self.weighting), grad_clip=kw.pop("grad_clip", self.grad_clip),
            generator=generator, **kw,
        )
        out["latents"] = z.detach()
        return out


def _check_image(rgb, fn: str, arg: str) -> None:
    if not isinstance(rgb, torch.Tensor) or rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise ValueError(f"{fn}: {arg} must be [N, H, W, 3], got {tuple(getattr(rgb, 'shape', ())) or type(rgb).__name__}")


# ------------------------------------------------------------------------------------------ random models
def _cc_projection_module(in_dim: int, out_dim: int):
    """A diffusers ``ModelMixin`` with ``projection = Linear(in_dim, out_dim)`` (saves as the conversions do)."""
    from diffusers.configuration_utils import ConfigMixin, register_to_config
    from diffusers.models.modeling_utils import ModelMixin

    class CCProjection(ModelMixin, ConfigMixin):
        @register_to_config
        def __init__(self, in_channel: int = 772, out_channel: int = 768):
            super().__init__()
            self.projection = nn.Linear(in_channel, out_channel)

        def forward(self, x):
            return self.projection(x)

    return CCProjection(in_channel=in_dim, out_channel=out_dim)


def build_random_zero123(size: str = "tiny", seed: int = 0) -> dict:
    """Randomly initialised Zero123 parts with the real classes: ``size="tiny"`` (tests: 32² images,
    16² latents) or ``"xl"`` (Zero123-XL's architecture: SD 1.x UNet with 8 input channels, the SD VAE,
    CLIP ViT-L/14; for timing only). Returns ``dict(unet, vae, image_encoder, cc_projection, scheduler,
    feature_extractor)``, the last the JSON dict of a ``CLIPImageProcessor`` config."""
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    torch.manual_seed(seed)
    if size == "tiny":
        unet = UNet2DConditionModel(
            sample_size=16, in_channels=8, out_channels=4, layers_per_block=1, block_out_channels=(16, 32),
            down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"), up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
            cross_attention_dim=24, attention_head_dim=4, norm_num_groups=8,
        )
        vae = AutoencoderKL(
            in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(8, 16), layers_per_block=1,
            down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
            norm_num_groups=4, sample_size=32,
        )
        clip_cfg = CLIPVisionConfig(hidden_size=32, intermediate_size=37, num_hidden_layers=2, num_attention_heads=4,
                                    image_size=32, patch_size=8, projection_dim=20)
        clip_size = 32
    elif size == "xl":
        unet = UNet2DConditionModel(
            sample_size=32, in_channels=8, out_channels=4, layers_per_block=2, block_out_channels=(320, 640, 1280, 1280),
            down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
            up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
            cross_attention_dim=768, attention_head_dim=8,
        )
        vae = AutoencoderKL(
            in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(128, 256, 512, 512), layers_per_block=2,
            down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4, sample_size=256,
        )
        clip_cfg = CLIPVisionConfig(hidden_size=1024, intermediate_size=4096, num_hidden_layers=24, num_attention_heads=16,
                                    image_size=224, patch_size=14, projection_dim=768, hidden_act="quick_gelu")
        clip_size = 224
    else:
        raise ValueError(f"build_random_zero123(): size must be 'tiny' or 'xl', got {size!r}")
    image_encoder = CLIPVisionModelWithProjection(clip_cfg)
    cc = _cc_projection_module(clip_cfg.projection_dim + 4, unet.config.cross_attention_dim)
    scheduler = DDIMScheduler(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                              clip_sample=False, set_alpha_to_one=False, steps_offset=1)
    fe = {  # preprocessor_config.json of a CLIPImageProcessor (written as JSON: no torchvision needed)
        "image_processor_type": "CLIPImageProcessor", "do_resize": True, "size": {"shortest_edge": clip_size},
        "resample": 3, "do_center_crop": True, "crop_size": {"height": clip_size, "width": clip_size},
        "do_rescale": True, "rescale_factor": 1 / 255, "do_normalize": True,
        "image_mean": list(CLIP_MEAN), "image_std": list(CLIP_STD), "do_convert_rgb": True,
    }
    return dict(unet=unet, vae=vae, image_encoder=image_encoder, cc_projection=cc, scheduler=scheduler, feature_extractor=fe)


def save_zero123_layout(path: Union[str, Path], parts: dict, safe_serialization: bool = True) -> Path:
    """Write ``parts`` (from :func:`build_random_zero123`, or converted real weights) in the layout
    :meth:`Zero123Prior.from_pretrained` reads. Returns the folder."""
    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    for name in ("unet", "vae", "cc_projection"):
        parts[name].save_pretrained(str(root / name), safe_serialization=safe_serialization)
    parts["image_encoder"].save_pretrained(str(root / "image_encoder"), safe_serialization=safe_serialization)
    parts["scheduler"].save_pretrained(str(root / "scheduler"))
    fe = parts.get("feature_extractor")
    if isinstance(fe, dict):
        (root / "feature_extractor").mkdir(exist_ok=True)
        (root / "feature_extractor" / "preprocessor_config.json").write_text(json.dumps(fe, indent=2))
    elif fe is not None:
        fe.save_pretrained(str(root / "feature_extractor"))
    return root
