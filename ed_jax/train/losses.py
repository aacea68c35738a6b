"""Training losses: SiLog (WorDepth and paper forms), text KL, eps batch-statistics KL.

All functions are pure ``jnp`` and jit/grad-safe. Depth is in metres; a pixel
takes part in SiLog when ``min_depth < gt < max_depth`` (WorDepth:
0.1 < gt < max_depth).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from ed_jax.errors import InputError

SILOG_FORMS = ("wordepth", "paper")


def silog_loss(
    pred,
    gt,
    *,
    variance_focus: float = 0.85,
    min_depth: float = 0.1,
    max_depth: float = 80.0,
    form: str = "wordepth",
):
    """Scale-invariant log loss summed over the batch.

    With d = log(pred) - log(gt) on the n_b valid pixels of image b:

    - ``"wordepth"`` (WorDepth ``SILogLoss``, default): per image
      L_b = Σd²/n_b − λ (Σd/n_b)², with |d| <= 1e-3 treated as zero as in the
      reference, and the batch loss Σ_b (n_b / (H·W)) · L_b: every image is
      weighted by its valid fraction, no square root, λ = ``variance_focus`` (0.85).
    - ``"paper"``: the paper's Eq. (3), i.e. the same per-image terms with λ = 1
      (``variance_focus`` is ignored), no dead zone, same valid-fraction weighting.

    Args:
      pred: [B, H, W] predicted depth, metres, > 0.
      gt: [B, H, W] ground-truth depth, metres, 0 = invalid.
      variance_focus: λ of the WorDepth form.
      min_depth: pixels with gt <= min_depth are ignored.
      max_depth: pixels with gt >= max_depth are ignored.
      form: "wordepth" or "paper".

    Returns:
      Scalar loss (float32). Images without valid pixels contribute 0.
    """
    if form not in SILOG_FORMS:
        raise InputError(f"form must be one of {SILOG_FORMS}, got {form!r}")
    if pred.shape != gt.shape or pred.ndim != 3:
        raise InputError(f"pred and gt must both be [B, H, W], got {pred.shape} and {gt.shape}")
    valid = (gt > min_depth) & (gt < max_depth)
    # Invalid pixels get log(1) - log(1) = 0 so the gradient stays finite there.
    safe_pred = jnp.where(valid, pred, 1.0)
    safe_gt = jnp.where(valid, gt, 1.0)
    diff = jnp.log(safe_pred) - jnp.log(safe_gt)
    if form == "wordepth":
        diff = jnp.where(jnp.abs(diff) > 1e-3, diff, 0.0)
        lam = variance_focus
    else:
        lam = 1.0
    diff = jnp.where(valid, diff, 0.0).reshape(diff.shape[0], -1)  # [B, H*W]
    num = valid.reshape(valid.shape[0], -1).sum(axis=-1).astype(diff.dtype) + 1e-6  # [B]
    per_image = (diff**2).sum(axis=-1) / num - lam * (diff.sum(axis=-1) / num) ** 2
    weight = num / diff.shape[1]
    return jnp.sum(per_image * weight)


def text_kl_loss(mu, log_var):
    """KL(N(mu, exp(log_var)) || N(0, I)), summed over latent dims, averaged over the batch.

    Equals the paper's Eq. (2) summed over dimensions; the WorDepth form
    ``mean_b(-0.5 Σ_d (1 + log_var - mu² - exp(log_var)))``.

    Args:
      mu: [B, d] latent means.
      log_var: [B, d] latent log-variances.
    """
    if mu.shape != log_var.shape:
        raise InputError(f"mu and log_var must match, got {mu.shape} and {log_var.shape}")
    per_example = -0.5 * jnp.sum(1.0 + log_var - mu**2 - jnp.exp(log_var), axis=-1)
    return jnp.mean(per_example)


def eps_batch_kl_loss(eps):
    """KL of the batch statistics of the sampler's eps~ against N(0, 1).

    Every one of the B·h·w positions is one sample of a d-dimensional vector; the
    per-channel sample mean m and (unbiased, as torch.std) standard deviation s give
    Σ_c -0.5 (1 + log s_c² − m_c² − s_c²) (WorDepth ``kld_image_eps_loss``). It pushes
    the predicted eps~ to look like the N(0, I) noise the text step decodes.

    Args:
      eps: [B, h, w, d] (or [N, d]) sampled noise.
    """
    flat = eps.reshape(-1, eps.shape[-1])  # [B*h*w, d]
    if flat.shape[0] < 2:
        raise InputError(f"eps needs at least 2 samples for a variance, got shape {eps.shape}")
    mean = jnp.mean(flat, axis=0)
    var = jnp.var(flat, axis=0, ddof=1)
    log_var = jnp.log(var + 1e-12)
    return jnp.sum(-0.5 * (1.0 + log_var - mean**2 - var))


def eps_gaussian_kl_loss(mean, log_scale):
    """KL(N(mean, exp(2·log_scale)) || N(0, I)) per grid cell, summed over the latent
    channels and averaged over the cells: the image step's KL of the Gaussian sampler.

    Per channel 0.5·(mean² + exp(2·log_scale) − 1) − log_scale; 0 when the sampler predicts
    exactly the text step's N(0, 1). Unlike :func:`eps_batch_kl_loss`, which only shapes the
    batch's statistics, every cell pays for the information its eps carries.

    Args:
      mean: [B, h, w, d] predicted eps~.
      log_scale: [B, h, w, d] its predicted log standard deviation.
    """
    if mean.shape != log_scale.shape:
        raise InputError(f"mean and log_scale must match, got {mean.shape} and {log_scale.shape}")
    per_channel = 0.5 * (mean**2 + jnp.exp(2.0 * log_scale) - 1.0) - log_scale
    return jnp.mean(jnp.sum(per_channel, axis=-1))


@dataclasses.dataclass(frozen=True, kw_only=True)
class LossConfig:
    """Weights and form of the training objective (defaults: WorDepth / paper §4.2).

    text step:  silog(text-branch depth) + text_kl_weight · KL(mu, log_var)
    image step: silog(image-branch depth) + eps_kl_weight · KL(batch stats of eps~), or, with
    the Gaussian sampler, + eps_kl_weight · per-cell KL of its predicted distribution
    """

    silog_form: str = "wordepth"
    variance_focus: float = 0.85
    min_depth: float = 0.1
    max_depth: float = 80.0
    text_kl_weight: float = 1e-3
    eps_kl_weight: float = 1e-3

    def __post_init__(self):
        if self.silog_form not in SILOG_FORMS:
            raise InputError(f"silog_form must be one of {SILOG_FORMS}, got {self.silog_form!r}")
        if not 0.0 <= self.min_depth < self.max_depth:
            raise InputError(
                f"need 0 <= min_depth < max_depth, got {self.min_depth} and {self.max_depth}"
            )
        if self.text_kl_weight < 0 or self.eps_kl_weight < 0:
            raise InputError(
                f"KL weights must be >= 0, got text_kl_weight={self.text_kl_weight} "
                f"eps_kl_weight={self.eps_kl_weight}"
            )

    def silog(self, pred, gt):
        """SiLog with this configuration's form and depth range."""
        return silog_loss(
            pred,
            gt,
            variance_focus=self.variance_focus,
            min_depth=self.min_depth,
            max_depth=self.max_depth,
            form=self.silog_form,
        )
