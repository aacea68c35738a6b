"""Cross-modality feature fusion (paper §4.2, "Embodied-driven feature fusion", EFF).

The paper's equations, applied to the 1/16-resolution tokens of both encoders:

    {Q_r, K_r, V_r} = F^r_qkv(F_rgb),     {Q_d, K_d, V_d} = F^d_qkv(F_dep)
    F_f^d = softmax(Q_r K_dᵀ / √d_k) V_d  (RGB queries read the depth values)
    F_f^r = softmax(Q_d K_rᵀ / √d_k) V_r  (depth queries read the RGB values)
    F_f^0 = Concat(F_f^d, F_f^r)

The paper prints the scale as d_k; we use √d_k, the standard scaled dot product, which is what
"scaling factor" means in every transformer it builds on. F^r_qkv and F^d_qkv are linear maps
(with bias). With ``heads > 1`` the same equations run per head on d_k/heads channels; the paper
setting is one head. No norm or output projection: the concatenation is the output, as in the
equations.

Optional residual (``residual=True``, our addition; ``ModelConfig.fusion_residual``): each
attention output also receives its query token's own value, F_f^d = softmax(Q_r K_dᵀ/√d_k) V_d
+ V_r and F_f^r = softmax(Q_d K_rᵀ/√d_k) V_r + V_d. Why: without it every fused token is a
convex mix of the other modality's values, and with a freshly initialised (near-uniform)
attention that mix is about the image mean, so the latent grid starts spatially flat and the
1/16 layout of both encoders has to be relearned through the attention. The residual is the
standard transformer form and keeps each token's own (spatial) content from the first step.

With EFF off (Table 6 rows 1–2) :class:`ConcatFusion` replaces it: a parameter-free
concatenation of the 1/16 features that are present.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError


class CrossModalityFusion(nnx.Module):
    """Exchanged-query cross-attention between RGB and embodied-depth features.

    Submodules ``rgb_qkv`` (F^r_qkv) and ``depth_qkv`` (F^d_qkv).
    """

    def __init__(
        self,
        rgb_channels: int,
        depth_channels: int,
        dim: int,
        heads: int,
        *,
        residual: bool = False,
        rngs: nnx.Rngs,
    ):
        if dim % heads:
            raise InputError(f"heads={heads} must divide dim={dim}")
        self.dim = dim
        self.heads = heads
        self.residual = bool(residual)
        self.rgb_qkv = nnx.Linear(rgb_channels, 3 * dim, rngs=rngs)
        self.depth_qkv = nnx.Linear(depth_channels, 3 * dim, rngs=rngs)

    @property
    def out_channels(self) -> int:
        return 2 * self.dim

    def __call__(
        self, rgb_features: jax.Array, depth_features: jax.Array | None
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Fuse the 1/16 feature maps.

        Args:
            rgb_features: F_rgb [B, h, w, C_r].
            depth_features: F_dep [B, h, w, C_d] (required).

        Returns:
            (F_f^0 [B, h, w, 2·dim], aux) with aux ``attention_rgb_to_depth`` (the map of F_f^d,
            queries from RGB, keys from depth) and ``attention_depth_to_rgb`` (the map of
            F_f^r), each [B, heads, h·w, h·w], rows summing to 1.
        """
        if depth_features is None:
            raise InputError("depth_features must be given to cross-modality fusion, got None")
        if rgb_features.shape[:3] != depth_features.shape[:3]:
            raise InputError(
                f"rgb_features {rgb_features.shape} and depth_features {depth_features.shape} "
                "must share [B, h, w]"
            )
        b, h, w, _ = rgb_features.shape
        head_dim = self.dim // self.heads

        def split_heads(t):
            return t.reshape(b, h * w, self.heads, head_dim).transpose(0, 2, 1, 3)  # [B,n,N,c]

        q_r, k_r, v_r = map(
            split_heads, jnp.split(self.rgb_qkv(rgb_features.reshape(b, h * w, -1)), 3, -1)
        )
        q_d, k_d, v_d = map(
            split_heads, jnp.split(self.depth_qkv(depth_features.reshape(b, h * w, -1)), 3, -1)
        )
        scale = 1.0 / math.sqrt(head_dim)
        attn_rd = jax.nn.softmax(jnp.einsum("bnqc,bnkc->bnqk", q_r, k_d) * scale, axis=-1)
        attn_dr = jax.nn.softmax(jnp.einsum("bnqc,bnkc->bnqk", q_d, k_r) * scale, axis=-1)
        fused_d = jnp.einsum("bnqk,bnkc->bnqc", attn_rd, v_d)  # F_f^d [B, heads, N, c]
        fused_r = jnp.einsum("bnqk,bnkc->bnqc", attn_dr, v_r)  # F_f^r [B, heads, N, c]
        if self.residual:
            fused_d = fused_d + v_r  # the RGB query token keeps its own value
            fused_r = fused_r + v_d  # the depth query token keeps its own value

        def merge_heads(t):
            return t.transpose(0, 2, 1, 3).reshape(b, h, w, self.dim)  # [B, h, w, dim]

        fused = jnp.concatenate([merge_heads(fused_d), merge_heads(fused_r)], axis=-1)
        aux = {"attention_rgb_to_depth": attn_rd, "attention_depth_to_rgb": attn_dr}
        return fused, aux


class ConcatFusion(nnx.Module):
    """EFF off: concatenate the 1/16 features along channels (no parameters)."""

    def __init__(self, rgb_channels: int, depth_channels: int):
        self.rgb_channels = rgb_channels
        self.depth_channels = depth_channels

    @property
    def out_channels(self) -> int:
        return self.rgb_channels + self.depth_channels

    def __call__(
        self, rgb_features: jax.Array, depth_features: jax.Array | None
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """[B, h, w, C_r] (+ [B, h, w, C_d]) → ([B, h, w, C_r + C_d], {})."""
        if depth_features is None:
            if self.depth_channels:
                raise InputError("depth_features must be given (use_esd=True), got None")
            return rgb_features, {}
        if rgb_features.shape[:3] != depth_features.shape[:3]:
            raise InputError(
                f"rgb_features {rgb_features.shape} and depth_features {depth_features.shape} "
                "must share [B, h, w]"
            )
        return jnp.concatenate([rgb_features, depth_features], axis=-1), {}
