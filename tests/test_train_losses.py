"""Loss values against closed forms and the WorDepth reference behaviour."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ed_jax.train import losses


def _gt():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 60.0, (2, 6, 8)).astype(np.float32)
    gt[0, :2] = 0.0  # invalid rows: image 0 has 32/48 valid pixels
    gt[1, 0, 0] = 95.0  # beyond max depth
    return jnp.asarray(gt)


def test_silog_of_a_global_scale_error():
    gt = _gt()
    scale = 1.3
    pred = gt * scale
    frac = np.array([32 / 48, 47 / 48])
    wordepth = losses.silog_loss(pred, gt, max_depth=80.0)
    # mean(d^2) - 0.85 mean(d)^2 = 0.15 log(s)^2 per image, weighted by the valid fraction.
    expected = np.sum(frac * 0.15 * np.log(scale) ** 2)
    assert float(wordepth) == pytest.approx(expected, rel=1e-4)
    paper = losses.silog_loss(pred, gt, form="paper")
    assert float(paper) == pytest.approx(0.0, abs=1e-6)  # λ = 1 is scale invariant


def test_silog_ignores_invalid_pixels_and_keeps_gradients_finite():
    gt = _gt()
    pred = jnp.where(gt > 0, gt, 1e-9)  # garbage where gt is invalid
    assert float(losses.silog_loss(pred, gt)) == pytest.approx(0.0, abs=1e-9)
    grad = jax.grad(lambda p: losses.silog_loss(p, gt))(gt * 1.2)
    assert np.all(np.isfinite(grad))
    assert np.all(np.asarray(grad)[0, :2] == 0.0)


def test_silog_dead_zone_only_in_wordepth_form():
    gt = jnp.full((1, 2, 2), 10.0)
    pred = gt * jnp.array([1.0005, 1.0, 1.0, 1.0]).reshape(1, 2, 2)
    assert float(losses.silog_loss(pred, gt)) == 0.0
    assert float(losses.silog_loss(pred, gt, form="paper")) > 0.0
    with pytest.raises(ValueError, match="form"):
        losses.silog_loss(pred, gt, form="bts")


def test_text_kl_closed_form():
    mu = jnp.array([[0.0, 1.0], [2.0, 0.0]])
    log_var = jnp.array([[0.0, 0.0], [0.0, np.log(4.0)]])
    # per example: 0.5 Σ (σ² + μ² − 1 − log σ²)
    ex0 = 0.5 * (0 + 1.0)
    ex1 = 0.5 * (4.0 + (4 - 1 - np.log(4.0)))
    assert float(losses.text_kl_loss(mu, log_var)) == pytest.approx((ex0 + ex1) / 2, rel=1e-6)
    assert float(losses.text_kl_loss(jnp.zeros((3, 4)), jnp.zeros((3, 4)))) == 0.0


def test_eps_batch_kl_is_near_zero_for_standard_normal_and_grows_with_shift():
    eps = jax.random.normal(jax.random.key(0), (4, 8, 8, 16))
    assert abs(float(losses.eps_batch_kl_loss(eps))) < 0.1
    shifted = float(losses.eps_batch_kl_loss(eps + 1.0))
    m = np.asarray(eps).reshape(-1, 16).mean(axis=0)
    # a shift by 1 turns m_c^2 into (m_c + 1)^2: + 0.5 Σ (2 m_c + 1)
    expected = float(losses.eps_batch_kl_loss(eps)) + 0.5 * np.sum(2 * m + 1)
    assert shifted == pytest.approx(expected, rel=1e-4)
    narrow = float(losses.eps_batch_kl_loss(0.1 * eps))
    assert narrow > 16 * 0.5 * (np.log(100.0) - 1) * 0.9


def test_eps_gaussian_kl_closed_form():
    """Per cell Σ_d 0.5 (m² + s² − 1) − log s, averaged over the cells; 0 at N(0, 1)."""
    zeros = jnp.zeros((2, 3, 4, 5))
    assert float(losses.eps_gaussian_kl_loss(zeros, zeros)) == 0.0
    mean = zeros.at[0, 0, 0, 0].set(2.0)  # one channel of one cell shifted by 2: KL 2
    log_scale = zeros.at[1, 2, 3, 4].set(np.log(3.0))  # one channel with scale 3
    kl_scale = 0.5 * (9.0 - 1.0) - np.log(3.0)
    expected = (2.0 + kl_scale) / (2 * 3 * 4)
    assert float(losses.eps_gaussian_kl_loss(mean, log_scale)) == pytest.approx(expected, rel=1e-6)
    # The scale's gradient vanishes at s = 1 and pushes a narrow scale up.
    grad = jax.grad(lambda ls: losses.eps_gaussian_kl_loss(zeros, ls))
    assert float(jnp.abs(grad(zeros)).max()) == 0.0
    assert float(grad(zeros - 1.0)[0, 0, 0, 0]) < 0.0
    with pytest.raises(ValueError, match="log_scale"):
        losses.eps_gaussian_kl_loss(zeros, zeros[..., :2])
