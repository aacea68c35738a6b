"""Components of the network against NumPy references of the paper's / Restormer's equations."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ed_jax.models import (
    ChannelAttention,
    ConcatFusion,
    CrossModalityFusion,
    DepthDecoder,
    Downsample,
    GatedFeedForward,
    TextVAE,
    Upsample,
    gaussian_kl,
    normalize_embodied_depth,
    pixel_shuffle,
    pixel_unshuffle,
)
from ed_jax.models.decoder import depth_to_logits
from ed_jax.models.restormer import DepthwiseConv3x3

RNG = np.random.default_rng(0)


def _conv1x1(x, kernel):
    return np.einsum("bhwc,cd->bhwd", x, np.asarray(kernel)[0, 0])


def _depthwise3x3(x, kernel):
    kernel = np.asarray(kernel)
    _, h, w, _ = x.shape
    padded = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    return sum(
        padded[:, i : i + h, j : j + w] * kernel[i, j, 0] for i in range(3) for j in range(3)
    )


def test_pixel_unshuffle_uses_pytorch_channel_order_and_shuffle_inverts_it():
    x = RNG.normal(size=(2, 4, 6, 3)).astype(np.float32)
    y = np.asarray(pixel_unshuffle(jnp.asarray(x), 2))
    assert y.shape == (2, 2, 3, 12)
    # torch.nn.PixelUnshuffle: out[c*r*r + i*r + j] at (y, x) = in[c] at (r*y + i, r*x + j).
    for c in range(3):
        for i in range(2):
            for j in range(2):
                np.testing.assert_array_equal(y[..., c * 4 + i * 2 + j], x[:, i::2, j::2, c])
    np.testing.assert_array_equal(np.asarray(pixel_shuffle(jnp.asarray(y), 2)), x)
    with pytest.raises(ValueError, match="divisible"):
        pixel_unshuffle(jnp.zeros((1, 3, 4, 1)), 2)


def test_depthwise_conv_equals_grouped_convolution():
    conv = DepthwiseConv3x3(5, rngs=nnx.Rngs(0))
    x = jnp.asarray(RNG.normal(size=(2, 7, 9, 5)), jnp.float32)
    grouped = jax.lax.conv_general_dilated(
        x,
        conv.kernel[...],
        (1, 1),
        "SAME",
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
        feature_group_count=5,
    )
    np.testing.assert_allclose(conv(x), grouped, rtol=1e-5, atol=1e-5)


def test_channel_attention_matches_restormer_mdta():
    heads, c = 2, 8
    attn = ChannelAttention(c, heads, rngs=nnx.Rngs(1))
    attn.temperature[...] = jnp.asarray([0.5, 2.0]).reshape(2, 1, 1)
    x = RNG.normal(size=(2, 4, 5, c)).astype(np.float32)
    qkv = _depthwise3x3(_conv1x1(x, attn.qkv.kernel[...]), attn.qkv_dwconv.kernel[...])
    q, k, v = np.split(qkv, 3, axis=-1)
    b, h, w = x.shape[:3]

    def heads_first(t):  # rearrange 'b (head c) h w -> b head c (h w)'
        return t.reshape(b, h * w, heads, c // heads).transpose(0, 2, 3, 1)

    q, k, v = heads_first(q), heads_first(k), heads_first(v)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    k /= np.linalg.norm(k, axis=-1, keepdims=True)
    logits = q @ k.transpose(0, 1, 3, 2) * np.array([0.5, 2.0]).reshape(1, 2, 1, 1)
    weights = np.exp(logits - logits.max(-1, keepdims=True))
    weights /= weights.sum(-1, keepdims=True)
    out = (weights @ v).transpose(0, 3, 1, 2).reshape(b, h, w, c)
    expected = _conv1x1(out, attn.project_out.kernel[...])
    np.testing.assert_allclose(attn(jnp.asarray(x)), expected, rtol=2e-4, atol=2e-5)


def test_gated_feed_forward_uses_exact_gelu():
    ffn = GatedFeedForward(4, 2.66, rngs=nnx.Rngs(2))
    assert ffn.hidden == 10  # int(4 * 2.66), as Restormer truncates
    x = 3.0 * RNG.normal(size=(1, 3, 3, 4)).astype(np.float32)
    hidden = _depthwise3x3(_conv1x1(x, ffn.project_in.kernel[...]), ffn.dwconv.kernel[...])
    x1, x2 = np.split(hidden, 2, axis=-1)
    erf = np.vectorize(math.erf)
    exact = 0.5 * x1 * (1.0 + erf(x1 / np.sqrt(2.0)))
    expected = _conv1x1(exact * x2, ffn.project_out.kernel[...])
    np.testing.assert_allclose(ffn(jnp.asarray(x)), expected, rtol=1e-4, atol=1e-5)
    tanh_gelu = np.asarray(jax.nn.gelu(jnp.asarray(x1), approximate=True))
    assert np.abs(tanh_gelu - exact).max() > 1e-5  # the two GELUs are distinguishable here


def test_down_and_upsampling_shapes():
    x = jax.ShapeDtypeStruct((2, 8, 12, 6), jnp.float32)

    def shape(make):  # abstract: no parameters drawn, nothing compiled
        graphdef, state = nnx.split(nnx.eval_shape(make))
        return jax.eval_shape(lambda s, x: nnx.merge(graphdef, s)(x), state, x).shape

    assert shape(lambda: Downsample(6, 12, rngs=nnx.Rngs(0))) == (2, 4, 6, 12)
    assert shape(lambda: Upsample(6, 3, rngs=nnx.Rngs(0))) == (2, 16, 24, 3)
    with pytest.raises(ValueError, match="divisible by 4"):
        Downsample(6, 10, rngs=nnx.Rngs(0))


def _softmax(x):
    e = np.exp(x - x.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


@pytest.mark.parametrize("heads", [1, 2])
def test_fusion_follows_the_paper_equations(heads):
    fusion = CrossModalityFusion(6, 5, 4, heads, rngs=nnx.Rngs(3))
    f_rgb = RNG.normal(size=(2, 2, 3, 6)).astype(np.float32)
    f_dep = RNG.normal(size=(2, 2, 3, 5)).astype(np.float32)
    fused, aux = fusion(jnp.asarray(f_rgb), jnp.asarray(f_dep))
    assert fused.shape == (2, 2, 3, 8) and fusion.out_channels == 8

    def qkv(layer, f):
        y = f.reshape(2, 6, -1) @ np.asarray(layer.kernel[...]) + np.asarray(layer.bias[...])
        return np.split(y, 3, axis=-1)  # Q, K, V [B, N, 4]

    q_r, k_r, v_r = qkv(fusion.rgb_qkv, f_rgb)
    q_d, k_d, v_d = qkv(fusion.depth_qkv, f_dep)
    c = 4 // heads
    for head in range(heads):
        s = slice(head * c, (head + 1) * c)
        a_rd = _softmax(q_r[..., s] @ k_d[..., s].transpose(0, 2, 1) / np.sqrt(c))
        a_dr = _softmax(q_d[..., s] @ k_r[..., s].transpose(0, 2, 1) / np.sqrt(c))
        np.testing.assert_allclose(
            aux["attention_rgb_to_depth"][:, head], a_rd, rtol=1e-4, atol=1e-6
        )
        np.testing.assert_allclose(
            aux["attention_depth_to_rgb"][:, head], a_dr, rtol=1e-4, atol=1e-6
        )
        f_fd = (a_rd @ v_d[..., s]).reshape(2, 2, 3, c)  # F_f^d: RGB queries, depth values
        f_fr = (a_dr @ v_r[..., s]).reshape(2, 2, 3, c)  # F_f^r: depth queries, RGB values
        np.testing.assert_allclose(fused[..., s], f_fd, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(
            fused[..., 4 + head * c : 4 + (head + 1) * c], f_fr, rtol=1e-4, atol=1e-5
        )


def test_fusion_residual_adds_the_query_tokens_own_value():
    plain = CrossModalityFusion(6, 5, 4, 2, rngs=nnx.Rngs(3))
    residual = CrossModalityFusion(6, 5, 4, 2, residual=True, rngs=nnx.Rngs(3))
    f_rgb = RNG.normal(size=(2, 2, 3, 6)).astype(np.float32)
    f_dep = RNG.normal(size=(2, 2, 3, 5)).astype(np.float32)
    fused_plain, _ = plain(jnp.asarray(f_rgb), jnp.asarray(f_dep))
    fused_residual, _ = residual(jnp.asarray(f_rgb), jnp.asarray(f_dep))

    def value(layer, f):
        y = f.reshape(2, 6, -1) @ np.asarray(layer.kernel[...]) + np.asarray(layer.bias[...])
        return np.split(y, 3, axis=-1)[2].reshape(2, 2, 3, 4)  # V [B, h, w, 4]

    expected = np.asarray(fused_plain) + np.concatenate(
        [value(plain.rgb_qkv, f_rgb), value(plain.depth_qkv, f_dep)], axis=-1
    )
    np.testing.assert_allclose(fused_residual, expected, rtol=1e-4, atol=1e-5)


def test_concat_fusion_has_no_parameters():
    fusion = ConcatFusion(3, 2)
    assert not jax.tree.leaves(nnx.state(fusion, nnx.Param))
    a, b = jnp.ones((1, 2, 2, 3)), jnp.zeros((1, 2, 2, 2))
    out, aux = fusion(a, b)
    np.testing.assert_array_equal(out, jnp.concatenate([a, b], -1))
    assert aux == {}
    rgb_only, _ = ConcatFusion(3, 0)(a, None)
    np.testing.assert_array_equal(rgb_only, a)
    with pytest.raises(ValueError, match="depth_features"):
        fusion(a, None)


def test_text_vae_is_two_leaky_relu_mlps():
    vae = TextVAE(12, (8, 6), 4, rngs=nnx.Rngs(4))
    t = RNG.normal(size=(3, 12)).astype(np.float32)

    def mlp(module, x):
        for i, layer in enumerate(module.layers):
            if i:
                x = np.where(x > 0, x, 0.01 * x)
            x = x @ np.asarray(layer.kernel[...]) + np.asarray(layer.bias[...])
        return x

    mu, sigma, log_var = vae(jnp.asarray(t))
    np.testing.assert_allclose(mu, mlp(vae.mean, t), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(log_var, mlp(vae.log_variance, t), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sigma, np.exp(0.5 * np.asarray(log_var)), rtol=1e-6)
    assert [layer.kernel.shape for layer in vae.mean.layers] == [(12, 8), (8, 6), (6, 4)]
    with pytest.raises(ValueError, match="text_feature"):
        vae(jnp.zeros((3, 11)))


def test_gaussian_kl():
    assert float(gaussian_kl(jnp.zeros(5), jnp.zeros(5))) == 0.0
    mu, log_var = jnp.asarray([1.0, -2.0]), jnp.asarray([0.5, -1.0])
    sigma2 = np.exp(np.asarray(log_var))
    # Paper: KL = -log(sigma) + (sigma^2 + mu^2)/2 - 1/2 per dimension.
    expected = np.sum(-0.5 * np.asarray(log_var) + (sigma2 + np.asarray(mu) ** 2) / 2 - 0.5)
    np.testing.assert_allclose(gaussian_kl(mu, log_var), expected, rtol=1e-6)


def test_decoder_output_parameterisation_and_initial_depth():
    def make():
        return DepthDecoder(
            3, (8, 8, 4, 4, 4), (0, 0, 0, 0, 0), (1, 1, 1, 1, 1), 2.66,
            min_depth=1e-3, max_depth=80.0, initial_depth=12.0, skip_channels=None,
            rngs=nnx.Rngs(5),
        )  # fmt: skip

    z = jnp.asarray(RNG.normal(size=(1, 1, 2, 3)), jnp.float32)
    # Built and run as one compiled program (LLVM optimisation off): ~10 eager compiles less.
    fast = {"xla_backend_optimization_level": 0}
    depth, aux = jax.jit(lambda z: make()(z)).lower(z).compile(compiler_options=fast)(z)
    assert depth.shape == (1, 16, 32)
    expected = 1e-3 + (80.0 - 1e-3) * jax.nn.sigmoid(aux["depth_logits"])
    np.testing.assert_allclose(depth, expected, rtol=1e-6)
    np.testing.assert_allclose(depth_to_logits(depth, 1e-3, 80.0), aux["depth_logits"], atol=1e-3)
    assert abs(float(jnp.median(depth)) - 12.0) < 2.0
    extreme = 1e-3 + (80.0 - 1e-3) * jax.nn.sigmoid(jnp.asarray([-200.0, 200.0]))
    assert float(extreme[0]) > 0 and float(extreme[1]) <= 80.0
    with pytest.raises(ValueError, match="skips"):
        nnx.eval_shape(make)(jnp.zeros((1, 1, 2, 3)), [jnp.zeros((1, 2, 4, 1))] * 4)


def test_embodied_depth_normalisation():
    depth = jnp.asarray([[0.0, 40.0, 80.0, 200.0, jnp.inf, jnp.nan, -3.0]])
    out = normalize_embodied_depth(depth, 80.0)
    assert out.shape == (1, 7, 2)
    # Log depth between 1 m and 80 m: 40 m sits at log(40)/log(80) ≈ 0.842, not 0.5.
    log_40 = np.log(40.0) / np.log(80.0)
    np.testing.assert_allclose(out[0, :, 0], [0.0, log_40, 1.0, 1.0, 1.0, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_array_equal(out[0, :, 1], [0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    # Below the 1 m floor the depth channel is 0 but the mask still says valid.
    near = normalize_embodied_depth(jnp.asarray([[0.5, 1.0, np.e]]), 80.0)
    np.testing.assert_allclose(near[0, :, 0], [0.0, 0.0, 1.0 / np.log(80.0)], rtol=1e-6)
    np.testing.assert_array_equal(near[0, :, 1], [1.0, 1.0, 1.0])


def test_decoder_embodied_prior_starts_at_the_embodied_depth():
    def make():
        return DepthDecoder(
            3, (8, 8, 4, 4, 4), (0, 0, 0, 0, 0), (1, 1, 1, 1, 1), 2.66,
            min_depth=1e-3, max_depth=80.0, initial_depth=12.0, skip_channels=None,
            embodied_prior=True, rngs=nnx.Rngs(5),
        )  # fmt: skip

    z = jnp.asarray(RNG.normal(size=(1, 1, 2, 3)), jnp.float32)
    prior = RNG.uniform(3.0, 70.0, size=(1, 16, 32)).astype(np.float32)
    prior[0, 0, :3] = [0.0, np.nan, np.inf]  # invalid, invalid, sky (→ the cap)
    fast = {"xla_backend_optimization_level": 0}

    def run(z, prior):
        decoder = make()
        plain, plain_aux = decoder(z)
        with_prior, prior_aux = decoder(z, None, prior)
        return plain, plain_aux["depth_logits"], with_prior, prior_aux["depth_logits"]

    plain, plain_logits, depth, logits = (
        jax.jit(run).lower(z, prior).compile(compiler_options=fast)(z, prior)
    )
    # gain 1 at init: logits = head(x) + logit(prior) - initial logit.
    initial = math.log((12.0 - 1e-3) / (80.0 - 12.0))
    fraction = np.clip((np.nan_to_num(prior, posinf=80.0) - 1e-3) / (80.0 - 1e-3), 1e-4, 0.999)
    offset = np.log(fraction) - np.log1p(-fraction) - initial
    offset[0, 0, :2] = 0.0
    np.testing.assert_allclose(logits, np.asarray(plain_logits) + offset, rtol=1e-4, atol=1e-4)
    # The untrained head is ~constant at the initial logit, so the output ≈ the prior.
    rel = np.abs(np.asarray(depth)[0, 1:] - prior[0, 1:]) / prior[0, 1:]
    assert np.median(rel) < 0.05
    # Invalid prior pixels keep the plain output; the sky pixel goes to (nearly) the cap.
    np.testing.assert_allclose(depth[0, 0, :2], plain[0, 0, :2], rtol=1e-6)
    assert float(depth[0, 0, 2]) > 70.0
    with pytest.raises(ValueError, match="prior_depth"):
        nnx.eval_shape(make)(z, None, jnp.zeros((1, 8, 8)))


def test_prior_gate_scales_only_the_correction_and_starts_at_one_half():
    def make(gate=True):
        return DepthDecoder(
            3, (8, 8, 4, 4, 4), (0, 0, 0, 0, 0), (1, 1, 1, 1, 1), 2.66,
            min_depth=1e-3, max_depth=80.0, initial_depth=12.0, skip_channels=None,
            embodied_prior=True, prior_gate=gate, rngs=nnx.Rngs(5),
        )  # fmt: skip

    z = jnp.asarray(RNG.normal(size=(2, 1, 2, 3)), jnp.float32)
    prior = jnp.asarray(RNG.uniform(3.0, 70.0, size=(2, 16, 32)), jnp.float32)
    fast = {"xla_backend_optimization_level": 0}

    def run(z, prior):
        gated, ungated = make(), make(gate=False)
        text_logits = gated(z)[1]["depth_logits"]
        _, gated_aux = gated(z, None, prior)
        _, ungated_aux = ungated(z, None, prior)  # same seed: same head weights
        offset = gated.prior_offset(prior)
        return text_logits, gated_aux, ungated_aux["depth_logits"], offset

    text_logits, aux, ungated_logits, offset = (
        jax.jit(run).lower(z, prior).compile(compiler_options=fast)(z, prior)
    )
    np.testing.assert_allclose(aux["prior_gate"], 0.5, atol=1e-7)  # zero kernel and bias
    initial = math.log((12.0 - 1e-3) / (80.0 - 12.0))
    correction = np.asarray(ungated_logits) - np.asarray(offset) - initial
    expected = initial + 0.5 * correction + np.asarray(offset)
    np.testing.assert_allclose(aux["depth_logits"], expected, rtol=1e-5, atol=1e-5)
    # The text branch (no prior) is the plain head: the gate never touches it.
    np.testing.assert_allclose(text_logits, np.asarray(ungated_logits) - offset, atol=1e-5)
    with pytest.raises(ValueError, match="prior_gate=True needs embodied_prior"):
        DepthDecoder(
            3, (8, 8, 4, 4, 4), (0, 0, 0, 0, 0), (1, 1, 1, 1, 1), 2.66,
            min_depth=1e-3, max_depth=80.0, initial_depth=12.0, skip_channels=None,
            embodied_prior=False, prior_gate=True, rngs=nnx.Rngs(5),
        )  # fmt: skip
