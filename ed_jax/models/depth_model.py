"""The full network: text branch and image branch around one shared depth decoder.

Text branch (paper §4.1, trained with probability p):
    text feature → ``text_vae`` → (mu, sigma); eps ~ N(0, I) on the 1/16 grid;
    z = mu + eps·sigma → ``decoder`` → depth.
Image branch (§4.2, probability 1 − p, text VAE frozen):
    rgb → ``rgb_encoder``; embodied depth → ``depth_encoder``; 1/16 features → ``fusion``;
    (fused, mu, sigma) → ``sampler`` → eps~; z~ = mu + eps~·sigma → ``decoder`` → depth.

Ablation rows of the paper's Table 6 (``ModelConfig`` switches ESD, EFF, TD, DD), precisely:

1. none on — image-only encoder–decoder: ``rgb_encoder`` → ``fusion`` (parameter-free
   pass-through of the RGB 1/16 features) → ``sampler`` (unconditioned) → z = eps~ →
   ``decoder``. No ``depth_encoder`` (None), no ``text_vae`` (None); mu and sigma are ignored
   (mu = 0, sigma = 1 implicitly); ``text_branch`` raises. Embodied depth is ignored.
2. ESD — as row 1 plus ``depth_encoder`` on the embodied scene depth; ``fusion`` concatenates
   the two 1/16 feature maps (no parameters); decoder skips carry both encoders' features
   (the RGB ones only at the scales in ``rgb_skip_scales``).
3. ESD + EFF — ``fusion`` is the exchanged-query cross-attention (parameters ``rgb_qkv``,
   ``depth_qkv``; attention maps in aux). Still no text.
4. ESD + EFF + TD — adds ``text_vae``; the sampler is conditioned on (mu, sigma) and
   z~ = mu + eps~·sigma; ``text_branch`` exists. The text is the caption only.
5. ESD + EFF + TD + DD — the full model; same parameters as row 4, the text now also holds the
   depth descriptions (the switch acts in the data pipeline: ``combine_text(use_depth=...)``).

The text VAE's input is set by ``ModelConfig.text_encoder``: a cached frozen-encoder feature
("frozen", the paper's), or token ids through a text encoder trained with the text step
("finetune": ``text_encoder``, the ``tiny`` CLIP-style transformer; "embedding":
``text_embedding``, a pooled token embedding). Every method's ``text_feature`` argument is
that input: float [B, F] features, or int token ids [B, T] for a trained encoder.

``parameter_group`` maps state paths to the optimiser groups "text" (text_vae and a trained
text encoder), "image"
(rgb_encoder, depth_encoder, fusion, sampler) and "decoder" (decoder).
"""

from __future__ import annotations

import typing

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.config import LATENT_STRIDE, SKIP_SCALES, ModelConfig
from ed_jax.models.decoder import DepthDecoder
from ed_jax.models.encoders import (
    EMBODIED_DEPTH_CHANNELS,
    RestormerEncoder,
    normalize_embodied_depth,
    normalize_rgb,
)
from ed_jax.models.fusion import ConcatFusion, CrossModalityFusion
from ed_jax.models.sampler import ConditionalSampler
from ed_jax.models.text_vae import TextVAE, reparameterize
from ed_jax.text.text_encoder import TextEncoder, text_encoder_config
from ed_jax.text.token_embedding import PooledTokenEmbedding

#: Top-level submodule name → optimiser group.
PARAMETER_GROUPS = {
    "text_vae": "text",
    "text_encoder": "text",
    "text_embedding": "text",
    "rgb_encoder": "image",
    "depth_encoder": "image",
    "fusion": "image",
    "sampler": "image",
    "decoder": "decoder",
}


def parameter_group(path) -> str:
    """Optimiser group of an nnx state path.

    Args:
        path: a state path as yielded by ``nnx.to_flat_state(state)`` /
            ``jax.tree_util`` key paths, e.g. ``("decoder", "stages", 0, ...)``, or a string
            ``"decoder/stages/0/..."`` (also "." separated).

    Returns:
        "text", "image" or "decoder".
    """
    if isinstance(path, str):
        first = path.replace(".", "/").split("/")[0]
    else:
        try:
            head = tuple(path)[0]
        except (TypeError, IndexError):
            raise InputError(f"path must be a non-empty state path, got {path!r}") from None
        # jax key-path entries (DictKey, GetAttrKey) wrap the name.
        first = getattr(head, "key", getattr(head, "name", head))
    if first not in PARAMETER_GROUPS:
        raise InputError(f"path must start with one of {sorted(PARAMETER_GROUPS)}, got {path!r}")
    return PARAMETER_GROUPS[first]


def text_branch_reads(path, config: ModelConfig | None) -> bool:
    """Whether the text branch reads the decoder parameter at state ``path``.

    The text branch decodes z without encoder skips, without the embodied prior unless
    ``text_branch_prior``, and never with the prior trust; the parameters of those parts
    (``skip_projections``, ``prior_gain``, ``prior_gate``, ``prior_trust``) get a
    structurally zero gradient on a text step, on which Adam's momentum would still move them.
    The train step can leave them, and their Adam moments, as they are.
    """
    names = {str(getattr(key, "key", getattr(key, "name", key))) for key in path}
    if "skip_projections" in names:
        return False
    if "prior_trust" in names:  # image branch only
        return False
    if names & {"prior_gain", "prior_gate"}:
        return config is not None and config.text_branch_has_prior
    return True


def rgb_to_unit(image) -> jax.Array:
    """uint8 [B, H, W, 3] → float32 in [0, 1] (float input is assumed in [0, 1])."""
    if image.dtype == jnp.uint8:
        return image.astype(jnp.float32) / 255.0
    return image.astype(jnp.float32)


class DepthSamples(typing.NamedTuple):
    """K depth samples from the latent and their per-pixel statistics (metres)."""

    samples: jax.Array  # [K, B, H, W]
    mean: jax.Array  # [B, H, W]
    std: jax.Array  # [B, H, W], population std over the K samples


class DepthModel(nnx.Module):
    """Vision-language embodied depth network (see the module docstring for the rows)."""

    def __init__(self, config: ModelConfig, *, rngs: nnx.Rngs):
        if not isinstance(config, ModelConfig):
            raise InputError(f"config must be a ModelConfig, got {type(config).__name__}")
        self.config = config
        c = config
        self.text_vae = (
            TextVAE(c.text_vae_input_dim, c.text_hidden_dims, c.latent_dim, rngs=rngs)
            if c.uses_text
            else None
        )
        # A trained text encoder (issue 18 item 5); None when the input is a cached feature.
        text_encoder = text_embedding = None
        if c.text_encoder_trained and c.text_encoder == "finetune":
            encoder_config = text_encoder_config(
                "tiny", vocab_size=c.text_vocab_size, output_dim=c.text_feature_dim
            )
            text_encoder = TextEncoder(encoder_config, rngs=rngs)
        elif c.text_encoder_trained:
            text_embedding = PooledTokenEmbedding(
                c.text_vocab_size, c.text_embedding_dim, rngs=rngs
            )
        self.text_encoder, self.text_embedding = text_encoder, text_embedding
        blocks_heads = (c.encoder_blocks, c.encoder_heads, c.ffn_expansion)
        self.rgb_encoder = RestormerEncoder(3, c.encoder_widths, *blocks_heads, rngs=rngs)
        self.depth_encoder = (
            RestormerEncoder(EMBODIED_DEPTH_CHANNELS, c.depth_widths, *blocks_heads, rngs=rngs)
            if c.use_esd
            else None
        )
        top = c.encoder_widths[-1]
        depth_top = c.depth_widths[-1] if c.use_esd else 0
        if c.use_eff:
            self.fusion = CrossModalityFusion(
                top,
                depth_top,
                c.fusion_dim,
                c.fusion_heads,
                residual=c.fusion_residual,
                rngs=rngs,
            )
        else:
            self.fusion = ConcatFusion(top, depth_top)
        self.sampler = ConditionalSampler(
            self.fusion.out_channels,
            c.latent_dim,
            c.sampler_width,
            c.sampler_blocks,
            c.sampler_heads,
            c.ffn_expansion,
            conditioned=c.uses_text,
            predicts_scale=c.eps_distribution == "gaussian",
            rngs=rngs,
        )
        skip_channels = None
        if c.decoder_skips:
            per_level = [
                w if c.skip_has_rgb(scale) else 0
                for w, scale in zip(c.encoder_widths[-2::-1], SKIP_SCALES, strict=True)
            ]  # 1/8, 1/4, 1/2, 1
            depth_per_level = c.depth_widths[-2::-1] if c.use_esd else (0,) * len(per_level)
            skip_channels = tuple(w + dw for w, dw in zip(per_level, depth_per_level, strict=True))
        self.decoder = DepthDecoder(
            c.latent_dim,
            c.decoder_widths,
            c.decoder_blocks,
            c.decoder_heads,
            c.ffn_expansion,
            min_depth=c.min_depth,
            max_depth=c.max_depth,
            initial_depth=c.initial_depth,
            skip_channels=skip_channels,
            embodied_prior=c.has_embodied_prior,
            prior_gate=c.prior_gate and c.has_embodied_prior,
            prior_trust=c.has_prior_trust,
            rngs=rngs,
        )

    @staticmethod
    def parameter_group(path) -> str:
        """Optimiser group ("text" | "image" | "decoder") of a state path; see module function."""
        return parameter_group(path)

    # ------------------------------------------------------------------ text side

    def text_prior(self, text_feature, batch_size: int):
        """(mu, sigma, log_var) [B, d] from the text VAE, or N(0, I) for models without text.

        Table 6 rows 1–3 have no text VAE; their latent is then z = eps~ (mu = 0, sigma = 1).
        """
        if self.text_vae is not None:
            return self.encode_text(text_feature)
        zeros = jnp.zeros((batch_size, self.config.latent_dim), jnp.float32)
        return zeros, jnp.ones_like(zeros), zeros

    def encode_text(self, text_feature: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Text input → (mu [B, d], sigma [B, d], log_var [B, d]).

        Args:
            text_feature: float [B, F] cached features (``text_encoder="frozen"``) or int
                token ids [B, T] (the trained encoders, "finetune" and "embedding").
        """
        if self.text_vae is None:
            raise InputError(
                "this model has no text VAE (use_td=False and use_dd=False, Table 6 rows 1-3)"
            )
        mode = self.config.text_encoder
        is_tokens = jnp.issubdtype(jnp.asarray(text_feature).dtype, jnp.integer)
        if self.config.text_encoder_trained != is_tokens:
            want = "int token ids [B, T]" if self.config.text_encoder_trained else "float [B, F]"
            raise InputError(
                f"text_feature must be {want} for text_encoder={mode!r}, got "
                f"{jnp.asarray(text_feature).dtype} {tuple(jnp.shape(text_feature))}"
            )
        if self.text_encoder is not None:
            text_feature = self.text_encoder(text_feature)  # [B, text_feature_dim], L2-normalised
        elif self.text_embedding is not None:
            text_feature = self.text_embedding(text_feature)  # [B, text_embedding_dim]
        return self.text_vae(text_feature)

    def text_branch(
        self,
        text_feature: jax.Array,
        key: jax.Array,
        embodied_depth: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """Depth from text alone: z = mu + eps·sigma with eps ~ N(0, I) on the 1/16 grid.

        Args:
            text_feature: [B, F] CLIP text features, or int token ids [B, T] for a trained
                text encoder (see ``encode_text``).
            key: PRNG key for eps; None decodes the posterior mean z = mu (eps = 0): what the
                sentences alone say, with no sampling noise.
            embodied_depth: [B, H, W] metres at ``config.image_size`` (0 = invalid); required
                with ``text_branch_prior`` (the decoder then starts from it, as on the image
                branch), ignored otherwise.

        Returns:
            (depth [B, H, W] metres at ``config.image_size``, aux with ``mu``, ``sigma``,
            ``log_var`` [B, d], ``eps`` and ``z`` [B, H/16, W/16, d], ``depth_logits``).
        """
        prior = None
        if self.config.text_branch_has_prior:
            expected = (text_feature.shape[0], *self.config.image_size)
            if embodied_depth is None or embodied_depth.shape != expected:
                shape = None if embodied_depth is None else embodied_depth.shape
                raise InputError(
                    f"embodied_depth must be {list(expected)} (text_branch_prior), got {shape}"
                )
            prior = jnp.asarray(embodied_depth, jnp.float32)
        mu, sigma, log_var = self.encode_text(text_feature)
        h, w = self.config.latent_grid
        shape = (mu.shape[0], h, w, self.config.latent_dim)
        eps = jnp.zeros(shape, mu.dtype) if key is None else jax.random.normal(key, shape, mu.dtype)
        z = reparameterize(mu, sigma, eps)
        depth, decoder_aux = self.decoder(z, None, prior)
        aux = {"mu": mu, "sigma": sigma, "log_var": log_var, "eps": eps, "z": z, **decoder_aux}
        return depth, aux

    # ----------------------------------------------------------------- image side

    def _image_latent(self, rgb, embodied_depth, mu, sigma, key=None):
        """Encoders, fusion and sampler: returns (eps~, z~, decoder skips, aux).

        With a Gaussian sampler and a ``key``, eps~ is a sample around the predicted mean;
        without a key it is the mean. The aux holds ``eps_mean`` and ``eps_log_scale`` then.
        """
        c = self.config
        if rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise InputError(f"rgb must be [B, H, W, 3] in [0, 1], got shape {rgb.shape}")
        b, height, width, _ = rgb.shape
        if height % LATENT_STRIDE or width % LATENT_STRIDE:
            raise InputError(
                f"rgb height and width must be divisible by {LATENT_STRIDE}, got {(height, width)}"
                " (crop or pad the image first)"
            )
        # Validate everything before any compute, so bad calls fail fast and clearly.
        if self.depth_encoder is not None and (
            embodied_depth is None or embodied_depth.shape != (b, height, width)
        ):
            shape = None if embodied_depth is None else embodied_depth.shape
            raise InputError(f"embodied_depth must be [{b}, {height}, {width}], got {shape}")
        if c.uses_text and (mu is None or sigma is None):
            raise InputError("mu and sigma [B, d] are required when the model uses text")
        rgb_features = self.rgb_encoder(normalize_rgb(rgb))
        depth_features = None
        if self.depth_encoder is not None:
            depth_input = normalize_embodied_depth(embodied_depth, c.max_depth)
            depth_features = self.depth_encoder(depth_input)
        fused, fusion_aux = self.fusion(
            rgb_features[-1], None if depth_features is None else depth_features[-1]
        )
        aux = {"rgb_features": rgb_features, "fused": fused, **fusion_aux}
        if depth_features is not None:
            aux["depth_features"] = depth_features
        if c.uses_text:
            # The text VAE is frozen on the image step (paper §4.2): no gradient reaches it
            # through mu or sigma, whoever computed them.
            mu = jax.lax.stop_gradient(jnp.asarray(mu, jnp.float32))
            sigma = jax.lax.stop_gradient(jnp.asarray(sigma, jnp.float32))
            prediction = self.sampler(fused, mu, sigma)
        else:
            prediction = self.sampler(fused)
        eps = prediction.mean
        if prediction.log_scale is not None:
            aux.update(eps_mean=prediction.mean, eps_log_scale=prediction.log_scale)
            if key is not None:
                noise = jax.random.normal(key, eps.shape, eps.dtype)
                eps = eps + jnp.exp(prediction.log_scale) * noise
        if c.uses_text:
            z = reparameterize(mu, sigma, eps)
            aux.update(mu=mu, sigma=sigma, log_var=2.0 * jnp.log(sigma))
        else:
            z = eps  # no text: mu = 0, sigma = 1
        skips = None
        if c.decoder_skips:
            skips = []
            for level in range(len(rgb_features) - 2, -1, -1):  # 1/8, 1/4, 1/2, 1
                maps = [rgb_features[level]] if c.skip_has_rgb(2**level) else []
                if depth_features is not None:
                    maps.append(depth_features[level])
                skips.append(jnp.concatenate(maps, axis=-1))
        aux.update(eps=eps, z=z)
        return eps, z, skips, aux

    def _prior(self, embodied_depth):
        """The decoder's embodied prior [B, H, W] metres, or None (see ``embodied_prior`` and
        ``prior_trust``)."""
        if not self.config.decoder_reads_prior:
            return None
        return jnp.asarray(embodied_depth, jnp.float32)

    def image_branch(
        self,
        rgb: jax.Array,
        embodied_depth: jax.Array | None,
        mu: jax.Array | None,
        sigma: jax.Array | None,
        key: jax.Array | None = None,
    ) -> tuple[jax.Array, dict]:
        """Depth from the image, conditioned on the (frozen) text latent.

        Args:
            rgb: [B, H, W, 3] float in [0, 1]; H, W divisible by 16 (any such size).
            embodied_depth: [B, H, W] metres, 0 = invalid (required with use_esd; ignored
                otherwise, may be None).
            mu: [B, d] text-VAE mean (required with text; ignored without). Gradients are
                stopped: the image branch never trains the text VAE.
            sigma: [B, d] text-VAE standard deviation (same).
            key: PRNG key for the Gaussian sampler's draw (``eps_distribution="gaussian"``,
                the training step passes one); None decodes the predicted mean. Ignored by
                the point sampler.

        Returns:
            (depth [B, H, W] metres, aux) with ``eps`` (the decoded one) and ``z``
            [B, H/16, W/16, d], ``eps_mean`` and ``eps_log_scale`` (Gaussian sampler), ``mu``,
            ``sigma``, ``log_var`` (with text), ``rgb_features`` / ``depth_features`` (5 maps
            each), ``fused`` [B, H/16, W/16, C], the fusion attention maps (with EFF) and
            ``depth_logits``.
        """
        _, _, skips, aux = self._image_latent(rgb, embodied_depth, mu, sigma, key)
        depth, decoder_aux = self.decoder(aux["z"], skips, self._prior(embodied_depth))
        aux.update(decoder_aux)
        return depth, aux

    def predict(
        self,
        rgb: jax.Array,
        embodied_depth: jax.Array | None = None,
        text_feature: jax.Array | None = None,
    ) -> jax.Array:
        """Inference: text feature → (mu, sigma) → image branch. Returns depth [B, H, W] metres."""
        mu = sigma = None
        if self.config.uses_text:
            if text_feature is None:
                raise InputError("text_feature [B, F] is required when the model uses text")
            mu, sigma, _ = self.encode_text(text_feature)
        return self.image_branch(rgb, embodied_depth, mu, sigma)[0]

    def sample_depths(
        self,
        key: jax.Array,
        num_samples: int,
        *,
        text_feature: jax.Array | None = None,
        rgb: jax.Array | None = None,
        embodied_depth: jax.Array | None = None,
        temperature: float = 1.0,
    ) -> DepthSamples:
        """K depth samples from the latent, for a per-pixel uncertainty map (our addition).

        Without ``rgb`` the samples are the text prior's: z_k = mu + eps_k·sigma, eps_k ~ N(0, I)
        (K outputs of the text branch). With ``rgb`` they are image-conditioned: the sampler's
        eps~ is perturbed, eps_k = eps~ + temperature·scale·n_k with n_k ~ N(0, I), and
        z_k = mu + eps_k·sigma (z_k = eps_k without text), decoded with the image's skips.
        The point sampler has scale 1: the spread then measures how much the depth moves
        within the text VAE's posterior around the image's choice. The Gaussian sampler
        (``eps_distribution="gaussian"``) uses its own predicted scale per cell and channel.
        Temperature 0 returns K copies of ``image_branch``.

        Args:
            key: PRNG key.
            num_samples: K ≥ 1.
            text_feature: [B, F] (required when the model uses text).
            rgb: [B, H, W, 3] in [0, 1] or None.
            embodied_depth: [B, H, W] metres (with rgb and use_esd; also without rgb when
                the text branch has the embodied prior).
            temperature: ≥ 0, noise scale of the image-conditioned samples.

        Returns:
            DepthSamples(samples [K, B, H, W], mean [B, H, W], std [B, H, W]) in metres.
        """
        if not isinstance(num_samples, int) or num_samples < 1:
            raise InputError(f"num_samples must be an int >= 1, got {num_samples!r}")
        if not temperature >= 0:
            raise InputError(f"temperature must be >= 0, got {temperature!r}")
        mu = sigma = None
        if self.config.uses_text:
            if text_feature is None:
                raise InputError("text_feature [B, F] is required when the model uses text")
            mu, sigma, _ = self.encode_text(text_feature)
        skips = None
        if rgb is None:
            if mu is None:
                raise InputError("rgb is required: a model without text has no text prior")
            h, w = self.config.latent_grid
            noise = jax.random.normal(key, (num_samples, mu.shape[0], h, w, mu.shape[-1]))
            z = mu[None, :, None, None, :] + noise * sigma[None, :, None, None, :]
        else:
            eps, _, skips, aux = self._image_latent(rgb, embodied_depth, mu, sigma)
            noise = jax.random.normal(key, (num_samples, *eps.shape), eps.dtype)
            if "eps_log_scale" in aux:
                noise = noise * jnp.exp(aux["eps_log_scale"])[None]
            eps_k = eps[None] + temperature * noise  # [K, B, h, w, d]
            if mu is None:
                z = eps_k
            else:
                z = mu[None, :, None, None, :] + eps_k * sigma[None, :, None, None, :]
        k, b = z.shape[:2]
        z = z.reshape(k * b, *z.shape[2:])  # [K·B, h, w, d]
        if skips is not None:
            skips = [
                jnp.broadcast_to(s[None], (k, *s.shape)).reshape(k * b, *s.shape[1:]) for s in skips
            ]
        prior = None
        if self.config.text_branch_has_prior or (
            self.config.decoder_reads_prior and rgb is not None
        ):
            if embodied_depth is None:
                raise InputError("embodied_depth [B, H, W] is required: the decoder starts from it")
            prior = jnp.broadcast_to(embodied_depth[None], (k, *embodied_depth.shape))
            prior = prior.reshape(k * b, *embodied_depth.shape[1:])  # [K·B, H, W]
        depth, _ = self.decoder(z, skips, prior)
        samples = depth.reshape(k, b, *depth.shape[1:])  # [K, B, H, W]
        return DepthSamples(samples, samples.mean(axis=0), samples.std(axis=0))


def count_parameters(module: nnx.Module | None) -> int:
    """Number of scalar parameters (nnx.Param leaves) in ``module`` (0 for None)."""
    if module is None:
        return 0
    return int(sum(x.size for x in jax.tree.leaves(nnx.state(module, nnx.Param))))
