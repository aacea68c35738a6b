"""Flax NNX network of the paper's §4: one file per component, assembled in ``DepthModel``."""

from ed_jax.models.config import (
    LATENT_STRIDE,
    ModelConfig,
    ablation_switches,
    latent_grid_size,
    model_config,
)
from ed_jax.models.decoder import DepthDecoder
from ed_jax.models.depth_model import (
    PARAMETER_GROUPS,
    DepthModel,
    DepthSamples,
    count_parameters,
    parameter_group,
)
from ed_jax.models.encoders import RestormerEncoder, normalize_embodied_depth, normalize_rgb
from ed_jax.models.fusion import ConcatFusion, CrossModalityFusion
from ed_jax.models.restormer import (
    ChannelAttention,
    Downsample,
    GatedFeedForward,
    RestormerBlock,
    RestormerStage,
    Upsample,
    pixel_shuffle,
    pixel_unshuffle,
)
from ed_jax.models.sampler import ConditionalSampler
from ed_jax.models.text_vae import TextVAE, gaussian_kl, reparameterize

__all__ = [
    "LATENT_STRIDE",
    "PARAMETER_GROUPS",
    "ChannelAttention",
    "ConcatFusion",
    "ConditionalSampler",
    "CrossModalityFusion",
    "DepthDecoder",
    "DepthModel",
    "DepthSamples",
    "Downsample",
    "GatedFeedForward",
    "ModelConfig",
    "RestormerBlock",
    "RestormerEncoder",
    "RestormerStage",
    "TextVAE",
    "Upsample",
    "ablation_switches",
    "count_parameters",
    "gaussian_kl",
    "latent_grid_size",
    "model_config",
    "normalize_embodied_depth",
    "normalize_rgb",
    "parameter_group",
    "pixel_shuffle",
    "pixel_unshuffle",
    "reparameterize",
]
