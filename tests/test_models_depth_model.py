"""DepthModel container: shapes per preset, gradient routing, determinism, ablation trees."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ed_jax.models import (
    PARAMETER_GROUPS,
    ConcatFusion,
    CrossModalityFusion,
    DepthModel,
    ablation_switches,
    count_parameters,
    model_config,
    parameter_group,
)
from ed_jax.models.text_vae import TextVAE

SUBMODULES = tuple(PARAMETER_GROUPS)
# XLA's CPU backend spends seconds optimising each random-number and conv program; the tests
# check values, not speed, so they compile with LLVM optimisation off (same results).
FAST = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


@functools.cache
def _initializer(config):
    graphdef, _ = nnx.split(nnx.eval_shape(lambda: DepthModel(config, rngs=nnx.Rngs(0))))

    def create(key):
        return nnx.split(DepthModel(config, rngs=nnx.Rngs(key)))[1]

    key = jax.random.key(0)
    return graphdef, jax.jit(create).lower(key).compile(compiler_options=FAST)


def build(config, seed=0):
    """DepthModel(config, rngs=nnx.Rngs(seed)), its initialisers run as one compiled program."""
    graphdef, create = _initializer(config)
    return nnx.merge(graphdef, create(jax.random.key(seed)))


def run(model, fn, *args):
    """fn(model, *args) jit-compiled once (model state as an argument)."""
    graphdef, state = nnx.split(model)

    def pure(state, *args):
        return fn(nnx.merge(graphdef, state), *args)

    return jax.jit(pure).lower(state, *args).compile(compiler_options=FAST)(state, *args)


def image_from_text(model, rgb, embodied, text):
    """The image branch with the text VAE's (mu, sigma) of ``text``: (depth, aux)."""
    mu, sigma, _ = model.encode_text(text)
    return model.image_branch(rgb, embodied, mu, sigma)


def _inputs(config, batch=2, size=None, seed=0):
    h, w = size or config.image_size
    k1, k2, k3 = jax.random.split(jax.random.key(seed), 3)
    rgb = jax.random.uniform(k1, (batch, h, w, 3))
    embodied = jax.random.uniform(k2, (batch, h, w), minval=0.0, maxval=60.0)
    text = jax.random.normal(k3, (batch, config.text_feature_dim))
    return rgb, embodied, text


@pytest.fixture(scope="module")
def tiny():
    config = model_config("tiny")
    return config, build(config)


def _grad_norms(model, loss_fn):
    """Max |gradient| per top-level submodule (None where the submodule is absent)."""
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)

    def loss(params):
        return loss_fn(nnx.merge(graphdef, params, rest))

    grads = jax.jit(jax.grad(loss)).lower(params).compile(compiler_options=FAST)(params)
    out = {}
    for name in SUBMODULES:
        leaves = jax.tree.leaves(grads[name]) if name in grads else []
        out[name] = max((float(jnp.max(jnp.abs(g))) for g in leaves), default=None)
    return out, grads


def test_branch_shapes_values_and_range(tiny):
    config, model = tiny
    rgb, embodied, text = _inputs(config, size=(48, 96))  # any size divisible by 16

    def both(m, rgb, embodied, text):
        text_depth, text_aux = m.text_branch(text, jax.random.key(3))
        mu, sigma, _ = m.encode_text(text)
        depth, aux = m.image_branch(rgb, embodied, mu, sigma)
        return text_depth, text_aux, depth, aux, m.predict(rgb, embodied, text)

    text_depth, text_aux, depth, aux, predicted = run(model, both, rgb, embodied, text)
    h, w = config.image_size
    assert text_depth.shape == (2, h, w)  # the text branch decodes at config.image_size
    assert text_aux["eps"].shape == (2, h // 16, w // 16, config.latent_dim)
    assert text_aux["mu"].shape == text_aux["log_var"].shape == (2, config.latent_dim)
    np.testing.assert_allclose(text_aux["sigma"], np.exp(0.5 * text_aux["log_var"]), rtol=1e-6)
    mu, sigma = text_aux["mu"][:, None, None], text_aux["sigma"][:, None, None]
    np.testing.assert_allclose(text_aux["z"], mu + text_aux["eps"] * sigma, rtol=1e-5)

    assert depth.shape == (2, 48, 96)
    np.testing.assert_array_equal(depth, predicted)
    assert aux["eps"].shape == (2, 3, 6, config.latent_dim)
    np.testing.assert_allclose(aux["z"], mu + aux["eps"] * sigma, rtol=1e-5, atol=1e-6)
    shapes = [f.shape[1:3] for f in aux["rgb_features"]]
    assert shapes == [(48, 96), (24, 48), (12, 24), (6, 12), (3, 6)]
    assert aux["attention_rgb_to_depth"].shape == (2, config.fusion_heads, 18, 18)
    np.testing.assert_allclose(aux["attention_depth_to_rgb"].sum(-1), 1.0, rtol=1e-5)
    for d in (text_depth, depth):
        assert float(d.min()) >= config.min_depth and float(d.max()) <= config.max_depth
    # The untrained decoder starts near initial_depth (output bias), not at max_depth / 2.
    median = float(jnp.median(depth))
    assert abs(median - config.initial_depth) < 0.2 * config.initial_depth, median


@pytest.mark.parametrize("size", [(40, 64), (32, 72), (33, 64)])
def test_sizes_not_divisible_by_16_raise(tiny, size):
    config, model = tiny
    rgb, embodied, text = _inputs(config, size=size)
    mu = sigma = jnp.zeros((2, config.latent_dim))
    with pytest.raises(ValueError, match="divisible by 16"):
        model.image_branch(rgb, embodied, mu, sigma)
    with pytest.raises(ValueError, match="image_size"):
        model_config("tiny", image_size=size)


@pytest.mark.parametrize("name", ["small", "paper"])
def test_preset_shapes_abstract(name):
    """Each preset's widths and image size map inputs to the right shapes (abstractly).

    The paper preset is traced with one block per stage: shapes do not depend on block counts
    and tracing its 88 blocks costs ~30 s; its parameter count is printed by the benchmark.
    """
    fewer = dict(encoder_blocks=(1,) * 5, decoder_blocks=(1,) * 5, sampler_blocks=1)
    config = model_config(name, **(fewer if name == "paper" else {}))
    model = nnx.eval_shape(lambda: DepthModel(config, rngs=nnx.Rngs(0)))
    rgb, embodied, text = (jax.ShapeDtypeStruct(x.shape, x.dtype) for x in _inputs(config, 1))
    graphdef, state = nnx.split(model)
    h, w = config.image_size

    def both(state, rgb, embodied, text):
        m = nnx.merge(graphdef, state)
        text_depth, _ = m.text_branch(text, jax.random.key(0))
        mu, sigma, _ = m.encode_text(text)
        depth, aux = m.image_branch(rgb, embodied, mu, sigma)
        return text_depth, depth, aux["eps"], aux["fused"]

    text_depth, depth, eps, fused = jax.eval_shape(both, state, rgb, embodied, text)
    assert text_depth.shape == depth.shape == (1, h, w)
    assert eps.shape == (1, h // 16, w // 16, config.latent_dim)
    assert fused.shape == (1, h // 16, w // 16, 2 * config.fusion_dim)
    assert config.latent_dim == (128 if name == "paper" else 64)


def test_parameter_counts_of_presets():
    counts = {}
    for name in ("tiny", "small"):
        model = nnx.eval_shape(lambda n=name: DepthModel(model_config(n), rngs=nnx.Rngs(0)))
        counts[name] = count_parameters(model)
    # The numbers documented in config.py's docstring.
    # small's prior trust is a 3x3 conv 8 → 1: 73 of its parameters.
    assert counts == {"tiny": 108_233, "small": 2_007_021}, counts
    # With the additive embodied prior instead: its gain (1) and its gate (3x3 conv 8 → 1, 73).
    with_prior = model_config("small", embodied_prior=True, prior_gate=True, prior_trust=False)
    model = nnx.eval_shape(lambda: DepthModel(with_prior, rngs=nnx.Rngs(0)))
    assert count_parameters(model) == 2_007_022
    # The paper's text VAE: 1024→512→256→128, twice (mean and log-variance), with biases.
    vae = nnx.eval_shape(lambda: TextVAE(1024, (512, 256), 128, rngs=nnx.Rngs(0)))
    per_mlp = 1024 * 512 + 512 + 512 * 256 + 256 + 256 * 128 + 128
    assert count_parameters(vae) == 2 * per_mlp


def test_text_branch_without_a_key_decodes_the_posterior_mean(tiny):
    config, model = tiny
    _, _, text = _inputs(config, size=(48, 96))
    mean_depth, aux = run(model, lambda m, t: m.text_branch(t, None), text)
    h, w = config.image_size
    assert np.all(np.asarray(aux["eps"]) == 0.0)
    np.testing.assert_array_equal(
        aux["z"],
        np.broadcast_to(
            np.asarray(aux["mu"])[:, None, None], (2, h // 16, w // 16, config.latent_dim)
        ),
    )
    sampled, _ = run(model, lambda m, t: m.text_branch(t, jax.random.key(3)), text)
    assert mean_depth.shape == sampled.shape == (2, h, w)
    assert np.abs(np.asarray(mean_depth) - np.asarray(sampled)).max() > 0.0


def test_text_branch_gradients_reach_only_text_vae_and_decoder(tiny):
    config, model = tiny
    _, _, text = _inputs(config)
    norms, grads = _grad_norms(
        model, lambda m: jnp.mean(jnp.log(m.text_branch(text, jax.random.key(1))[0]))
    )
    assert norms["text_vae"] > 0 and norms["decoder"] > 0
    for name in ("rgb_encoder", "depth_encoder", "fusion", "sampler"):
        assert norms[name] == 0.0, (name, norms[name])
    # Skips are never used on the text branch: the rest of the decoder is what is shared.
    skip_grads = jax.tree.leaves(grads["decoder"]["skip_projections"])
    assert skip_grads and all(float(jnp.abs(g).max()) == 0 for g in skip_grads)


def test_text_branch_prior_starts_from_the_embodied_depth_and_trains_only_text_and_decoder():
    config = model_config("tiny", embodied_prior=True, text_branch_prior=True)
    model = build(config)
    _, embodied, text = _inputs(config)
    depth = run(model, lambda m, t, e: m.text_branch(t, jax.random.key(1), e)[0], text, embodied)
    # Untrained: the small-init head adds little, so the output is about the embodied depth.
    ratio = np.asarray(depth) / np.asarray(embodied)
    assert np.median(np.abs(np.log(ratio))) < 0.05
    norms, _ = _grad_norms(
        model, lambda m: jnp.mean(jnp.log(m.text_branch(text, jax.random.key(1), embodied)[0]))
    )
    assert norms["text_vae"] > 0 and norms["decoder"] > 0
    for name in ("rgb_encoder", "depth_encoder", "fusion", "sampler"):
        assert norms[name] == 0.0, (name, norms[name])
    with pytest.raises(ValueError, match="embodied_depth must be"):
        model.text_branch(text, jax.random.key(1))
    with pytest.raises(ValueError, match="text_branch_prior=True needs embodied_prior"):
        model_config("tiny", text_branch_prior=True)
    # Without the prior switch, the text branch ignores the embodied depth.
    plain = build(model_config("tiny", embodied_prior=True))
    a = run(plain, lambda m, t, e: m.text_branch(t, jax.random.key(1), e)[0], text, embodied)
    b = run(plain, lambda m, t: m.text_branch(t, jax.random.key(1))[0], text)
    np.testing.assert_array_equal(a, b)


def test_image_branch_gradients_skip_the_text_vae(tiny):
    config, model = tiny
    rgb, embodied, text = _inputs(config)
    mu0 = jnp.full((2, config.latent_dim), 0.3)
    sigma0 = jnp.full((2, config.latent_dim), 0.8)

    def loss(m):
        # Given (mu, sigma) and text-VAE (mu, sigma) inside the loss: both must leave the text
        # VAE's gradient exactly zero (the image step freezes it).
        mu, sigma, _ = m.encode_text(text)
        given = jnp.mean(jnp.log(m.image_branch(rgb, embodied, mu0, sigma0)[0]))
        inside = jnp.mean(jnp.log(m.image_branch(rgb, embodied, mu, sigma)[0]))
        return given + inside

    norms, grads = _grad_norms(model, loss)
    assert norms["text_vae"] == 0.0
    for name in ("rgb_encoder", "depth_encoder", "fusion", "sampler", "decoder"):
        assert norms[name] > 0, (name, norms[name])
    skip_grads = jax.tree.leaves(grads["decoder"]["skip_projections"])
    assert all(float(jnp.abs(g).max()) > 0 for g in skip_grads)


def test_determinism_for_fixed_key(tiny):
    config, model = tiny
    rgb, embodied, text = _inputs(config)

    def outputs(m, rgb, embodied, text):
        a = m.text_branch(text, jax.random.key(7))[0]
        b = m.text_branch(text, jax.random.key(7))[0]
        c = m.text_branch(text, jax.random.key(8))[0]
        return a, b, c, m.predict(rgb, embodied, text)

    a, b, c, predicted = run(model, outputs, rgb, embodied, text)
    np.testing.assert_array_equal(a, b)
    assert float(jnp.abs(a - c).max()) > 1e-3
    # Same seed, same parameters (and the forward is deterministic, as a, b show).
    twin, other = build(config, seed=0), build(config, seed=1)
    same = jax.tree.leaves(nnx.state(twin, nnx.Param))
    for x, y in zip(jax.tree.leaves(nnx.state(model, nnx.Param)), same, strict=True):
        np.testing.assert_array_equal(x, y)
    assert bool(jnp.all(jnp.isfinite(predicted)))
    differs = jax.tree.leaves(nnx.state(other, nnx.Param))
    assert any(
        float(jnp.abs(x - y).max()) > 0
        for x, y in zip(jax.tree.leaves(nnx.state(model, nnx.Param)), differs, strict=True)
    )


def _top_level_params(model):
    return {name: count_parameters(getattr(model, name)) for name in SUBMODULES}


def test_ablation_rows_change_the_parameter_tree():
    models = {
        row: nnx.eval_shape(
            lambda r=row: DepthModel(model_config("tiny", **ablation_switches(r)), rngs=nnx.Rngs(0))
        )
        for row in range(1, 6)
    }
    counts = {row: _top_level_params(m) for row, m in models.items()}
    # Row 1: image only. No depth encoder, no text VAE, fusion is a parameter-free pass-through.
    assert models[1].depth_encoder is None and models[1].text_vae is None
    assert isinstance(models[1].fusion, ConcatFusion) and counts[1]["fusion"] == 0
    # Row 2: + embodied depth encoder (same architecture as the RGB one bar the input conv,
    # which reads 2 channels, log depth and validity, instead of 3).
    assert counts[2]["depth_encoder"] == counts[2]["rgb_encoder"] - 1 * 9 * 4
    assert isinstance(models[2].fusion, ConcatFusion) and counts[2]["fusion"] == 0
    # Row 3: + cross-attention fusion; its output width differs from the concatenation.
    assert isinstance(models[3].fusion, CrossModalityFusion)
    assert counts[3]["fusion"] == 2 * (16 * 3 * 8 + 3 * 8)
    assert models[3].text_vae is None
    # Rows 4 and 5: + text VAE, and the sampler sees (mu, sigma): 2d more input channels.
    assert counts[4] == counts[5] and counts[4]["text_vae"] > 0
    d = models[4].config.latent_dim
    k3 = models[3].sampler.input_projection.kernel.shape
    k4 = models[4].sampler.input_projection.kernel.shape
    assert k4[2] - k3[2] == 2 * d
    # Decoder skips carry both encoders' features once ESD is on.
    s1 = models[1].decoder.skip_projections[0].kernel.shape
    s2 = models[2].decoder.skip_projections[0].kernel.shape
    assert s2[2] == 2 * s1[2]
    assert [m.config.ablation_row for m in models.values()] == [1, 2, 3, 4, 5]


def test_image_only_row_runs_without_text_or_embodied_depth():
    config = model_config("tiny", **ablation_switches(1))
    model = build(config)
    rgb, _, text = _inputs(config)
    depth, aux = run(model, lambda m, rgb: m.image_branch(rgb, None, None, None), rgb)
    assert depth.shape == (2, *config.image_size)
    np.testing.assert_array_equal(aux["z"], aux["eps"])  # mu = 0, sigma = 1
    assert "depth_features" not in aux and "attention_rgb_to_depth" not in aux
    with pytest.raises(ValueError, match="no text VAE"):
        model.text_branch(text, jax.random.key(0))


def test_bad_inputs_raise(tiny):
    config, model = tiny
    rgb, embodied, text = _inputs(config)
    mu = sigma = jnp.ones((2, config.latent_dim))
    with pytest.raises(ValueError, match="embodied_depth"):
        model.image_branch(rgb, None, mu, sigma)
    with pytest.raises(ValueError, match="mu and sigma"):
        model.image_branch(rgb, embodied, None, None)
    with pytest.raises(ValueError, match="text_feature"):
        model.text_branch(text[:, :10], jax.random.key(0))
    with pytest.raises(ValueError, match="use_eff"):
        model_config("tiny", use_esd=False, use_eff=True)
    with pytest.raises(ValueError, match="name"):
        model_config("huge")
    with pytest.raises(ValueError, match="row"):
        ablation_switches(6)


def test_sample_depths_statistics(tiny):
    config, model = tiny
    rgb, embodied, text = _inputs(config)

    def sample(m, rgb, embodied, text):
        key = jax.random.key(0)
        prior = m.sample_depths(key, 4, text_feature=text)
        frozen = m.sample_depths(
            key, 3, text_feature=text, rgb=rgb, embodied_depth=embodied, temperature=0.0
        )
        spread = m.sample_depths(key, 3, text_feature=text, rgb=rgb, embodied_depth=embodied)
        return prior, frozen, spread, m.predict(rgb, embodied, text)

    prior, frozen, spread, point = run(model, sample, rgb, embodied, text)
    assert prior.samples.shape == (4, 2, *config.image_size)
    np.testing.assert_allclose(prior.mean, prior.samples.mean(0), rtol=1e-6)
    np.testing.assert_allclose(prior.std, prior.samples.std(0), rtol=1e-5, atol=1e-6)
    assert float(prior.std.mean()) > 0
    # Temperature 0: K copies of the image branch's point estimate.
    np.testing.assert_allclose(frozen.mean, point, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(frozen.std, 0.0, atol=1e-4)
    assert float(spread.std.mean()) > 1e-3
    with pytest.raises(ValueError, match="num_samples"):
        model.sample_depths(jax.random.key(0), 0, text_feature=text)
    with pytest.raises(ValueError, match="temperature"):
        model.sample_depths(jax.random.key(0), 2, text_feature=text, temperature=-1.0)


def test_parameter_group_covers_every_parameter(tiny):
    _, model = tiny
    flat = nnx.to_flat_state(nnx.state(model, nnx.Param))
    groups = {parameter_group(path) for path, _ in flat}
    assert groups == {"text", "image", "decoder"}
    assert {model.parameter_group(path) for path, _ in flat} == groups  # method form too
    assert parameter_group(("text_vae", "mean", "layers", 0, "kernel")) == "text"
    assert parameter_group("decoder/stages/0") == "decoder"
    assert parameter_group("fusion.rgb_qkv.kernel") == "image"
    key_path = jax.tree_util.tree_flatten_with_path(nnx.state(model.sampler, nnx.Param))[0][0][0]
    assert parameter_group((jax.tree_util.DictKey("sampler"), *key_path)) == "image"
    with pytest.raises(ValueError, match="path"):
        parameter_group(("optimizer", "mu"))


def test_embodied_prior_only_with_the_embodied_depth_input():
    def decoder_gain(row, **prior):
        config = model_config("small", **prior, **ablation_switches(row))
        return nnx.eval_shape(lambda: DepthModel(config, rngs=nnx.Rngs(0))).decoder.prior_gain

    # Row 1 has no embodied depth, so no prior (and no error: one preset serves every row).
    additive = {"embodied_prior": True, "prior_trust": False}
    assert decoder_gain(1, **additive) is None
    assert decoder_gain(5, **additive).shape == ()
    assert decoder_gain(5) is None  # small blends with a trust instead since data version 4
    assert model_config("small").fusion_residual and not model_config("paper").fusion_residual
    assert not model_config("paper").has_embodied_prior


def _assert_image_branch_runs(model, config):
    """The image branch of ``model`` traces at ``config``'s size and gives [B, H, W] depth."""
    b, (h, w) = 2, config.image_size
    rgb = jnp.zeros((b, h, w, 3))
    depth = jnp.full((b, h, w), 10.0)
    mu = sigma = jnp.ones((b, config.latent_dim))
    out, _ = nnx.eval_shape(lambda m: m.image_branch(rgb, depth, mu, sigma), model)
    assert out.shape == (b, h, w)


def test_rgb_skip_scales_choose_which_decoder_skips_carry_rgb_features():
    config = model_config("tiny", rgb_skip_scales=(8, 4, 2))
    model = nnx.eval_shape(lambda: DepthModel(config, rngs=nnx.Rngs(0)))
    # 1/8, 1/4, 1/2 carry RGB (16, 8, 8) + depth (16, 8, 8); full resolution depth (4) only.
    skip_in = [p.kernel.shape[2] for p in model.decoder.skip_projections]
    assert skip_in == [16 + 16, 8 + 8, 8 + 8, 4]
    _assert_image_branch_runs(model, config)
    # Without the embodied depth every skip is the RGB one, whatever the setting.
    row1 = model_config("tiny", **ablation_switches(1), rgb_skip_scales=())
    skips = nnx.eval_shape(lambda: DepthModel(row1, rngs=nnx.Rngs(0))).decoder.skip_projections
    assert [p.kernel.shape[2] for p in skips] == [16, 8, 8, 4]
    with pytest.raises(ValueError, match="rgb_skip_scales"):
        model_config("tiny", rgb_skip_scales=(16,))
    # Any spelling of one set of scales is the same config (hashable, one config.json).
    assert model_config("tiny", rgb_skip_scales=[2, 8, 4, 8]) == config
    assert model_config("tiny", rgb_skip_scales=[2, 8, 4]).rgb_skip_scales == (8, 4, 2)
    hash(model_config("tiny", rgb_skip_scales=[2, 8, 4]))


def test_depth_encoder_widths_shape_the_depth_encoder_fusion_and_skips():
    config = model_config("tiny", depth_encoder_widths=(2, 4, 4, 8, 12))
    model = nnx.eval_shape(lambda: DepthModel(config, rngs=nnx.Rngs(0)))
    assert model.depth_encoder.patch_embed.kernel.shape == (3, 3, 2, 2)
    assert model.rgb_encoder.patch_embed.kernel.shape == (3, 3, 3, 4)  # tiny's own widths
    assert model.fusion.depth_qkv.kernel.shape == (12, 3 * config.fusion_dim)
    # Decoder skips at 1/8, 1/4, 1/2, 1 carry RGB (16, 8, 8, 4) + depth (8, 4, 4, 2) channels.
    skip_in = [p.kernel.shape[2] for p in model.decoder.skip_projections]
    assert skip_in == [16 + 8, 8 + 4, 8 + 4, 4 + 2]
    _assert_image_branch_runs(model, config)

    # Row 1 has no depth encoder: the setting changes nothing there.
    def parameters(**overrides):
        row1 = model_config("tiny", **ablation_switches(1), **overrides)
        return count_parameters(nnx.eval_shape(lambda: DepthModel(row1, rngs=nnx.Rngs(0))))

    assert parameters(depth_encoder_widths=(2, 4, 4, 8, 12)) == parameters()
    with pytest.raises(ValueError, match="depth_encoder_widths"):
        model_config("tiny", depth_encoder_widths=(2, 4, 6, 8, 12))  # 6 not divisible by 4
    with pytest.raises(ValueError, match="depth_encoder_widths"):
        model_config("tiny", depth_encoder_widths=(2, 4, 4, 8))
