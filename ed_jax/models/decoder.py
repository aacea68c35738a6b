"""Depth decoder h(z) shared by the text branch and the image branch (paper §4.2).

z [B, H/16, W/16, d] → 3x3 conv → Restormer stage at 1/16 → four times (conv + pixel-shuffle
upsampling, Restormer stage) → 3x3 conv to one channel → depth at input resolution.

Output parameterisation: depth = min_depth + (max_depth − min_depth)·sigmoid(x), so every
prediction lies in [min_depth, max_depth] metres (strictly positive; log-depth losses are safe)
and the cap is the dataset's max depth (KITTI 80 m). The output bias starts at
logit((initial_depth − min_depth)/(max_depth − min_depth)), so an untrained decoder predicts
about ``initial_depth`` everywhere instead of max_depth/2.

Skip connections (``decoder_skips``): on the image branch the encoder features at 1/8, 1/4, 1/2
and 1 are added after each upsampling through zero-initialised 1x1 convs (``skip_projections``).
The text branch never passes skips, so every other weight is exercised by both branches and the
sharing is real; zero initialisation makes both branches start as the same function of z.

Embodied prior (``embodied_prior``, our addition, image branch only): the output logits become
``head(x) + prior_gain · (logit(embodied depth) − initial logit)`` with the learnable scalar
``prior_gain`` starting at 1, so the untrained image branch predicts the embodied scene depth
and the network learns a correction to it. Why: the embodied depth reaches the output only
through a chain of freshly initialised linear maps (depth-encoder patch embedding, a
zero-initialised skip projection, the small-init depth head); with Adam each weight moves about
one learning rate per step, so a short run spends most of its steps growing that chain before
it can use the input at all. The term is an output-level skip connection: like the feature
skips it is absent on the text branch, which keeps its ``initial_depth`` bias — unless
``text_branch_prior`` (ModelConfig) gives the text branch the same prior, so that both branches
train the shared decoder's output as one thing, a correction to the embodied depth.

Prior gate (``prior_gate``, our addition, with the prior only): the correction is scaled per
pixel by a learned gate in (0, 1), ``logits = initial + gate · (head(x) − initial) + prior term``,
with ``gate = sigmoid(conv3x3(x))`` starting at 1/2. Why: where the embodied depth is already
right (the ground plane: abs_rel ~0.002 on the synthetic roads) the ungated correction stays a
few per cent of speckle after a short run (RGB texture leaking through the skips), which cost
more than the network gained elsewhere; a gate can close there and stay closed. The text branch
(no prior) never uses the gate.

Prior trust (``prior_trust``, our addition, image branch only, instead of ``embodied_prior``):
the output logits are a per-pixel convex blend ``t · logit(embodied depth) + (1 − t) · head(x)``
with ``t = sigmoid(conv3x3(x))`` (0 where the prior is invalid), starting at t = 1/2. Why: with
a prior as wrong as on real roads, the additive prior above has to be undone pixel by pixel
where it is wrong, and a short run keeps too much of it; the blend lets the network decide per
pixel whether to take the prior or its own depth, and to drop the prior where it cannot be
trusted (e.g. a wrong camera height). The text branch (no prior) never uses it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.convolutions import Conv3x3, PointwiseConv, conv3x3
from ed_jax.models.restormer import RestormerStage, Upsample


class DepthDecoder(nnx.Module):
    """Latent grid → metric depth.

    Submodules ``latent_projection``, ``stages`` (5, 1/16 first), ``upsamples`` (4),
    ``skip_projections`` (4, or absent without skips) and ``depth_head``.
    """

    def __init__(
        self,
        latent_dim: int,
        widths: tuple[int, ...],
        blocks: tuple[int, ...],
        heads: tuple[int, ...],
        expansion: float,
        *,
        min_depth: float,
        max_depth: float,
        initial_depth: float,
        skip_channels: tuple[int, ...] | None,
        embodied_prior: bool = False,
        prior_gate: bool = False,
        prior_trust: bool = False,
        rngs: nnx.Rngs,
    ):
        if prior_gate and not embodied_prior:
            raise InputError("prior_gate=True needs embodied_prior=True")
        if prior_trust and embodied_prior:
            raise InputError("prior_trust=True replaces embodied_prior=True: set at most one")
        self.latent_dim = latent_dim
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.latent_projection = Conv3x3(latent_dim, widths[0], rngs=rngs)
        self.stages = nnx.List(
            [
                RestormerStage(w, h, n, expansion, rngs=rngs)
                for w, h, n in zip(widths, heads, blocks, strict=True)
            ]
        )
        self.upsamples = nnx.List(
            [Upsample(a, b, rngs=rngs) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )
        if skip_channels is not None:
            if len(skip_channels) != len(widths) - 1:
                raise InputError(
                    f"skip_channels needs {len(widths) - 1} entries (1/8 … 1), got {skip_channels}"
                )
            self.skip_projections = nnx.List(
                [
                    PointwiseConv(
                        c, w, use_bias=False, kernel_init=nnx.initializers.zeros, rngs=rngs
                    )
                    for c, w in zip(skip_channels, widths[1:], strict=True)
                ]
            )
        else:
            self.skip_projections = None
        fraction = (initial_depth - min_depth) / (max_depth - min_depth)
        self.initial_logit = math.log(fraction / (1.0 - fraction))
        self.prior_gain = nnx.Param(jnp.ones((), jnp.float32)) if embodied_prior else None
        self.depth_head = Conv3x3(
            widths[-1],
            1,
            # A 10x smaller than LeCun init keeps the initial logits near the bias, so the
            # untrained net predicts ~initial_depth instead of spanning the whole range.
            kernel_init=nnx.initializers.variance_scaling(0.01, "fan_in", "truncated_normal"),
            bias_init=nnx.initializers.constant(self.initial_logit),
            rngs=rngs,
        )
        # Created after the head so models without a gate keep their initial weights.
        # Per-pixel trust in the correction (see the module docstring): zero kernel, zero bias,
        # so every pixel starts at gate 1/2 and the gate opens or closes by learning.
        self.prior_gate = (
            Conv3x3(widths[-1], 1, kernel_init=nnx.initializers.zeros, rngs=rngs)
            if prior_gate
            else None
        )
        # Per-pixel trust in the prior against the head (see the module docstring): zero kernel
        # and bias, so every pixel starts halfway between the two.
        self.prior_trust = (
            Conv3x3(widths[-1], 1, kernel_init=nnx.initializers.zeros, rngs=rngs)
            if prior_trust
            else None
        )

    def __call__(
        self,
        z: jax.Array,
        skips: list[jax.Array] | None = None,
        prior_depth: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Decode a latent grid.

        Args:
            z: [B, h, w, d] latent (h = H/16, w = W/16).
            skips: None (text branch) or 4 encoder feature maps at 1/8, 1/4, 1/2, 1:
                [B, 2h, 2w, C_1], …, [B, 16h, 16w, C_4] (image branch with decoder_skips).
            prior_depth: None or [B, 16h, 16w] metres, 0 = invalid (image branch with
                ``embodied_prior``; text branch too with ``text_branch_prior``; image branch
                with ``prior_trust``): the embodied depth the output logits start from, or
                blend with.

        Returns:
            (depth [B, 16h, 16w] metres in [min_depth, max_depth],
             aux {"depth_logits": [B, 16h, 16w]}, plus "prior_gate" or "prior_trust"
             [B, 16h, 16w] when used).
        """
        if z.ndim != 4 or z.shape[-1] != self.latent_dim:
            raise InputError(f"z must be [B, h, w, {self.latent_dim}], got shape {z.shape}")
        if skips is not None:
            if self.skip_projections is None:
                raise InputError("skips given but the decoder was built without skip connections")
            if len(skips) != len(self.skip_projections):
                raise InputError(
                    f"skips must hold {len(self.skip_projections)} maps, got {len(skips)}"
                )
        if prior_depth is not None:
            if self.prior_gain is None and self.prior_trust is None:
                raise InputError("prior_depth given but the decoder has no embodied prior")
            stride = 2 ** (len(self.stages) - 1)
            expected = (z.shape[0], z.shape[1] * stride, z.shape[2] * stride)
            if prior_depth.shape != expected:
                raise InputError(f"prior_depth must be {expected}, got shape {prior_depth.shape}")
        x = self.stages[0](self.latent_projection(z))
        for level in range(1, len(self.stages)):
            x = self.upsamples[level - 1](x)
            if skips is not None:
                x = x + self.skip_projections[level - 1](skips[level - 1])
            x = self.stages[level](x)
        aux = {}
        second = self.prior_gate if self.prior_gate is not None else self.prior_trust
        if prior_depth is not None and second is not None:
            # Head and gate (or trust) read the same features: one 2-channel convolution reads
            # them once (two 1-channel ones cost twice the memory traffic, forward and backward).
            head, gate = self.depth_head, second
            both = conv3x3(
                x,
                jnp.concatenate([head.kernel[...], gate.kernel[...]], axis=-1),
                jnp.concatenate([head.bias[...], gate.bias[...]]),
            )
            logits, gate_logits = both[..., 0], both[..., 1]  # [B, H, W] each
        else:
            logits, gate_logits = self.depth_head(x)[..., 0], None
        if prior_depth is not None and self.prior_trust is not None:
            valid = self.prior_valid(prior_depth)
            trust = jnp.where(valid, jax.nn.sigmoid(gate_logits), 0.0)  # [B, H, W] in [0, 1)
            prior_logits = self.initial_logit + self.prior_offset(prior_depth)
            logits = trust * prior_logits + (1.0 - trust) * logits
            aux["prior_trust"] = trust
        elif prior_depth is not None:
            if gate_logits is not None:
                gate = jax.nn.sigmoid(gate_logits)  # [B, H, W] in (0, 1)
                logits = self.initial_logit + gate * (logits - self.initial_logit)
                aux["prior_gate"] = gate
            logits = logits + self.prior_gain[...] * self.prior_offset(prior_depth)
        depth = self.min_depth + (self.max_depth - self.min_depth) * jax.nn.sigmoid(logits)
        return depth, {"depth_logits": logits, **aux}

    @staticmethod
    def prior_valid(prior_depth: jax.Array) -> jax.Array:
        """Where the prior holds a depth [B, H, W] bool: finite and > 0, or +inf (sky)."""
        prior = jnp.asarray(prior_depth, jnp.float32)
        return (jnp.isfinite(prior) & (prior > 0.0)) | jnp.isposinf(prior)

    def prior_offset(self, prior_depth: jax.Array) -> jax.Array:
        """logit(prior) − initial logit [B, H, W]; 0 where the prior is invalid or not finite."""
        prior = jnp.asarray(prior_depth, jnp.float32)
        valid = self.prior_valid(prior)
        prior = jnp.where(jnp.isposinf(prior_depth), self.max_depth, prior)
        span = self.max_depth - self.min_depth
        # Clip inside (0, 1) so a prior at the cap (sky = max_depth) has a finite logit.
        fraction = jnp.clip(jnp.where(valid, prior - self.min_depth, 0.0) / span, 1e-4, 0.999)
        offset = jnp.log(fraction) - jnp.log1p(-fraction) - self.initial_logit
        return jnp.where(valid, offset, 0.0)


def depth_to_logits(depth: jax.Array, min_depth: float, max_depth: float) -> jax.Array:
    """Inverse of the output parameterisation (for tests and initialisation checks)."""
    fraction = (jnp.asarray(depth) - min_depth) / (max_depth - min_depth)
    return jnp.log(fraction) - jnp.log1p(-fraction)
