"""Texture field C: multi-resolution hash encoding (Warp kernels + plain-torch twin) and the MLP field."""

from havefun.texture.field import TextureField
from havefun.texture.hashgrid import PRIMES, dense_levels, hash_encode, hash_encode_ref, level_resolutions

__all__ = [
    "TextureField",
    "hash_encode",
    "hash_encode_ref",
    "level_resolutions",
    "dense_levels",
    "PRIMES",
]
