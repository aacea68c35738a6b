"""Image encoders F_r (RGB) and F_d (embodied depth) of paper §4.2, Restormer-based.

Both encoders share this class but never their weights: the model builds two instances. Each is
a Restormer encoder (3x3 overlapping patch embedding, then one stage of Restormer blocks per
level with conv + pixel-unshuffle downsampling between levels) extended to five levels so that
the last feature map sits on the 1/16 latent grid the conditional sampler needs.

Input normalisation (documented here because it is part of the model's contract):
- RGB in [0, 1] is mapped to [-1, 1] by ``2·rgb − 1``.
- Embodied depth in metres (0 = invalid) becomes two channels: log depth scaled to [0, 1]
  between ``EMBODIED_LOG_FLOOR`` (1 m) and ``max_depth`` (0 where invalid), and the validity
  mask. +inf (sky) becomes ``max_depth`` first; NaN and non-positive values are invalid.
  Why log: the decoder outputs max_depth·sigmoid(logit), and for depths well below the cap the
  logit is ≈ log(depth / max_depth); a log-depth input is then one linear map away from the
  output logit, while ``depth / max_depth`` squeezes the near road (5–20 m, most pixels) into
  [0.06, 0.25] and needs a learned logarithm. The mask keeps "invalid" apart from "1 m away".
  Measured on the CPU demo (``small`` row 5, 150 steps, batch 4, on ``val``): abs_rel 0.4215
  with depth / max_depth, 0.3695 with log depth + mask (row 1, image only: 0.371).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.convolutions import Conv3x3
from ed_jax.models.restormer import Downsample, RestormerStage


def normalize_rgb(rgb: jax.Array) -> jax.Array:
    """[B, H, W, 3] in [0, 1] → [B, H, W, 3] in [-1, 1]."""
    return 2.0 * jnp.asarray(rgb, jnp.float32) - 1.0


#: Metres; embodied depths below this share the lowest log-depth input value (0).
EMBODIED_LOG_FLOOR = 1.0
#: Channels of the normalised embodied depth: log depth and validity mask.
EMBODIED_DEPTH_CHANNELS = 2


def normalize_embodied_depth(depth: jax.Array, max_depth: float) -> jax.Array:
    """Embodied depth [B, H, W] metres (0 = invalid, inf = sky) → [B, H, W, 2] in [0, 1].

    Channel 0: (log d − log 1 m) / (log max_depth − log 1 m) with d clipped to
    [1 m, max_depth], 0 where invalid. Channel 1: 1 where valid (d > 0), else 0.
    """
    depth = jnp.asarray(depth, jnp.float32)
    depth = jnp.nan_to_num(depth, nan=0.0, posinf=max_depth, neginf=0.0)
    valid = depth > 0.0
    clipped = jnp.clip(depth, EMBODIED_LOG_FLOOR, max_depth)
    log_depth = jnp.log(clipped / EMBODIED_LOG_FLOOR) / jnp.log(max_depth / EMBODIED_LOG_FLOOR)
    log_depth = jnp.where(valid, log_depth, 0.0)
    return jnp.stack([log_depth, valid.astype(jnp.float32)], axis=-1)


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
        self.patch_embed = Conv3x3(in_channels, widths[0], use_bias=False, rngs=rngs)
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
            raise InputError(f"x must be [B, H, W, {self.in_channels}], got shape {x.shape}")
        features = []
        x = self.patch_embed(x)
        for level, stage in enumerate(self.stages):
            if level:
                x = self.downsamples[level - 1](x)
            x = stage(x)
            features.append(x)
        return features
