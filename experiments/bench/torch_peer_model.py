"""The ``DepthModel`` network in plain PyTorch eager (NCHW): the benchmark's peer.

A module-for-module port of ``ed_jax.models`` (Restormer encoders, exchanged-query fusion,
conditional sampler, text VAE, shared decoder with the embodied prior and its gate) for
``ModelConfig`` presets with every ablation switch on (Table 6 row 5), which is what the
``small`` preset trains. Submodule and parameter names follow the JAX state paths
(``decoder/stages/0/blocks/0/attn/qkv/kernel`` ↔ ``decoder.stages.0.blocks.0.attn.qkv.weight``)
so that :func:`experiments.bench.torch_peer.load_jax_params` maps one onto the other by name.

The PyTorch idioms an engineer would write, not a transliteration of the XLA-friendly JAX:
grouped ``nn.Conv2d`` for the 3x3 depthwise convolutions (JAX: nine shifted multiply-adds,
same result), ``F.scaled_dot_product_attention`` for both attentions (the MDTA temperature
is folded into q, the scale set to 1), ``F.pixel_(un)shuffle`` (same channel order as the JAX
port by construction). Only the parity extra installs torch; nothing outside
``experiments/bench/torch_peer*.py`` imports this module.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ed_jax.errors import InputError
from ed_jax.models.config import SKIP_SCALES, ModelConfig
from ed_jax.models.encoders import EMBODIED_DEPTH_CHANNELS, EMBODIED_LOG_FLOOR


def _conv(in_ch: int, out_ch: int, kernel: int, *, bias: bool = False) -> nn.Conv2d:
    """'SAME'-padded stride-1 convolution (odd kernels), as ``restormer._conv``."""
    return nn.Conv2d(in_ch, out_ch, kernel, padding=kernel // 2, bias=bias)


class DepthwiseConv3x3(nn.Module):
    """3x3 depthwise conv, zero padding, no bias: [B, C, H, W] → [B, C, H, W]."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, channels, 3, padding=1, groups=channels, bias=False)

    def forward(self, x):
        return self.conv(x)


class ChannelAttention(nn.Module):
    """MDTA: channel-wise attention per head with L2-normalised q, k and a learnt temperature."""

    def __init__(self, channels: int, heads: int):
        super().__init__()
        self.heads = heads
        self.temperature = nn.Parameter(torch.ones(heads, 1, 1))
        self.qkv = _conv(channels, 3 * channels, 1)
        self.qkv_dwconv = DepthwiseConv3x3(3 * channels)
        self.project_out = _conv(channels, channels, 1)

    def forward(self, x):
        b, c, h, w = x.shape
        q, k, v = self.qkv_dwconv(self.qkv(x)).chunk(3, dim=1)
        # [B, C, H, W] → [B, heads, C/heads, HW]: channel head·(C/heads) + j, as in JAX.
        q, k, v = (t.reshape(b, self.heads, c // self.heads, h * w) for t in (q, k, v))
        q = F.normalize(q, dim=-1) * self.temperature  # softmax(T · q̂ k̂ᵀ) with scale 1
        k = F.normalize(k, dim=-1)
        out = F.scaled_dot_product_attention(q, k, v, scale=1.0)  # [B, heads, C/heads, HW]
        return self.project_out(out.reshape(b, c, h, w))


class GatedFeedForward(nn.Module):
    """GDFN: 1x1 expansion, 3x3 depthwise, exact-GELU gate, 1x1 back."""

    def __init__(self, channels: int, expansion: float):
        super().__init__()
        hidden = int(channels * expansion)
        self.project_in = _conv(channels, 2 * hidden, 1)
        self.dwconv = DepthwiseConv3x3(2 * hidden)
        self.project_out = _conv(hidden, channels, 1)

    def forward(self, x):
        x1, x2 = self.dwconv(self.project_in(x)).chunk(2, dim=1)
        return self.project_out(F.gelu(x1) * x2)


class ChannelLayerNorm(nn.LayerNorm):
    """LayerNorm over the channels of an NCHW map (biased variance, eps 1e-5)."""

    def __init__(self, channels: int):
        super().__init__(channels, eps=1e-5)

    def forward(self, x):
        return super().forward(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class RestormerBlock(nn.Module):
    """x + MDTA(LN(x)), then x + GDFN(LN(x))."""

    def __init__(self, channels: int, heads: int, expansion: float):
        super().__init__()
        self.norm1 = ChannelLayerNorm(channels)
        self.attn = ChannelAttention(channels, heads)
        self.norm2 = ChannelLayerNorm(channels)
        self.ffn = GatedFeedForward(channels, expansion)

    def forward(self, x):
        x = x + self.attn(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class RestormerStage(nn.Module):
    """``blocks`` Restormer blocks at one resolution (0 = identity)."""

    def __init__(self, channels: int, heads: int, blocks: int, expansion: float):
        super().__init__()
        self.blocks = nn.ModuleList(
            [RestormerBlock(channels, heads, expansion) for _ in range(blocks)]
        )

    def forward(self, x):
        for block in self.blocks:
            x = block(x)
        return x


class Downsample(nn.Module):
    """3x3 conv to C_out/4, then 2x pixel-unshuffle."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = _conv(in_channels, out_channels // 4, 3)

    def forward(self, x):
        return F.pixel_unshuffle(self.conv(x), 2)


class Upsample(nn.Module):
    """3x3 conv to 4·C_out, then 2x pixel-shuffle."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = _conv(in_channels, 4 * out_channels, 3)

    def forward(self, x):
        return F.pixel_shuffle(self.conv(x), 2)


class RestormerEncoder(nn.Module):
    """[B, C_in, H, W] → 5 feature maps at 1 … 1/16."""

    def __init__(self, in_channels, widths, blocks, heads, expansion):
        super().__init__()
        self.patch_embed = _conv(in_channels, widths[0], 3)
        self.stages = nn.ModuleList(
            [
                RestormerStage(w, h, n, expansion)
                for w, h, n in zip(widths, heads, blocks, strict=True)
            ]
        )
        self.downsamples = nn.ModuleList(
            [Downsample(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )

    def forward(self, x):
        features = []
        x = self.patch_embed(x)
        for level, stage in enumerate(self.stages):
            if level:
                x = self.downsamples[level - 1](x)
            x = stage(x)
            features.append(x)
        return features


class CrossModalityFusion(nn.Module):
    """Exchanged-query cross-attention of the 1/16 maps (optionally with the value residual)."""

    def __init__(self, rgb_channels, depth_channels, dim, heads, *, residual):
        super().__init__()
        self.dim, self.heads, self.residual = dim, heads, residual
        self.rgb_qkv = nn.Linear(rgb_channels, 3 * dim)
        self.depth_qkv = nn.Linear(depth_channels, 3 * dim)

    def forward(self, rgb, depth):
        b, _, h, w = rgb.shape
        head_dim = self.dim // self.heads

        def tokens(x, linear):  # [B, C, h, w] → 3 × [B, heads, h·w, head_dim]
            qkv = linear(x.flatten(2).transpose(1, 2))  # [B, hw, 3·dim], JAX token order
            return (
                t.reshape(b, h * w, self.heads, head_dim).transpose(1, 2)
                for t in qkv.chunk(3, dim=-1)
            )

        q_r, k_r, v_r = tokens(rgb, self.rgb_qkv)
        q_d, k_d, v_d = tokens(depth, self.depth_qkv)
        fused_d = F.scaled_dot_product_attention(q_r, k_d, v_d)  # scale 1/√head_dim
        fused_r = F.scaled_dot_product_attention(q_d, k_r, v_r)
        if self.residual:
            fused_d = fused_d + v_r
            fused_r = fused_r + v_d

        def to_map(t):  # [B, heads, hw, c] → [B, dim, h, w]
            return (
                t.transpose(1, 2)
                .reshape(b, h * w, self.dim)
                .transpose(1, 2)
                .reshape(b, self.dim, h, w)
            )

        return torch.cat([to_map(fused_d), to_map(fused_r)], dim=1)


class ConditionalSampler(nn.Module):
    """[fused, mu, sigma] → eps~ [B, d, h, w]."""

    def __init__(self, in_channels, latent_dim, width, blocks, heads, expansion):
        super().__init__()
        self.input_projection = _conv(in_channels + 2 * latent_dim, width, 1, bias=True)
        self.blocks = RestormerStage(width, heads, blocks, expansion)
        self.output_projection = _conv(width, latent_dim, 3, bias=True)

    def forward(self, features, mu, sigma):
        b, _, h, w = features.shape
        cond = torch.cat([mu, sigma], dim=-1)[:, :, None, None].expand(-1, -1, h, w)
        x = self.input_projection(torch.cat([features, cond], dim=1))
        return self.output_projection(self.blocks(x))


class MLP(nn.Module):
    """Linear layers with LeakyReLU(0.01) between them."""

    def __init__(self, widths):
        super().__init__()
        self.layers = nn.ModuleList(
            [nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )

    def forward(self, x):
        for i, layer in enumerate(self.layers):
            if i:
                x = F.leaky_relu(x, 0.01)
            x = layer(x)
        return x


class TextVAE(nn.Module):
    """Text feature [B, F] → (mu, sigma, log_var) [B, d]."""

    def __init__(self, feature_dim, hidden_dims, latent_dim):
        super().__init__()
        widths = (feature_dim, *hidden_dims, latent_dim)
        self.mean = MLP(widths)
        self.log_variance = MLP(widths)

    def forward(self, text_feature):
        mu = self.mean(text_feature)
        log_var = self.log_variance(text_feature)
        return mu, torch.exp(0.5 * log_var), log_var


class DepthDecoder(nn.Module):
    """z [B, d, h, w] (+ skips, + embodied prior) → depth [B, 16h, 16w] metres."""

    def __init__(self, c: ModelConfig, skip_channels):
        super().__init__()
        widths = c.decoder_widths
        self.min_depth, self.max_depth = float(c.min_depth), float(c.max_depth)
        self.latent_projection = _conv(c.latent_dim, widths[0], 3, bias=True)
        self.stages = nn.ModuleList(
            [
                RestormerStage(w, h, n, c.ffn_expansion)
                for w, h, n in zip(widths, c.decoder_heads, c.decoder_blocks, strict=True)
            ]
        )
        self.upsamples = nn.ModuleList(
            [Upsample(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)]
        )
        self.skip_projections = nn.ModuleList(
            [_conv(s, w, 1) for s, w in zip(skip_channels, widths[1:], strict=True)]
        )
        fraction = (c.initial_depth - c.min_depth) / (c.max_depth - c.min_depth)
        self.initial_logit = math.log(fraction / (1.0 - fraction))
        # Registered only where the JAX decoder has them, so the parameter sets match.
        if c.has_embodied_prior:
            self.prior_gain = nn.Parameter(torch.ones(()))
        self.depth_head = _conv(widths[-1], 1, 3, bias=True)
        if c.prior_gate:
            self.prior_gate = _conv(widths[-1], 1, 3, bias=True)
        self.has_prior_trust = c.has_prior_trust
        if c.has_prior_trust:
            self.prior_trust = _conv(widths[-1], 1, 3, bias=True)

    @staticmethod
    def prior_valid(prior):
        """Where the prior holds a depth [B, H, W] bool: finite and > 0, or +inf (sky)."""
        return (torch.isfinite(prior) & (prior > 0.0)) | torch.isposinf(prior)

    def prior_offset(self, prior):
        """logit(prior) − initial logit [B, H, W]; 0 where invalid (as the JAX decoder)."""
        valid = self.prior_valid(prior)
        prior = torch.where(torch.isposinf(prior), torch.full_like(prior, self.max_depth), prior)
        span = self.max_depth - self.min_depth
        shifted = torch.where(valid, prior - self.min_depth, torch.zeros_like(prior))
        fraction = torch.clamp(shifted / span, 1e-4, 0.999)
        offset = torch.log(fraction) - torch.log1p(-fraction) - self.initial_logit
        return torch.where(valid, offset, torch.zeros_like(offset))

    def forward(self, z, skips=None, prior=None):
        x = self.stages[0](self.latent_projection(z))
        for level in range(1, len(self.stages)):
            x = self.upsamples[level - 1](x)
            if skips is not None:
                x = x + self.skip_projections[level - 1](skips[level - 1])
            x = self.stages[level](x)
        logits = self.depth_head(x)[:, 0]  # [B, H, W]
        if prior is not None and self.has_prior_trust:
            valid = self.prior_valid(prior).to(logits.dtype)
            trust = torch.sigmoid(self.prior_trust(x)[:, 0]) * valid
            prior_logits = self.initial_logit + self.prior_offset(prior)
            logits = trust * prior_logits + (1.0 - trust) * logits
        elif prior is not None:
            gate = torch.sigmoid(self.prior_gate(x)[:, 0])
            logits = self.initial_logit + gate * (logits - self.initial_logit)
            logits = logits + self.prior_gain * self.prior_offset(prior)
        return self.min_depth + (self.max_depth - self.min_depth) * torch.sigmoid(logits)


def normalize_embodied_depth(depth, max_depth: float):
    """[B, H, W] metres (0 invalid, inf sky) → [B, 2, H, W]: log depth in [0, 1] and validity."""
    depth = torch.nan_to_num(depth, nan=0.0, posinf=max_depth, neginf=0.0)
    valid = depth > 0.0
    clipped = torch.clamp(depth, EMBODIED_LOG_FLOOR, max_depth)
    log_depth = torch.log(clipped / EMBODIED_LOG_FLOOR) / math.log(max_depth / EMBODIED_LOG_FLOOR)
    log_depth = torch.where(valid, log_depth, torch.zeros_like(log_depth))
    return torch.stack([log_depth, valid.to(depth.dtype)], dim=1)


class TorchDepthModel(nn.Module):
    """Row-5 ``DepthModel`` in PyTorch: ``text_branch(feature, eps)``, ``image_branch(...)``.

    Ports the embodied prior with its gate, the prior trust, or neither. Raises InputError for
    configurations it does not port (any ablation switch off, no decoder skips, the prior
    without its gate, the text-branch prior, or the Gaussian sampler).
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config
        supported = (
            c.use_esd
            and c.use_eff
            and c.uses_text
            and c.decoder_skips
            and c.has_embodied_prior == c.prior_gate
            and not c.text_branch_prior
            and c.eps_distribution == "point"
        )
        if not supported:
            raise InputError(
                "config must be Table 6 row 5 with decoder_skips, embodied_prior and prior_gate "
                "both on or both off, no text_branch_prior and the point sampler for the torch "
                f"peer, got {c!r}"
            )
        self.config = c
        self.text_vae = TextVAE(c.text_feature_dim, c.text_hidden_dims, c.latent_dim)
        blocks_heads = (c.encoder_blocks, c.encoder_heads, c.ffn_expansion)
        self.rgb_encoder = RestormerEncoder(3, c.encoder_widths, *blocks_heads)
        self.depth_encoder = RestormerEncoder(
            EMBODIED_DEPTH_CHANNELS, c.depth_widths, *blocks_heads
        )
        self.fusion = CrossModalityFusion(
            c.encoder_widths[-1],
            c.depth_widths[-1],
            c.fusion_dim,
            c.fusion_heads,
            residual=c.fusion_residual,
        )
        self.sampler = ConditionalSampler(
            2 * c.fusion_dim,
            c.latent_dim,
            c.sampler_width,
            c.sampler_blocks,
            c.sampler_heads,
            c.ffn_expansion,
        )
        skip_channels = [
            (w if c.skip_has_rgb(scale) else 0) + dw
            for w, dw, scale in zip(
                c.encoder_widths[-2::-1], c.depth_widths[-2::-1], SKIP_SCALES, strict=True
            )
        ]
        self.decoder = DepthDecoder(c, skip_channels)

    def text_branch(self, text_feature, eps):
        """text [B, F], eps [B, d, h, w] → (depth [B, H, W], mu, log_var)."""
        mu, sigma, log_var = self.text_vae(text_feature)
        z = mu[:, :, None, None] + eps * sigma[:, :, None, None]
        return self.decoder(z), mu, log_var

    def image_branch(self, rgb, embodied_depth, mu, sigma):
        """rgb [B, 3, H, W] in [0, 1], embodied depth [B, H, W] metres, frozen mu, sigma [B, d]
        → (depth [B, H, W], eps~ [B, d, h, w])."""
        c = self.config
        rgb_features = self.rgb_encoder(2.0 * rgb - 1.0)
        depth_features = self.depth_encoder(normalize_embodied_depth(embodied_depth, c.max_depth))
        fused = self.fusion(rgb_features[-1], depth_features[-1])
        eps = self.sampler(fused, mu, sigma)
        z = mu[:, :, None, None] + eps * sigma[:, :, None, None]
        skips = []
        for level in range(len(rgb_features) - 2, -1, -1):  # 1/8, 1/4, 1/2, 1
            maps = [rgb_features[level]] if c.skip_has_rgb(2**level) else []
            skips.append(torch.cat([*maps, depth_features[level]], dim=1))
        prior = embodied_depth if c.decoder_reads_prior else None
        return self.decoder(z, skips, prior), eps
