"""Depth-guided text VAE head (paper §4.1; WorDepth's ``Text_Encoder``).

A CLIP text feature (RN50: 1024-d) goes through two independent MLPs, 1024 → 512 → 256 → d with
LeakyReLU between layers, giving the mean and the log-variance of a diagonal Gaussian over the
scene-layout latent. sigma = exp(½·log_var); a sample is ẑ = mu + eps·sigma (reparameterisation).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError


class MLP(nnx.Module):
    """Linear layers with LeakyReLU (slope 0.01, PyTorch's default) between them, none after."""

    def __init__(self, widths: tuple[int, ...], *, rngs: nnx.Rngs):
        self.layers = nnx.List(
            [nnx.Linear(a, b, rngs=rngs) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        """[B, widths[0]] → [B, widths[-1]]."""
        for i, layer in enumerate(self.layers):
            if i:
                x = jax.nn.leaky_relu(x, negative_slope=0.01)
            x = layer(x)
        return x


class TextVAE(nnx.Module):
    """Text feature → (mu, log_var) of the latent distribution.

    Submodules ``mean`` and ``log_variance`` are the two MLPs (checkpoint paths).
    """

    def __init__(
        self,
        text_feature_dim: int,
        hidden_dims: tuple[int, ...],
        latent_dim: int,
        *,
        rngs: nnx.Rngs,
    ):
        widths = (text_feature_dim, *hidden_dims, latent_dim)
        self.text_feature_dim = text_feature_dim
        self.mean = MLP(widths, rngs=rngs)
        self.log_variance = MLP(widths, rngs=rngs)

    def __call__(self, text_feature: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Latent distribution of a batch of text features.

        Args:
            text_feature: [B, F] float, F = text_feature_dim.

        Returns:
            (mu [B, d], sigma [B, d] > 0, log_var [B, d]).
        """
        if text_feature.ndim != 2 or text_feature.shape[-1] != self.text_feature_dim:
            raise InputError(
                f"text_feature must be [B, {self.text_feature_dim}], got shape {text_feature.shape}"
            )
        text_feature = jnp.asarray(text_feature, jnp.float32)
        mu = self.mean(text_feature)
        log_var = self.log_variance(text_feature)
        return mu, jnp.exp(0.5 * log_var), log_var


def reparameterize(mu: jax.Array, sigma: jax.Array, eps: jax.Array) -> jax.Array:
    """z = mu + eps·sigma with the global mu, sigma [B, d] broadcast over eps's grid.

    Args:
        mu: [B, d].
        sigma: [B, d].
        eps: [B, h, w, d].

    Returns:
        z: [B, h, w, d].
    """
    return mu[:, None, None, :] + eps * sigma[:, None, None, :]


def gaussian_kl(mu: jax.Array, log_var: jax.Array) -> jax.Array:
    """KL(N(mu, sigma²) ‖ N(0, 1)) summed over the latent axis, per example (paper Eq. KL).

    Args:
        mu: [..., d].
        log_var: [..., d].

    Returns:
        [...] nats: Σ_d −½(1 + log_var − mu² − exp(log_var)).
    """
    return -0.5 * jnp.sum(1.0 + log_var - mu**2 - jnp.exp(log_var), axis=-1)
