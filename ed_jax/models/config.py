"""Network configuration: one frozen dataclass and three presets.

The paper (§4) names the components but gives few sizes: the text VAE (1024 → 512 → 256 → 128),
the latent size d = 128 and the 1/16-resolution latent grid (from WorDepth). Everything else in
the ``paper`` preset is taken from the Restormer paper (Zamir et al. 2022: width 48, blocks
4/6/6/8, heads 1/2/4/8, GDFN expansion 2.66) and extended by one level to reach 1/16.

Parameter counts (``python -m experiments.bench.model``; ablation row 5, all switches on):
``tiny`` 108,233; ``small`` 2,007,021 (its ``prior_trust`` has 73; 2,007,022 with
``embodied_prior`` and ``prior_gate`` instead);
``paper`` 96,392,901 (the embodied-depth encoder reads 2 channels: log depth and validity).
"""

from __future__ import annotations

import dataclasses

from ed_jax.errors import InputError

#: Encoder levels are at scales 1, 1/2, 1/4, 1/8, 1/16 of the input: four 2× downsamplings.
NUM_LEVELS = 5
#: Total downsampling factor between the input image and the latent grid.
LATENT_STRIDE = 2 ** (NUM_LEVELS - 1)
#: ``ModelConfig.text_encoder`` values: the frozen (cached) feature, or a trained encoder.
TEXT_ENCODER_MODES = ("frozen", "finetune", "embedding")
#: ``ModelConfig.eps_distribution`` values: the paper's point eps~, or a Gaussian around it.
EPS_DISTRIBUTIONS = ("point", "gaussian")
#: Downsampling factors of the decoder's skip connections, coarsest first (1/8 … 1).
SKIP_SCALES = tuple(2**level for level in range(NUM_LEVELS - 2, -1, -1))


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """Sizes and ablation switches of :class:`ed_jax.models.DepthModel`.

    Attributes:
        image_size: (H, W) pixels the model is built for; both divisible by 16. The text branch
            decodes at this size; the image branch accepts any size divisible by 16.
        latent_dim: d, channels of the latent grid z [B, H/16, W/16, d] (paper: 128).
        text_feature_dim: size of the CLIP text feature fed to the text VAE (RN50: 1024).
        text_hidden_dims: hidden widths of the two text-VAE MLPs (paper: 512, 256).
        text_encoder: what turns the text into the text VAE's input (issue 18 item 5):
            "frozen" (the paper's): a cached feature [B, text_feature_dim] of a frozen
            encoder (``text.*`` settings); "finetune": the ``tiny`` CLIP-style encoder
            (``text_encoder`` submodule, output text_feature_dim) trained with the text
            step; "embedding": a learned token embedding with masked mean pooling
            (``text_embedding``, ``ed_jax.text.token_embedding``), width
            text_embedding_dim. The two trainable ones read token ids int32 [B, 77]
            (batch key ``text_feature``, see ``DepthModel.encode_text``) and belong to the
            text step's parameter group.
        text_vocab_size: token ids the trainable text encoders have rows for (default: the
            bundled vocabulary's 778; 49408 for CLIP's); a larger tokenizer is refused.
        text_embedding_dim: width of the pooled token embedding (text_encoder="embedding").
        max_depth: metres; output cap and divisor normalising the embodied depth input.
        min_depth: metres; output floor so predictions stay strictly positive (KITTI eval 1e-3).
        initial_depth: metres; the decoder's output bias starts at this depth everywhere.
        encoder_widths: channels of each of the 5 encoder levels (1 … 1/16); levels 2–5 must be
            divisible by 4 (Restormer downsampling is conv to C/4 then pixel-unshuffle).
        depth_encoder_widths: channels of the embodied-depth encoder's 5 levels, or None for
            ``encoder_widths`` (same rules; ``encoder_blocks`` and ``encoder_heads`` apply to
            both encoders).
        encoder_blocks: Restormer blocks per encoder level (0 = that level only convolves).
        encoder_heads: MDTA heads per encoder level (must divide the level's width).
        ffn_expansion: GDFN hidden-width factor (Restormer: 2.66).
        fusion_dim: d_k, width of each modality's Q, K and V in the cross-attention fusion.
        fusion_heads: attention heads of the fusion (1 = the paper's equations exactly).
        fusion_residual: add each query token's own value to its attention output (see
            ``ed_jax.models.fusion``; off = the paper's equations exactly).
        sampler_width: channels of the conditional sampler's transformer blocks.
        sampler_blocks: number of Restormer blocks in the conditional sampler.
        sampler_heads: MDTA heads in the conditional sampler.
        eps_distribution: what the sampler predicts per grid cell (our addition, issue 18
            item 6). "point" (the paper's and WorDepth's): eps~ itself; the image step
            regularises the batch statistics of eps~ toward N(0, 1). "gaussian": a mean eps~
            and a log scale s; the image step decodes the reparameterised sample
            eps~ + exp(s)·n, n ~ N(0, I), and pays the per-cell KL(N(eps~, exp(2s)) ‖ N(0, I))
            instead (same ``eps_kl_weight``); inference decodes the mean, and
            ``sample_depths`` draws from the predicted Gaussian, so the uncertainty map is
            learned rather than an isotropic perturbation.
        decoder_widths: channels of the 5 decoder levels from 1/16 up to full resolution.
        decoder_blocks: Restormer blocks per decoder level (1/16 first; 0 allowed).
        decoder_heads: MDTA heads per decoder level (1/16 first).
        decoder_skips: add encoder features to the decoder on the image branch only (the text
            branch never sees them, so the decoder weights are truly shared).
        rgb_skip_scales: with use_esd, the decoder skips (scales 8, 4, 2, 1 = 1/8 … full
            resolution) that carry the RGB encoder's features as well as the embodied depth's;
            the others carry the embodied depth's only. Without use_esd every skip is RGB.
        embodied_prior: the image branch's output logits start from the embodied depth's
            (a learnable-gain output skip, see ``ed_jax.models.decoder``); acts only with
            use_esd (rows without the embodied depth input have no prior), so one preset
            serves every Table 6 row.
        text_branch_prior: the text branch's output logits start from the embodied depth as
            well (needs embodied_prior; our addition). The decoder is shared: with the prior on
            the image branch only, the image steps train its output as a correction to the
            embodied depth while the text steps train the same output as an absolute depth,
            and each text step moves the image branch away from its prior. With the prior on
            both branches, both train one thing — the correction — and the text branch
            predicts depth from the description and the camera's geometry. Measured on the
            small preset (row 5, 450 steps): val abs_rel 0.159 with it vs 0.152 without, so
            it stays off in every preset.
        prior_gate: scale the image branch's correction to the embodied prior per pixel by a
            learned gate in (0, 1) (needs embodied_prior; see ``ed_jax.models.decoder``).
        prior_trust: the image branch's output logits are a per-pixel blend of the embodied
            depth's and the head's, t·logit(prior) + (1 − t)·head, with a learned trust t in
            (0, 1) (see ``ed_jax.models.decoder``); an alternative to embodied_prior (set at
            most one of them); acts only with use_esd.
        use_esd: ESD, embodied scene depth as a second input with its own encoder.
        use_eff: EFF, exchanged-query cross-attention fusion (off: plain concatenation).
            Needs use_esd (there is nothing to fuse with otherwise).
        use_td: TD, caption text feeds the text VAE.
        use_dd: DD, depth descriptions feed the text VAE. The network cannot tell TD from DD
            (both arrive as one CLIP feature); the switches decide whether a text VAE exists and
            tell the data pipeline which sentences to combine.
    """

    image_size: tuple[int, int]
    latent_dim: int = 128
    text_feature_dim: int = 1024
    text_hidden_dims: tuple[int, ...] = (512, 256)
    text_encoder: str = "frozen"
    text_vocab_size: int = 778
    text_embedding_dim: int = 256
    max_depth: float = 80.0
    min_depth: float = 1e-3
    initial_depth: float = 10.0
    encoder_widths: tuple[int, ...] = (48, 96, 192, 384, 384)
    depth_encoder_widths: tuple[int, ...] | None = None
    encoder_blocks: tuple[int, ...] = (4, 6, 6, 8, 4)
    encoder_heads: tuple[int, ...] = (1, 2, 4, 8, 8)
    ffn_expansion: float = 2.66
    fusion_dim: int = 384
    fusion_heads: int = 1
    fusion_residual: bool = False
    sampler_width: int = 384
    sampler_blocks: int = 4
    sampler_heads: int = 8
    eps_distribution: str = "point"
    decoder_widths: tuple[int, ...] = (384, 384, 192, 96, 48)
    decoder_blocks: tuple[int, ...] = (4, 8, 6, 6, 4)
    decoder_heads: tuple[int, ...] = (8, 8, 4, 2, 1)
    decoder_skips: bool = True
    rgb_skip_scales: tuple[int, ...] = (8, 4, 2, 1)
    embodied_prior: bool = False
    text_branch_prior: bool = False
    prior_gate: bool = False
    prior_trust: bool = False
    use_esd: bool = True
    use_eff: bool = True
    use_td: bool = True
    use_dd: bool = True

    def __post_init__(self):
        _check_image_size(self.image_size)
        for name in ("latent_dim", "text_feature_dim", "fusion_dim", "fusion_heads"):
            _check_positive_int(name, getattr(self, name))
        for name in ("sampler_width", "sampler_blocks", "sampler_heads"):
            _check_positive_int(name, getattr(self, name))
        if self.text_encoder not in TEXT_ENCODER_MODES:
            raise InputError(
                f"text_encoder must be one of {TEXT_ENCODER_MODES}, got {self.text_encoder!r}"
            )
        if self.eps_distribution not in EPS_DISTRIBUTIONS:
            raise InputError(
                f"eps_distribution must be one of {EPS_DISTRIBUTIONS}, "
                f"got {self.eps_distribution!r}"
            )
        for name in ("text_vocab_size", "text_embedding_dim"):
            _check_positive_int(name, getattr(self, name))
        for name in ("encoder_widths", "encoder_heads", "decoder_widths", "decoder_heads"):
            _check_levels(name, getattr(self, name))
        for name in ("encoder_blocks", "decoder_blocks"):
            _check_levels(name, getattr(self, name), minimum=0)
        if not self.text_hidden_dims or any(
            not isinstance(w, int) or w <= 0 for w in self.text_hidden_dims
        ):
            raise InputError(
                f"text_hidden_dims must be positive ints, got {self.text_hidden_dims!r}"
            )
        if self.depth_encoder_widths is not None:
            _check_levels("depth_encoder_widths", self.depth_encoder_widths)
        for name in ("encoder_widths", "depth_encoder_widths"):
            widths = getattr(self, name)
            if widths is None:
                continue
            for level, (width, heads) in enumerate(zip(widths, self.encoder_heads, strict=True)):
                if width % heads:
                    raise InputError(f"encoder_heads[{level}]={heads} must divide {name} {width}")
                if level > 0 and width % 4:
                    raise InputError(f"{name}[{level}]={width} must be divisible by 4")
        for level, (width, heads) in enumerate(
            zip(self.decoder_widths, self.decoder_heads, strict=True)
        ):
            if width % heads:
                raise InputError(f"decoder_heads[{level}]={heads} must divide width {width}")
        if self.sampler_width % self.sampler_heads:
            raise InputError(
                f"sampler_heads={self.sampler_heads} must divide sampler_width {self.sampler_width}"
            )
        if self.fusion_dim % self.fusion_heads:
            raise InputError(
                f"fusion_heads={self.fusion_heads} must divide fusion_dim {self.fusion_dim}"
            )
        if not self.ffn_expansion > 0:
            raise InputError(f"ffn_expansion must be > 0, got {self.ffn_expansion!r}")
        if not 0 < self.min_depth < self.initial_depth < self.max_depth:
            raise InputError(
                "need 0 < min_depth < initial_depth < max_depth, got "
                f"min_depth={self.min_depth!r}, initial_depth={self.initial_depth!r}, "
                f"max_depth={self.max_depth!r}"
            )
        if not isinstance(self.rgb_skip_scales, tuple | list) or not set(
            self.rgb_skip_scales
        ) <= set(SKIP_SCALES):
            raise InputError(
                f"rgb_skip_scales must be a subset of {SKIP_SCALES}, got {self.rgb_skip_scales!r}"
            )
        # One spelling per set of scales (coarsest first, no repeats), so equal settings give
        # equal configs and config.json files.
        scales = tuple(sorted(set(self.rgb_skip_scales), reverse=True))
        object.__setattr__(self, "rgb_skip_scales", scales)
        if self.text_branch_prior and not self.embodied_prior:
            raise InputError("text_branch_prior=True needs embodied_prior=True")
        if self.prior_gate and not self.embodied_prior:
            raise InputError("prior_gate=True needs embodied_prior=True")
        if self.prior_trust and self.embodied_prior:
            raise InputError(
                "prior_trust=True replaces embodied_prior=True: set at most one of them"
            )
        if self.use_eff and not self.use_esd:
            raise InputError("use_eff=True needs use_esd=True: fusion needs the depth modality")

    @property
    def uses_text(self) -> bool:
        """Whether the model has a text VAE and a text branch (TD or DD on)."""
        return self.use_td or self.use_dd

    @property
    def text_encoder_trained(self) -> bool:
        """Whether the text encoder is trained with the text step (it then reads token ids)."""
        return self.uses_text and self.text_encoder != "frozen"

    @property
    def text_vae_input_dim(self) -> int:
        """Size of the text VAE's input feature for the configured ``text_encoder``."""
        return (
            self.text_embedding_dim if self.text_encoder == "embedding" else self.text_feature_dim
        )

    @property
    def has_embodied_prior(self) -> bool:
        """Whether the decoder adds the embodied prior (embodied_prior and use_esd)."""
        return self.embodied_prior and self.use_esd

    @property
    def has_prior_trust(self) -> bool:
        """Whether the decoder blends its output with the embodied prior (prior_trust, use_esd)."""
        return self.prior_trust and self.use_esd

    @property
    def decoder_reads_prior(self) -> bool:
        """Whether the image branch's decoder reads the embodied depth (either prior form)."""
        return self.has_embodied_prior or self.has_prior_trust

    @property
    def text_branch_has_prior(self) -> bool:
        """Whether the text branch's decoder adds the embodied prior too."""
        return self.text_branch_prior and self.has_embodied_prior and self.uses_text

    @property
    def depth_widths(self) -> tuple[int, ...]:
        """Channels of the embodied-depth encoder's levels (``encoder_widths`` by default)."""
        return tuple(self.depth_encoder_widths or self.encoder_widths)

    def skip_has_rgb(self, scale: int) -> bool:
        """Whether the decoder skip at 1/``scale`` carries RGB features (see rgb_skip_scales)."""
        return not self.use_esd or scale in self.rgb_skip_scales

    @property
    def latent_grid(self) -> tuple[int, int]:
        """(h, w) = (H/16, W/16) of the latent grid at ``image_size``."""
        return latent_grid_size(self.image_size)

    @property
    def ablation_row(self) -> int | None:
        """Row of the paper's Table 6 these switches reproduce, or None for other mixes."""
        switches = (self.use_esd, self.use_eff, self.use_td, self.use_dd)
        return _TABLE6_ROWS.get(switches)


_TABLE6_ROWS = {
    (False, False, False, False): 1,
    (True, False, False, False): 2,
    (True, True, False, False): 3,
    (True, True, True, False): 4,
    (True, True, True, True): 5,
}


def ablation_switches(row: int) -> dict[str, bool]:
    """The four switches of Table 6 row ``row`` (1–5), as ``ModelConfig`` keyword arguments."""
    for switches, r in _TABLE6_ROWS.items():
        if r == row:
            return dict(zip(("use_esd", "use_eff", "use_td", "use_dd"), switches, strict=True))
    raise InputError(f"row must be one of 1..5 (paper Table 6), got {row!r}")


def latent_grid_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """(H/16, W/16) for an image size divisible by 16; ValueError otherwise."""
    _check_image_size(image_size)
    return image_size[0] // LATENT_STRIDE, image_size[1] // LATENT_STRIDE


def _check_image_size(image_size) -> None:
    ok = (
        isinstance(image_size, tuple | list)
        and len(image_size) == 2
        and all(isinstance(s, int) and s > 0 and s % LATENT_STRIDE == 0 for s in image_size)
    )
    if not ok:
        raise InputError(
            f"image_size must be (H, W) positive ints divisible by {LATENT_STRIDE} (the latent "
            f"grid is H/16 x W/16; crop or pad the image, e.g. KITTI's 352x1216 KB crop), "
            f"got {image_size!r}"
        )


def _check_positive_int(name: str, value) -> None:
    if not isinstance(value, int) or value <= 0:
        raise InputError(f"{name} must be a positive int, got {value!r}")


def _check_levels(name: str, values, minimum: int = 1) -> None:
    if (
        not isinstance(values, tuple | list)
        or len(values) != NUM_LEVELS
        or any(not isinstance(v, int) or v < minimum for v in values)
    ):
        raise InputError(f"{name} must be {NUM_LEVELS} ints >= {minimum}, got {values!r}")


_PRESETS = {
    # Tests: 32x64 images, widths 4-16; Restormer blocks only on the 1/16 grid (every code
    # path, few XLA ops: compile time dominates the test suite on CPU).
    "tiny": dict(
        image_size=(32, 64),
        latent_dim=8,
        text_hidden_dims=(32, 16),
        encoder_widths=(4, 8, 8, 16, 16),
        encoder_blocks=(0, 0, 0, 0, 1),
        encoder_heads=(1, 1, 2, 2, 2),
        fusion_dim=8,
        fusion_heads=1,
        sampler_width=16,
        sampler_blocks=1,
        sampler_heads=2,
        decoder_widths=(16, 16, 8, 8, 4),
        decoder_blocks=(1, 0, 0, 0, 0),
        decoder_heads=(2, 2, 1, 1, 1),
    ),
    # CPU training at 96x320 (KITTI KB crop scaled by ~0.27): ~2.6 M parameters.
    "small": dict(
        image_size=(96, 320),
        latent_dim=64,
        encoder_widths=(8, 16, 24, 48, 64),
        # The full-, 1/2- and 1/4-resolution levels only convolve: Restormer blocks there cost
        # most of the CPU step and add little at 96x320. Measured (row 5, 450 steps): dropping
        # the 1/4-level block (was (0, 0, 1, 1, 2)) makes the image step 25 % faster at val
        # abs_rel 0.1556 vs 0.1518 and test 0.1337 vs 0.1389.
        encoder_blocks=(0, 0, 0, 1, 2),
        # The embodied depth (two smooth channels) needs fewer features than RGB: half the
        # widths. Measured in the demo (450 steps): row 5 test abs_rel 0.1296 vs 0.1307 with
        # the RGB widths, and a cheaper image step.
        depth_encoder_widths=(4, 8, 12, 24, 32),
        encoder_heads=(1, 1, 1, 2, 4),
        fusion_dim=48,
        fusion_heads=1,
        sampler_width=64,
        sampler_blocks=2,
        sampler_heads=4,
        decoder_widths=(64, 48, 24, 8, 8),
        decoder_blocks=(1, 1, 1, 0, 0),
        decoder_heads=(4, 2, 1, 1, 1),
        # Measured on `val` (row 5, 150 steps, batch 4; log-depth input, data version 3):
        # abs_rel 0.3695 → 0.3411 with the fusion residual.
        fusion_residual=True,
        # No embodied prior at the output (nor its gate): with a nominal prior camera (data
        # version 4) the prior is as wrong as on real roads, and a network that starts from it
        # keeps too much of it. Row 5, 600 steps, val abs_rel over seeds 0-2: 0.2242 ± 0.0027
        # with prior and gate, 0.1983 ± 0.0069 without (docs/results.md). On data version 3,
        # whose prior was nearly exact, both had helped (val 0.3411 → 0.2829 with the prior at
        # 150 steps, 0.1556 → 0.1476 with the gate at 450).
        embodied_prior=False,
        prior_gate=False,
        # Instead, a per-pixel trust blends the output with the embodied depth (decoder.py).
        # Row 5, 600 steps, val abs_rel over seeds 0-2: 0.1934 ± 0.0055 with it, 0.1983 ±
        # 0.0068 without; lower on each seed (by 0.0027, 0.0088, 0.0034), d1 0.731 against 0.717.
        prior_trust=True,
        # No RGB features in the full-resolution skip: there they added RGB texture as speckle
        # to the correction of the embodied depth (road abs_rel 0.001 → ~0.02). Row 5, 300 steps,
        # lr 1e-3, val abs_rel: seed 0 0.1375 → 0.1335, seed 1 0.1349 → 0.1278; dropping the
        # 1/2-level RGB skip as well: 0.1386 (seed 0).
        rgb_skip_scales=(8, 4, 2),
    ),
    # KITTI KB crop 352x1216, d=128; the dataclass defaults are the paper setting.
    "paper": dict(image_size=(352, 1216)),
}


def model_config(name: str, **overrides) -> ModelConfig:
    """Preset ``name`` ("tiny", "small", "paper") with keyword overrides.

    Example:
        ``model_config("small", **ablation_switches(3))`` is Table 6 row 3 at CPU size.
    """
    if name not in _PRESETS:
        raise InputError(f"name must be one of {sorted(_PRESETS)}, got {name!r}")
    return ModelConfig(**{**_PRESETS[name], **overrides})
