"""Image encoders F_r (RGB) and F_d (embodied depth) of paper §4.2, Restormer-based.

Both encoders share this class but never their weights: the model builds two instances. Each is
a Restormer encoder (3x3 overlapping patch embedding, then one stage of Restormer blocks per
level with conv + pixel-unshuffle downsampling between levels) extended to five levels so that
the last feature map sits on the 1/16 latent grid the conditional sampler needs.

Input normalisation (documented here because it is part of the model's contract):
- RGB in [0, 1] is mapped to [-1, 1] by ``2·rgb − 1``.
- Embodied depth in metres (0 = invalid) is divided by ``max_depth``; +inf (sky) becomes
  ``max_depth`` first, NaN and negatives become 0 (invalid), so the input lies in [0, 1].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.models.restormer import Downsample, RestormerStage


def normalize_rgb(rgb: jax.Array) -> jax.Array:
    """[B, H, W, 3] in [0, 1] → [B, H, W, 3] in [-1, 1]."""
    return 2.0 * jnp.asarray(rgb, jnp.float32) - 1.0


def normalize_embodied_depth(depth: jax.Array, max_depth: float) -> jax.Array:
    """Embodied depth [B, H, W] metres (0 = invalid, inf = sky) → [B, H, W, 1] in [0, 1]."""
    depth = jnp.asarray(depth, jnp.float32)
    depth = jnp.nan_to_num(depth, nan=0.0, posinf=max_depth, neginf=0.0)
    return (jnp.clip(depth, 0.0, max_depth) / max_depth)[..., None]


class RestormerEncoder(nnx.Module):
    """Multi-scale Restormer encoder: [B, H, W, C_in] → features at 1, 1/2, 1/4, 1/8, 1/16.

    Submodules: ``patch_embed`` (3x3 conv), ``stages`` (one RestormerStage per level) and
    ``downsamples`` (between consecutive levels).
    """

    def __init__(
        self,
        in_channels: int,
        widths: tuple[int, ...],
        blocks: tuple[int, ...],
        heads: tuple[int, ...],
        expansion: float,
        *,
        rngs: nnx.Rngs,
    ):
        self.in_channels = in_channels
        self.patch_embed = nnx.Conv(
            in_channels, widths[0], kernel_size=(3, 3), padding="SAME", use_bias=False, rngs=rngs
        )
        self.stages = nnx.List(
            [
                RestormerStage(w, h, n, expansion, rngs=rngs)
                for w, h, n in zip(widths, heads, blocks, strict=True)
            ]
        )
        self.downsamples = nnx.List(
            [Downsample(a, b, rngs=rngs) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )

    def __call__(self, x: jax.Array) -> list[jax.Array]:
        """Encode an image-like input.

        Args:
            x: [B, H, W, C_in], H and W divisible by 16 (already normalised).

        Returns:
            5 feature maps, level l of shape [B, H/2^l, W/2^l, widths[l]].
        """
        if x.ndim != 4 or x.shape[-1] != self.in_channels:
            raise ValueError(f"x must be [B, H, W, {self.in_channels}], got shape {x.shape}")
        features = []
        x = self.patch_embed(x)
        for level, stage in enumerate(self.stages):
            if level:
                x = self.downsamples[level - 1](x)
            x = stage(x)
            features.append(x)
        return features
