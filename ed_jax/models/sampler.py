"""Conditional sampler f'(x, mu, sigma) → eps~ (paper §4.2).

WorDepth's ``EpsLayer`` concatenates the image features with mu and sigma broadcast to every
position of the 1/16 grid and maps them to eps~ with convolutions; the paper replaces those with
"Transformer-based blocks". Here: 1x1 conv of [fused features, mu, sigma] to the sampler width,
Restormer blocks, then a 3x3 conv to d channels, one eps~ per grid cell:
eps~ [B, H/16, W/16, d] and z~ = mu + eps~·sigma.

Without text (Table 6 rows 1–3) there is no mu or sigma: the sampler sees only the features
(its input conv is narrower by 2d) and the model uses z = eps~ directly (mu = 0, sigma = 1).

With ``predicts_scale`` (``ModelConfig.eps_distribution = "gaussian"``, our addition for the
uncertainty map, issue 18 item 6) a second 3x3 conv, ``output_log_scale``, predicts the log
standard deviation of a Gaussian around eps~ for every grid cell and channel. It starts at zero
weights: every predicted scale is 1 at first, the text step's N(0, I).
"""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.convolutions import Conv3x3, PointwiseConv
from ed_jax.models.restormer import RestormerStage

#: Bounds of the predicted log scale (scales from 3e-4 to 7.4): exp() stays finite, and the
#: KL's −log(scale) term cannot run away on a cell the decoder ignores.
LOG_SCALE_RANGE = (-8.0, 2.0)


class EpsPrediction(typing.NamedTuple):
    """The sampler's output on the 1/16 grid."""

    mean: jax.Array  # [B, h, w, d] eps~
    log_scale: jax.Array | None  # [B, h, w, d] log std around it, or None (point sampler)


class ConditionalSampler(nnx.Module):
    """Fused 1/16 features (+ mu, sigma) → eps~ [B, h, w, d] (and its log scale).

    Submodules ``input_projection``, ``blocks``, ``output_projection`` and, with
    ``predicts_scale``, ``output_log_scale``.
    """

    def __init__(
        self,
        in_channels: int,
        latent_dim: int,
        width: int,
        blocks: int,
        heads: int,
        expansion: float,
        *,
        conditioned: bool,
        predicts_scale: bool = False,
        rngs: nnx.Rngs,
    ):
        self.in_channels = in_channels
        self.latent_dim = latent_dim
        self.conditioned = conditioned
        cond_channels = 2 * latent_dim if conditioned else 0
        self.input_projection = PointwiseConv(in_channels + cond_channels, width, rngs=rngs)
        self.blocks = RestormerStage(width, heads, blocks, expansion, rngs=rngs)
        self.output_projection = Conv3x3(width, latent_dim, rngs=rngs)
        self.output_log_scale = (
            Conv3x3(width, latent_dim, kernel_init=nnx.initializers.zeros, rngs=rngs)
            if predicts_scale
            else None
        )

    def __call__(
        self, features: jax.Array, mu: jax.Array | None = None, sigma: jax.Array | None = None
    ) -> EpsPrediction:
        """Predict eps~ (and, with ``predicts_scale``, its log scale).

        Args:
            features: [B, h, w, in_channels] fused features.
            mu: [B, d] text-VAE mean (required iff the sampler is conditioned).
            sigma: [B, d] text-VAE standard deviation (same).

        Returns:
            EpsPrediction(mean = eps~ [B, h, w, d], log_scale [B, h, w, d] or None).
        """
        if features.ndim != 4 or features.shape[-1] != self.in_channels:
            raise InputError(
                f"features must be [B, h, w, {self.in_channels}], got shape {features.shape}"
            )
        if self.conditioned:
            b, h, w, _ = features.shape
            for name, value in (("mu", mu), ("sigma", sigma)):
                if value is None or value.shape != (b, self.latent_dim):
                    shape = None if value is None else value.shape
                    raise InputError(f"{name} must be [{b}, {self.latent_dim}], got {shape}")
            cond = jnp.concatenate([mu, sigma], axis=-1)[:, None, None, :]  # [B, 1, 1, 2d]
            cond = jnp.broadcast_to(cond, (b, h, w, 2 * self.latent_dim))  # [B, h, w, 2d]
            features = jnp.concatenate([features, cond], axis=-1)
        hidden = self.blocks(self.input_projection(features))
        log_scale = None
        if self.output_log_scale is not None:
            log_scale = jnp.clip(self.output_log_scale(hidden), *LOG_SCALE_RANGE)
        return EpsPrediction(self.output_projection(hidden), log_scale)
