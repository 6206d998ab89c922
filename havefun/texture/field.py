"""Texture field C: multi-resolution hash encoding + a small MLP, colour as a function of position.

The avatar queries it at the canonical surface point of each pixel (DESIGN.md, "Texture field").
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from havefun.texture.hashgrid import hash_encode, level_resolutions

try:  # jaxtyping is optional: annotations only
    from jaxtyping import Float
except ImportError:  # pragma: no cover
    Float = None

__all__ = ["TextureField"]


def _as_vec3(v, name: str) -> list[float]:
    t = torch.as_tensor(v, dtype=torch.float64).detach().cpu()
    if t.shape != (3,) or not bool(torch.isfinite(t).all()):
        raise ValueError(f"TextureField(): {name} must be 3 finite numbers, got {v!r}")
    return [float(c) for c in t]


class TextureField(nn.Module):
    """RGB texture field: ``rgb = sigmoid(MLP(hash_encode((p - bbox_min) / (bbox_max - bbox_min))))``.

    Encoding: ``n_levels`` hash-grid levels with geometric resolutions from ``base_res`` to
    ``max_res`` (:func:`~havefun.texture.level_resolutions`), a table of ``2^log2_hashmap_size`` rows
    of ``n_features`` features per level (:func:`~havefun.texture.hash_encode`), initialised uniformly
    in ``±1e-4`` as in Instant-NGP. MLP: ``n_hidden_layers`` hidden layers of width ``hidden`` with
    ReLU, then a linear layer to 3 outputs and a sigmoid; the defaults give the paper's "3-layer MLP
    with hidden 64": ``Linear(L*F, 64) → ReLU → Linear(64, 64) → ReLU → Linear(64, 3) → sigmoid``.

    Args:
        bbox_min, bbox_max: 3 numbers each, the world/canonical box (metres) mapped to ``[0, 1]^3``;
            points outside it are clamped onto it (they take the colour of the nearest box point).
        n_levels, base_res, max_res: the grid levels and their coarsest/finest resolutions.
        log2_hashmap_size: ``T = 2^log2_hashmap_size`` table rows per level.
        n_features: features per level (``F``); the encoding has ``n_levels * n_features`` channels.
        hidden: width of the hidden layers.
        n_hidden_layers: number of hidden layers (``n_hidden_layers + 1`` linear layers in all).
        backend: ``"warp"`` (Warp kernels) or ``"torch"`` (plain-torch reference) for the encoding.

    Attributes:
        config: the constructor arguments as plain Python values; ``TextureField(**config)``
            followed by ``load_state_dict`` rebuilds a checkpointed field.
        resolutions: the per-level grid resolutions (list of ints).
        table: ``nn.Parameter [n_levels, 2^log2_hashmap_size, n_features]`` float32.
        mlp: the ``nn.Sequential`` of linear layers and activations (before the sigmoid).

    The state dict holds ``table``, the MLP weights and the ``bbox_min``/``bbox_max`` buffers.
    """

    def __init__(
        self,
        bbox_min: Sequence[float],
        bbox_max: Sequence[float],
        n_levels: int = 16,
        base_res: int = 16,
        max_res: int = 2048,
        log2_hashmap_size: int = 19,
        n_features: int = 2,
        hidden: int = 64,
        n_hidden_layers: int = 2,
        backend: str = "warp",
    ) -> None:
        super().__init__()
        lo = _as_vec3(bbox_min, "bbox_min")
        hi = _as_vec3(bbox_max, "bbox_max")
        if any(h <= l for l, h in zip(lo, hi)):
            raise ValueError(f"TextureField(): bbox_max must exceed bbox_min on every axis, got {lo} and {hi}")
        for name, v, low in (
            ("n_levels", n_levels, 1),
            ("base_res", base_res, 1),
            ("max_res", max_res, 1),
            ("log2_hashmap_size", log2_hashmap_size, 1),
            ("n_features", n_features, 1),
            ("hidden", hidden, 1),
            ("n_hidden_layers", n_hidden_layers, 0),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"TextureField(): {name} must be an int >= {low}, got {v!r}")
        if log2_hashmap_size > 30:
            raise ValueError(f"TextureField(): log2_hashmap_size must be <= 30, got {log2_hashmap_size}")
        if max_res < base_res:
            raise ValueError(f"TextureField(): max_res must be >= base_res, got {max_res} < {base_res}")
        if backend not in ("warp", "torch"):
            raise ValueError(f"TextureField(): backend must be 'warp' or 'torch', got {backend!r}")

        self.config = dict(
            bbox_min=lo,
            bbox_max=hi,
            n_levels=n_levels,
            base_res=base_res,
            max_res=max_res,
            log2_hashmap_size=log2_hashmap_size,
            n_features=n_features,
            hidden=hidden,
            n_hidden_layers=n_hidden_layers,
            backend=backend,
        )
        self.backend = backend
        self.resolutions = level_resolutions(n_levels, base_res, max_res)
        self.register_buffer("bbox_min", torch.tensor(lo, dtype=torch.float32))
        self.register_buffer("bbox_max", torch.tensor(hi, dtype=torch.float32))
        self.table = nn.Parameter(torch.empty(n_levels, 2**log2_hashmap_size, n_features))
        layers: list[nn.Module] = []
        width = n_levels * n_features
        for _ in range(n_hidden_layers):
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        layers.append(nn.Linear(width, 3))
        self.mlp = nn.Sequential(*layers)
        self.reset_parameters()

    @property
    def n_output_dims(self) -> int:
        """Channels of the encoding (``n_levels * n_features``)."""
        return self.table.shape[0] * self.table.shape[2]

    def reset_parameters(self) -> None:
        """Table uniform in ``±1e-4`` (Instant-NGP); the linear layers get PyTorch's default init."""
        with torch.no_grad():
            self.table.uniform_(-1e-4, 1e-4)
        for m in self.mlp:
            if isinstance(m, nn.Linear):
                m.reset_parameters()

    def _check_points(self, points) -> None:
        if not isinstance(points, torch.Tensor):
            raise TypeError(f"TextureField.forward(): points must be a torch.Tensor, got {type(points).__name__}")
        if points.ndim < 1 or points.shape[-1] != 3 or not points.dtype.is_floating_point:
            raise ValueError(
                f"TextureField.forward(): points must be a float tensor of shape [..., 3], "
                f"got {points.dtype} {tuple(points.shape)}"
            )

    def normalize(self, points: "Float[torch.Tensor, '... 3']") -> "Float[torch.Tensor, '... 3']":
        """World/canonical points ``[..., 3]`` -> box coordinates in ``[0, 1]^3`` (not clamped here)."""
        self._check_points(points)
        lo = self.bbox_min.to(points.dtype)
        hi = self.bbox_max.to(points.dtype)
        return (points - lo) / (hi - lo)

    def encode(self, points: "Float[torch.Tensor, '... 3']") -> "Float[torch.Tensor, '... LF']":
        """Hash-grid features ``[..., n_levels * n_features]`` (table dtype) of world points ``[..., 3]``."""
        u = self.normalize(points)
        lead = u.shape[:-1]
        u_nx3 = u.reshape(-1, 3).to(self.table.dtype)
        feat = hash_encode(u_nx3, self.table, self.resolutions, backend=self.backend)
        return feat.reshape(*lead, feat.shape[-1])

    def forward(self, points: "Float[torch.Tensor, '... 3']") -> "Float[torch.Tensor, '... 3']":
        """Colour of world/canonical points: ``[..., 3]`` (metres) -> RGB ``[..., 3]`` in ``(0, 1)``.

        The output has the dtype of the MLP weights (float32 unless the module was cast).
        Differentiable w.r.t. the table, the MLP and (if they require grad) the points.
        """
        feat = self.encode(points)
        w = self.mlp[0].weight
        return torch.sigmoid(self.mlp(feat.to(w.dtype)))

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"levels={c['n_levels']}, res={c['base_res']}..{c['max_res']}, T=2^{c['log2_hashmap_size']}, "
            f"F={c['n_features']}, hidden={c['hidden']}x{c['n_hidden_layers']}, backend={c['backend']}"
        )
