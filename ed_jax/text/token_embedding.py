"""A learned token embedding with masked mean pooling: the cheapest text encoder that learns.

With no pre-trained CLIP weights on the machine, a frozen encoder of random weights turns the
combined text into a feature that carries little of what the sentences say. This module is
trained with the text step instead: each token id has its own row, and the text's feature
is the mean of the rows of its tokens (start-of-text through end-of-text, padding left
out). The mean is a bag of words: it keeps which words and numbers occur ("car", "12",
"left") but not their order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError


def token_mask(tokens: jax.Array) -> jax.Array:
    """float32 [B, T]: 1 at start-of-text through end-of-text, 0 at the padding after it.

    The end of text is found as CLIP's encoder finds it (``TextEncoder.pooled_positions``
    with ``eot_token_id=None``): end-of-text is the largest id of the vocabulary, both in
    CLIP's and in the bundled one, and the tokenizer pads after it.
    """
    end = jnp.argmax(tokens, axis=-1)  # [B]
    return (jnp.arange(tokens.shape[-1])[None, :] <= end[:, None]).astype(jnp.float32)


class PooledTokenEmbedding(nnx.Module):
    """Token ids [B, T] → the masked mean of their learned embeddings [B, width].

    Args:
        vocab_size: token ids 0 .. vocab_size - 1 (the tokenizer's vocabulary).
        width: feature size (the text VAE's input).
        rngs: initialisation (N(0, 1) rows, so a pooled feature of ~30 tokens has entries of
            about 0.2 and the text VAE's first layer sees a useful scale from step one).
    """

    def __init__(self, vocab_size: int, width: int, *, rngs: nnx.Rngs):
        for name, value in (("vocab_size", vocab_size), ("width", width)):
            if not isinstance(value, int) or value < 1:
                raise InputError(f"{name} must be a positive int, got {value!r}")
        self.vocab_size = vocab_size
        self.token_embedding = nnx.Embed(
            vocab_size, width, embedding_init=nnx.initializers.normal(1.0), rngs=rngs
        )

    def __call__(self, tokens: jax.Array) -> jax.Array:
        """Pooled feature of each text.

        Args:
            tokens: int [B, T] token ids from the project's tokenizer (padded with 0).

        Returns:
            float32 [B, width].
        """
        if tokens.ndim != 2 or not jnp.issubdtype(tokens.dtype, jnp.integer):
            raise InputError(
                f"tokens must be integer token ids [B, T], got {tokens.dtype} {tokens.shape}"
            )
        mask = token_mask(tokens)  # [B, T]
        rows = self.token_embedding(tokens)  # [B, T, width]
        total = jnp.einsum("bt,btw->bw", mask, rows)
        return total / jnp.maximum(mask.sum(axis=-1, keepdims=True), 1.0)
