"""CLIP's text transformer in Flax NNX.

Architecture (OpenAI CLIP `encode_text`, identical for the RN50 and ViT models):
token embedding + learned positional embedding, a causal pre-LayerNorm
transformer of residual attention blocks with QuickGELU MLPs, a final
LayerNorm, the hidden state at the end-of-text token, a linear text
projection, and L2 normalisation.

Parameter names follow OpenAI's state dict (`token_embedding`, `resblocks`,
`ln_1`, `attn`, `mlp.c_fc`, ...), so weight import (`clip_weights.py`) is a
renaming plus transposes.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError

Activation = Literal["quick_gelu", "gelu"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class TextEncoderConfig:
    """Shape of a CLIP text encoder.

    Attributes:
        vocab_size: token ids 0 .. vocab_size - 1.
        context_length: positions (77 for CLIP).
        width: transformer width.
        layers: residual attention blocks.
        heads: attention heads (width must divide by it).
        output_dim: text projection size (RN50: 1024, ViT-B/32: 512).
        mlp_ratio: MLP hidden size / width.
        activation: "quick_gelu" (x * sigmoid(1.702 x), CLIP's) or exact "gelu".
        layer_norm_eps: LayerNorm epsilon (PyTorch's 1e-5).
        eot_token_id: pool at the first occurrence of this id; None pools at
            argmax(tokens) as OpenAI does (end-of-text is the largest id in CLIP vocabularies).
    """

    vocab_size: int = 49408
    context_length: int = 77
    width: int = 512
    layers: int = 12
    heads: int = 8
    output_dim: int = 1024
    mlp_ratio: int = 4
    activation: Activation = "quick_gelu"
    layer_norm_eps: float = 1e-5
    eot_token_id: int | None = None

    def __post_init__(self):
        for name in ("vocab_size", "context_length", "width", "layers", "heads", "output_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise InputError(f"{name} must be a positive integer, got {value!r}")
        if self.width % self.heads:
            raise InputError(f"width {self.width} must be divisible by heads {self.heads}")
        if self.activation not in ("quick_gelu", "gelu"):
            raise InputError(f"activation must be 'quick_gelu' or 'gelu', got {self.activation!r}")


TEXT_ENCODER_PRESETS: dict[str, TextEncoderConfig] = {
    # CLIP RN50's text tower (the paper's encoder): 1024-d features.
    "rn50": TextEncoderConfig(width=512, layers=12, heads=8, output_dim=1024),
    "vit_b32": TextEncoderConfig(width=512, layers=12, heads=8, output_dim=512),
    # For tests: CLIP's vocabulary and context, a 2-layer 64-wide transformer and the
    # model's 1024-d text feature size.
    "tiny": TextEncoderConfig(width=64, layers=2, heads=4, output_dim=1024),
}


def text_encoder_config(preset: str | TextEncoderConfig, **overrides) -> TextEncoderConfig:
    """A preset ("rn50", "vit_b32", "tiny") or config, with fields overridden."""
    if isinstance(preset, TextEncoderConfig):
        config = preset
    elif preset in TEXT_ENCODER_PRESETS:
        config = TEXT_ENCODER_PRESETS[preset]
    else:
        raise InputError(f"preset must be one of {sorted(TEXT_ENCODER_PRESETS)}, got {preset!r}")
    return dataclasses.replace(config, **overrides)


def quick_gelu(x: jax.Array) -> jax.Array:
    """CLIP's GELU approximation x * sigmoid(1.702 x)."""
    return x * jax.nn.sigmoid(1.702 * x)


def _normal(std: float):
    return nnx.initializers.normal(stddev=std)


class CausalSelfAttention(nnx.Module):
    """Multi-head self-attention where position t sees positions <= t."""

    def __init__(self, width: int, heads: int, *, std: float, out_std: float, rngs: nnx.Rngs):
        self.heads = heads
        linear = lambda s: nnx.Linear(width, width, kernel_init=_normal(s), rngs=rngs)
        self.q_proj, self.k_proj, self.v_proj = linear(std), linear(std), linear(std)
        self.out_proj = linear(out_std)

    def __call__(self, x: jax.Array) -> jax.Array:
        """x: [B, T, W] -> [B, T, W]."""
        batch, length, width = x.shape
        split = lambda y: y.reshape(batch, length, self.heads, width // self.heads)  # [B,T,N,H]
        q, k, v = split(self.q_proj(x)), split(self.k_proj(x)), split(self.v_proj(x))
        attended = jax.nn.dot_product_attention(q, k, v, is_causal=True)  # [B, T, N, H]
        return self.out_proj(attended.reshape(batch, length, width))


class Mlp(nnx.Module):
    """Position-wise c_fc -> activation -> c_proj."""

    def __init__(self, width: int, hidden: int, activation: Activation, *, layers, rngs):
        self.activation = activation
        self.c_fc = nnx.Linear(width, hidden, kernel_init=_normal((2 * width) ** -0.5), rngs=rngs)
        proj_std = width**-0.5 * (2 * layers) ** -0.5
        self.c_proj = nnx.Linear(hidden, width, kernel_init=_normal(proj_std), rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        h = self.c_fc(x)
        h = quick_gelu(h) if self.activation == "quick_gelu" else jax.nn.gelu(h, approximate=False)
        return self.c_proj(h)


class ResidualAttentionBlock(nnx.Module):
    """Pre-LayerNorm block: x + attn(ln_1(x)), then x + mlp(ln_2(x))."""

    def __init__(self, config: TextEncoderConfig, *, rngs: nnx.Rngs):
        width, eps = config.width, config.layer_norm_eps
        proj_std = width**-0.5 * (2 * config.layers) ** -0.5
        self.ln_1 = nnx.LayerNorm(width, epsilon=eps, rngs=rngs)
        self.attn = CausalSelfAttention(
            width, config.heads, std=width**-0.5, out_std=proj_std, rngs=rngs
        )
        self.ln_2 = nnx.LayerNorm(width, epsilon=eps, rngs=rngs)
        self.mlp = Mlp(
            width, width * config.mlp_ratio, config.activation, layers=config.layers, rngs=rngs
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        x = x + self.attn(self.ln_1(x))
        return x + self.mlp(self.ln_2(x))


class TextEncoder(nnx.Module):
    """CLIP text encoder: token ids [B, T] -> L2-normalised features [B, output_dim].

    Args:
        preset: "rn50" (the paper's: width 512, 12 layers, 8 heads, 1024-d output),
            "vit_b32" (512-d output), "tiny", or a `TextEncoderConfig`.
        rngs: parameter initialisation (CLIP's normal initialisers).
        **overrides: config fields to change (e.g. `vocab_size=778` for the bundled vocabulary).

    Load real CLIP weights with `ed_jax.text.load_text_encoder(path)`.
    """

    def __init__(self, preset: str | TextEncoderConfig = "rn50", *, rngs: nnx.Rngs, **overrides):
        config = text_encoder_config(preset, **overrides)
        self.config = config
        width = config.width
        self.token_embedding = nnx.Embed(
            config.vocab_size, width, embedding_init=_normal(0.02), rngs=rngs
        )
        self.positional_embedding = nnx.Param(
            _normal(0.01)(rngs.params(), (config.context_length, width))
        )
        self.resblocks = nnx.List(
            [ResidualAttentionBlock(config, rngs=rngs) for _ in range(config.layers)]
        )
        self.ln_final = nnx.LayerNorm(width, epsilon=config.layer_norm_eps, rngs=rngs)
        self.text_projection = nnx.Param(
            _normal(width**-0.5)(rngs.params(), (width, config.output_dim))
        )

    def pooled_positions(self, tokens: jax.Array) -> jax.Array:
        """Index [B] of each row's end-of-text token."""
        if self.config.eot_token_id is None:
            return jnp.argmax(tokens, axis=-1)
        is_eot = tokens == self.config.eot_token_id
        # Rows without the end-of-text id fall back to OpenAI's argmax rule.
        return jnp.where(
            is_eot.any(axis=-1), jnp.argmax(is_eot, axis=-1), jnp.argmax(tokens, axis=-1)
        )

    def __call__(self, tokens: jax.Array, *, normalize: bool = True) -> jax.Array:
        """Encodes token ids.

        Args:
            tokens: int [B, T] with T <= context_length (CLIP contexts from a tokenizer).
            normalize: L2-normalise the output (CLIP's similarity space); False gives
                the raw projection (Hugging Face's `text_embeds`).

        Returns:
            float32 [B, output_dim] text features.
        """
        if tokens.ndim != 2 or tokens.shape[1] > self.config.context_length:
            raise InputError(
                f"tokens must be [B, T<={self.config.context_length}], got shape {tokens.shape}"
            )
        if not jnp.issubdtype(tokens.dtype, jnp.integer):
            raise InputError(f"tokens must be integer ids, got dtype {tokens.dtype}")
        length = tokens.shape[1]
        x = self.token_embedding(tokens) + self.positional_embedding[...][:length]  # [B, T, W]
        for block in self.resblocks:
            x = block(x)
        x = self.ln_final(x)
        pooled = x[jnp.arange(x.shape[0]), self.pooled_positions(tokens)]  # [B, W]
        features = pooled @ self.text_projection[...]  # [B, output_dim]
        if normalize:
            features = features / jnp.linalg.norm(features, axis=-1, keepdims=True)
        return features
