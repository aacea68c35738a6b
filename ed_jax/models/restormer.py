"""Restormer building blocks (Zamir et al., CVPR 2022) in NHWC layout.

The paper uses "Transformer/Restormer-based blocks" for the image encoders, the conditional
sampler and the depth decoder. This file follows the Restormer reference design:

- LayerNorm over channels (with bias) before each half of a block;
- MDTA (multi-Dconv head transposed attention): 1x1 conv to q, k, v, 3x3 depthwise conv,
  attention across *channels* per head with L2-normalised q and k and a learnable per-head
  temperature, then a 1x1 projection;
- GDFN (gated-Dconv feed-forward network): 1x1 expansion by 2.66, 3x3 depthwise conv, exact-GELU
  gate, 1x1 back;
- downsampling by 3x3 conv + pixel-unshuffle, upsampling by 3x3 conv + pixel-shuffle.

Convolutions carry no bias, as in Restormer (``bias=False``). Channel attention costs
O(H·W·C²/heads), linear in the number of pixels, which is why it runs at full resolution.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.convolutions import Conv3x3, DepthwiseConv3x3, PointwiseConv


def pixel_unshuffle(x: jax.Array, factor: int) -> jax.Array:
    """Space-to-depth with PyTorch's channel order.

    Args:
        x: [B, H, W, C] with H and W divisible by ``factor``.
        factor: r.

    Returns:
        [B, H/r, W/r, C·r²]; output channel c·r² + i·r + j holds input pixel (r·y + i, r·x + j)
        of channel c (``torch.nn.PixelUnshuffle`` order, so weights port across).
    """
    b, h, w, c = x.shape
    if h % factor or w % factor:
        raise InputError(f"x spatial size {(h, w)} must be divisible by factor {factor}")
    x = x.reshape(b, h // factor, factor, w // factor, factor, c)  # [B, h, i, w, j, C]
    x = x.transpose(0, 1, 3, 5, 2, 4)  # [B, h, w, C, i, j]
    return x.reshape(b, h // factor, w // factor, c * factor * factor)


def pixel_shuffle(x: jax.Array, factor: int) -> jax.Array:
    """Depth-to-space, the inverse of :func:`pixel_unshuffle` (``torch.nn.PixelShuffle`` order).

    Args:
        x: [B, H, W, C·r²].
        factor: r.

    Returns:
        [B, H·r, W·r, C].
    """
    b, h, w, cr2 = x.shape
    c = cr2 // (factor * factor)
    if c * factor * factor != cr2:
        raise InputError(f"x channels {cr2} must be divisible by factor² = {factor * factor}")
    x = x.reshape(b, h, w, c, factor, factor)  # [B, H, W, C, i, j]
    x = x.transpose(0, 1, 4, 2, 5, 3)  # [B, H, i, W, j, C]
    return x.reshape(b, h * factor, w * factor, c)


class ChannelAttention(nnx.Module):
    """MDTA: multi-Dconv head transposed (channel-wise) self-attention."""

    def __init__(self, channels: int, heads: int, *, rngs: nnx.Rngs):
        if channels % heads:
            raise InputError(f"heads={heads} must divide channels={channels}")
        self.heads = heads
        # Restormer starts the per-head temperature at 1 and learns it.
        self.temperature = nnx.Param(jnp.ones((heads, 1, 1), jnp.float32))
        self.qkv = PointwiseConv(channels, 3 * channels, use_bias=False, rngs=rngs)
        self.qkv_dwconv = DepthwiseConv3x3(3 * channels, rngs=rngs)
        self.project_out = PointwiseConv(channels, channels, use_bias=False, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, H, W, C] → [B, H, W, C]."""
        b, h, w, c = x.shape
        qkv = self.qkv_dwconv(self.qkv(x))  # [B, H, W, 3C]
        q, k, v = jnp.split(qkv, 3, axis=-1)

        def heads_first(t):
            t = t.reshape(b, h * w, self.heads, c // self.heads)  # [B, HW, heads, c]
            return t.transpose(0, 2, 3, 1)  # [B, heads, c, HW]

        q, k, v = heads_first(q), heads_first(k), heads_first(v)
        # L2-normalise along pixels (torch F.normalize, eps 1e-12) so q·k is a cosine in [-1, 1].
        q = q / jnp.maximum(jnp.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
        k = k / jnp.maximum(jnp.linalg.norm(k, axis=-1, keepdims=True), 1e-12)
        attn = jnp.einsum("bhcn,bhdn->bhcd", q, k) * self.temperature[...]  # [B, heads, c, c]
        attn = jax.nn.softmax(attn, axis=-1)
        out = jnp.einsum("bhcd,bhdn->bhcn", attn, v)  # [B, heads, c, HW]
        out = out.transpose(0, 3, 1, 2).reshape(b, h, w, c)  # [B, H, W, C]
        return self.project_out(out)


class GatedFeedForward(nnx.Module):
    """GDFN: gated-Dconv feed-forward network with an exact-GELU gate."""

    def __init__(self, channels: int, expansion: float, *, rngs: nnx.Rngs):
        hidden = int(channels * expansion)  # Restormer truncates, e.g. 48·2.66 → 127
        self.hidden = hidden
        self.project_in = PointwiseConv(channels, 2 * hidden, use_bias=False, rngs=rngs)
        self.dwconv = DepthwiseConv3x3(2 * hidden, rngs=rngs)
        self.project_out = PointwiseConv(hidden, channels, use_bias=False, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, H, W, C] → [B, H, W, C]."""
        x1, x2 = jnp.split(self.dwconv(self.project_in(x)), 2, axis=-1)  # 2 × [B, H, W, hidden]
        # Exact GELU as in PyTorch/Restormer; jax.nn.gelu defaults to the tanh approximation.
        return self.project_out(jax.nn.gelu(x1, approximate=False) * x2)


class RestormerBlock(nnx.Module):
    """Pre-norm transformer block: x + MDTA(LN(x)), then x + GDFN(LN(x))."""

    def __init__(self, channels: int, heads: int, expansion: float = 2.66, *, rngs: nnx.Rngs):
        # Restormer's WithBias LayerNorm: biased variance, eps 1e-5.
        self.norm1 = nnx.LayerNorm(channels, epsilon=1e-5, use_fast_variance=False, rngs=rngs)
        self.attn = ChannelAttention(channels, heads, rngs=rngs)
        self.norm2 = nnx.LayerNorm(channels, epsilon=1e-5, use_fast_variance=False, rngs=rngs)
        self.ffn = GatedFeedForward(channels, expansion, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, H, W, C] → [B, H, W, C]."""
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class RestormerStage(nnx.Module):
    """A sequence of Restormer blocks at one resolution (zero blocks = identity)."""

    def __init__(self, channels: int, heads: int, blocks: int, expansion: float, *, rngs):
        self.blocks = nnx.List(
            [RestormerBlock(channels, heads, expansion, rngs=rngs) for _ in range(blocks)]
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, H, W, C] → [B, H, W, C]."""
        for block in self.blocks:
            x = block(x)
        return x


class Downsample(nnx.Module):
    """3x3 conv to C_out/4 channels, then 2x pixel-unshuffle.

    [B, H, W, C_in] → [B, H/2, W/2, C_out] (Restormer: C_out = 2·C_in).
    """

    def __init__(self, in_channels: int, out_channels: int, *, rngs: nnx.Rngs):
        if out_channels % 4:
            raise InputError(f"out_channels={out_channels} must be divisible by 4")
        self.conv = Conv3x3(in_channels, out_channels // 4, use_bias=False, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return pixel_unshuffle(self.conv(x), 2)


class Upsample(nnx.Module):
    """3x3 conv to 4·C_out channels, then 2x pixel-shuffle.

    [B, H, W, C_in] → [B, 2H, 2W, C_out] (Restormer: C_out = C_in/2).
    """

    def __init__(self, in_channels: int, out_channels: int, *, rngs: nnx.Rngs):
        self.conv = Conv3x3(in_channels, 4 * out_channels, use_bias=False, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return pixel_shuffle(self.conv(x), 2)
