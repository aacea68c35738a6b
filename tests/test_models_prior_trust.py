"""The prior trust (``prior_trust``): a per-pixel blend of the embodied depth and the head."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ed_jax.models import DepthModel, ablation_switches, model_config
from ed_jax.models.decoder import depth_to_logits
from ed_jax.models.depth_model import text_branch_reads
from tests.test_models_depth_model import _grad_norms, _inputs, build, image_from_text, run


@pytest.fixture(scope="module")
def trusting():
    config = model_config("tiny", prior_trust=True)
    return config, build(config)


def test_trust_starts_halfway_and_is_zero_where_the_prior_is_invalid(trusting):
    config, model = trusting
    rgb, embodied, text = _inputs(config)
    embodied = jnp.clip(embodied, 1.0, 60.0).at[:, :3].set(0.0)  # no prior on the top rows
    _, aux = run(model, image_from_text, rgb, embodied, text)
    trust = np.asarray(aux["prior_trust"])
    valid = np.asarray(embodied) > 0
    np.testing.assert_array_equal(trust[~valid], 0.0)
    np.testing.assert_allclose(trust[valid], 0.5, atol=1e-6)
    # The head's own logits: the same weights with the trust shut (sigmoid(-30) ~ 1e-13).
    shut = build(config)
    shut.decoder.prior_trust.bias[...] = jnp.full((1,), -30.0)
    head = np.asarray(run(shut, image_from_text, rgb, embodied, text)[1]["depth_logits"])
    prior = jnp.where(valid, embodied, 1.0)
    prior = np.asarray(depth_to_logits(prior, config.min_depth, config.max_depth))
    expected = np.where(valid, 0.5 * prior + 0.5 * head, head)
    np.testing.assert_allclose(aux["depth_logits"], expected, rtol=1e-4, atol=1e-4)


def test_full_trust_returns_the_prior_and_none_returns_the_head(trusting):
    config, _ = trusting
    rgb, embodied, text = _inputs(config)
    embodied = jnp.clip(embodied, 1.0, 60.0)
    trust_all, trust_none = build(config), build(config)
    trust_all.decoder.prior_trust.bias[...] = jnp.full((1,), 30.0)  # sigmoid(30) = 1 - 1e-13
    trust_none.decoder.prior_trust.bias[...] = jnp.full((1,), -30.0)
    depth_all, _ = run(trust_all, image_from_text, rgb, embodied, text)
    np.testing.assert_allclose(depth_all, embodied, rtol=1e-4)
    # No trust: the model without a trust head. The trust is the decoder's last parameter, so
    # from the same seed every other weight is the same.
    depth_none, _ = run(trust_none, image_from_text, rgb, embodied, text)
    plain = build(model_config("tiny"))
    depth_plain, _ = run(plain, image_from_text, rgb, embodied, text)
    np.testing.assert_allclose(depth_none, depth_plain, rtol=1e-5)


def test_only_the_image_branch_trains_the_trust(trusting):
    config, model = trusting
    rgb, embodied, text = _inputs(config)

    def image_loss(m):
        return jnp.mean(jnp.log(image_from_text(m, rgb, embodied, text)[0]))

    _, grads = _grad_norms(model, image_loss)
    trust_grad = jax.tree.leaves(grads["decoder"]["prior_trust"])
    assert max(float(jnp.abs(g).max()) for g in trust_grad) > 0
    path = ("decoder", "prior_trust", "kernel")
    assert not text_branch_reads(path, config)
    assert text_branch_reads(("decoder", "depth_head", "kernel"), config)


def test_prior_trust_replaces_the_additive_prior_and_needs_the_embodied_depth():
    with pytest.raises(ValueError, match="prior_trust=True replaces embodied_prior"):
        model_config("tiny", prior_trust=True, embodied_prior=True)
    row1 = model_config("tiny", prior_trust=True, **ablation_switches(1))
    decoder = nnx.eval_shape(lambda: DepthModel(row1, rngs=nnx.Rngs(0))).decoder
    assert decoder.prior_trust is None and not row1.decoder_reads_prior
