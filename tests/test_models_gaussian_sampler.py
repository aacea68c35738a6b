"""The Gaussian sampler (``eps_distribution="gaussian"``): a mean and a scale per grid cell."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ed_jax.models import count_parameters, model_config
from ed_jax.models.sampler import LOG_SCALE_RANGE
from tests.test_models_depth_model import _grad_norms, _inputs, build, image_from_text, run


@pytest.fixture(scope="module")
def gaussian():
    config = model_config("tiny", eps_distribution="gaussian")
    return config, build(config)


def test_only_a_log_scale_head_is_added():
    point = build(model_config("tiny"))
    config = model_config("tiny", eps_distribution="gaussian")
    model = build(config)
    width, d = config.sampler_width, config.latent_dim
    assert count_parameters(model) - count_parameters(point) == 9 * width * d + d
    assert model.sampler.output_log_scale.kernel.shape == (3, 3, width, d)
    assert point.sampler.output_log_scale is None
    # Zero weights: every scale starts at 1, the text step's N(0, I).
    assert float(jnp.abs(model.sampler.output_log_scale.kernel[...]).max()) == 0.0


def test_the_image_branch_decodes_the_mean_without_a_key_and_a_draw_with_one(gaussian):
    config, model = gaussian
    rgb, embodied, text = _inputs(config)

    def branches(m, rgb, embodied, text):
        mu, sigma, _ = m.encode_text(text)
        mean_depth, mean_aux = m.image_branch(rgb, embodied, mu, sigma)
        draw_depth, draw_aux = m.image_branch(rgb, embodied, mu, sigma, jax.random.key(3))
        return mean_depth, mean_aux, draw_depth, draw_aux, m.predict(rgb, embodied, text)

    mean_depth, mean_aux, draw_depth, draw_aux, predicted = run(
        model, branches, rgb, embodied, text
    )
    h, w = config.latent_grid
    assert mean_aux["eps_log_scale"].shape == (2, h, w, config.latent_dim)
    np.testing.assert_array_equal(mean_aux["eps"], mean_aux["eps_mean"])
    np.testing.assert_allclose(predicted, mean_depth, rtol=1e-6)
    # The draw is mean + scale · n with n ~ N(0, I) from the key, scale 1 at initialisation.
    noise = jax.random.normal(jax.random.key(3), mean_aux["eps"].shape)
    np.testing.assert_allclose(draw_aux["eps"] - draw_aux["eps_mean"], noise, atol=1e-5)
    assert float(jnp.abs(draw_depth - mean_depth).max()) > 1e-3


def test_samples_spread_by_the_predicted_scale(gaussian):
    config, model = gaussian
    rgb, embodied, text = _inputs(config)
    # Scale every cell down to exp(LOG_SCALE_RANGE[0]) through the log-scale head's bias.
    narrow = build(model_config("tiny", eps_distribution="gaussian"))
    narrow.sampler.output_log_scale.bias[...] = jnp.full((config.latent_dim,), -20.0)

    def spread(m, rgb, embodied, text):
        key = jax.random.key(0)
        return m.sample_depths(key, 3, text_feature=text, rgb=rgb, embodied_depth=embodied)

    wide = run(model, spread, rgb, embodied, text)
    clipped = run(narrow, spread, rgb, embodied, text)
    assert float(wide.std.mean()) > 1e-3
    # Clipped at exp(LOG_SCALE_RANGE[0]) = 3e-4: the samples nearly coincide, but stay finite,
    # and the clipped log scale is what the aux reports.
    assert np.isfinite(np.asarray(clipped.std)).all()
    assert float(clipped.std.mean()) < 1e-2 * float(wide.std.mean())
    _, aux = run(narrow, image_from_text, rgb, embodied, text)
    np.testing.assert_array_equal(aux["eps_log_scale"], LOG_SCALE_RANGE[0])


def test_the_log_scale_head_learns_only_from_the_image_branch(gaussian):
    config, model = gaussian
    rgb, embodied, text = _inputs(config)

    def image_loss(m):
        mu, sigma, _ = m.encode_text(text)
        mu, sigma = jax.lax.stop_gradient(mu), jax.lax.stop_gradient(sigma)
        depth, aux = m.image_branch(rgb, embodied, mu, sigma, jax.random.key(1))
        return jnp.mean(jnp.log(depth)) + jnp.mean(aux["eps_log_scale"] ** 2)

    def text_loss(m):
        return jnp.mean(jnp.log(m.text_branch(text, jax.random.key(1))[0]))

    norms, grads = _grad_norms(model, image_loss)
    log_scale_grad = jax.tree.leaves(grads["sampler"]["output_log_scale"])
    assert max(float(jnp.abs(g).max()) for g in log_scale_grad) > 0
    assert norms["text_vae"] == 0.0
    text_norms, _ = _grad_norms(model, text_loss)
    assert text_norms["sampler"] is None or text_norms["sampler"] == 0.0


def test_eps_distribution_is_checked():
    with pytest.raises(ValueError, match="eps_distribution must be one of"):
        model_config("tiny", eps_distribution="laplace")
