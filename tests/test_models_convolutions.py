"""The network's convolutions against XLA's own: same parameters, same values, same gradients.

`ed_jax.models.convolutions` rewrites the 1x1, depthwise 3x3 and dense 3x3 convolutions for
speed (a matmul, shifted multiply-adds with a native kernel gradient on one CPU device, im2col).
Every rewrite must keep the numbers: outputs and gradients equal ``lax.conv_general_dilated``'s
within 1e-5 relative, and the whole model's gradients equal those of the model built on the
reference convolutions.

The test process has 4 host devices (conftest), where ``depthwise_kernel_grad.usable`` is False;
the ``native_kernel_grad`` fixture turns the native path on so that both paths are tested.
"""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from jax import lax

from ed_jax.models import convolutions, depthwise_kernel_grad, model_config
from ed_jax.models.convolutions import Conv3x3, DepthwiseConv3x3, PointwiseConv
from ed_jax.train.model_init import init_model

RNG = np.random.default_rng(0)
NHWC = ("NHWC", "HWIO", "NHWC")


@pytest.fixture
def native_kernel_grad(monkeypatch):
    """depthwise_conv3x3 takes the native kernel gradient in this 4-device process."""
    monkeypatch.setattr(depthwise_kernel_grad, "usable", lambda x: True)


def _reference_conv(x, kernel, bias=None, groups=1):
    out = lax.conv_general_dilated(
        x,
        kernel,
        (1, 1),
        "SAME",
        dimension_numbers=NHWC,
        feature_group_count=groups,
        precision=lax.Precision.HIGHEST,
    )
    return out if bias is None else out + bias


def _relative_error(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


def _value_and_grads(fn, x, params):
    """fn(x, *params) [B, H, W, C] → its value and the gradients of a nonlinear scalar of it
    with respect to x and every parameter (tanh, so no gradient is a plain constant)."""
    loss = lambda x, *p: jnp.sum(jnp.tanh(fn(x, *p)) * jnp.arange(1.0, 1.0 + fn(x, *p).shape[-1]))
    grads = jax.grad(loss, argnums=tuple(range(1 + len(params))))(x, *params)
    return fn(x, *params), grads


def _assert_matches(fn, reference, x, params):
    out, grads = _value_and_grads(fn, x, params)
    ref_out, ref_grads = _value_and_grads(reference, x, params)
    assert out.shape == ref_out.shape
    assert _relative_error(out, ref_out) < 1e-5
    for grad, ref_grad in zip(grads, ref_grads, strict=True):
        assert grad.shape == ref_grad.shape
        assert _relative_error(grad, ref_grad) < 1e-5


@pytest.mark.parametrize("use_bias", [False, True])
def test_pointwise_conv_has_nnx_convs_parameters_values_and_gradients(use_bias):
    conv = PointwiseConv(6, 10, use_bias=use_bias, rngs=nnx.Rngs(3))
    twin = nnx.Conv(6, 10, kernel_size=(1, 1), use_bias=use_bias, rngs=nnx.Rngs(3))
    np.testing.assert_array_equal(conv.kernel[...], twin.kernel[...])
    assert (conv.bias is None) == (twin.bias is None)
    x = jnp.asarray(RNG.normal(size=(2, 5, 7, 6)), jnp.float32)
    graphdef, _ = nnx.split(conv)

    def ours(x, kernel, bias=None):
        params = {"kernel": kernel} if bias is None else {"kernel": kernel, "bias": bias}
        return nnx.merge(graphdef, params)(x)

    params = (conv.kernel[...],)
    if use_bias:
        params += (jnp.asarray(RNG.normal(size=(10,)), jnp.float32),)
    _assert_matches(ours, _reference_conv, x, params)


@pytest.mark.parametrize("shape", [(2, 5, 7, 3), (1, 1, 1, 4), (3, 2, 9, 17), (1, 6, 1, 8)])
def test_native_kernel_grad_equals_the_float64_sum_of_shifted_products(shape):
    rng = np.random.default_rng(sum(shape))
    x = rng.normal(size=shape).astype(np.float32)
    g = rng.normal(size=shape).astype(np.float32)
    out = np.full((3, 3, shape[-1]), np.nan, np.float32)
    depthwise_kernel_grad.kernel_grad(x, g, out)
    _, h, w, _ = shape
    padded = np.pad(x.astype(np.float64), ((0, 0), (1, 1), (1, 1), (0, 0)))
    expected = np.stack(
        [
            np.stack([(padded[:, i : i + h, j : j + w] * g).sum((0, 1, 2)) for j in range(3)])
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())


def test_native_kernel_grad_is_only_used_on_one_cpu_device_in_float32(monkeypatch):
    x = jnp.zeros((1, 4, 4, 2), jnp.float32)
    assert jax.device_count() == 4 and not depthwise_kernel_grad.usable(x)  # would gather
    monkeypatch.setattr(jax, "device_count", lambda: 1)
    assert depthwise_kernel_grad.usable(x)
    assert not depthwise_kernel_grad.usable(x.astype(jnp.bfloat16))
    monkeypatch.setenv(depthwise_kernel_grad.ENV_SWITCH, "0")
    assert not depthwise_kernel_grad.usable(x)


def test_native_kernel_grad_rejects_operands_it_cannot_read():
    with pytest.raises(ValueError, match=r"x shape \(1, 4, 4, 2\) and g shape \(1, 4, 4, 3\)"):
        depthwise_kernel_grad.depthwise_kernel_grad(
            jnp.zeros((1, 4, 4, 2)), jnp.zeros((1, 4, 4, 3))
        )


def test_depthwise_native_gradient_equals_the_grouped_convolutions(native_kernel_grad):
    rng = np.random.default_rng(7)
    x = jnp.asarray(rng.normal(size=(3, 6, 9, 7)), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=(3, 3, 1, 7)), jnp.float32)
    ours = jax.jit(lambda x, k: convolutions.depthwise_conv3x3(x, k[:, :, 0, :]))
    _assert_matches(ours, lambda x, k: _reference_conv(x, k, groups=7), x, (kernel,))
    # The gradient really ran through the custom call, not XLA's fallback.
    hlo = jax.jit(jax.grad(lambda x, k: jnp.sum(ours(x, k) ** 2), argnums=1)).lower(x, kernel)
    assert depthwise_kernel_grad.TARGET in hlo.as_text()


def test_depthwise_shifted_form_equals_the_grouped_convolution_and_its_gradients():
    conv = DepthwiseConv3x3(7, rngs=nnx.Rngs(1))
    x = jnp.asarray(RNG.normal(size=(3, 6, 9, 7)), jnp.float32)
    kernel = conv.kernel[...]  # [3, 3, 1, C]
    _assert_matches(
        lambda x, k: convolutions.depthwise_conv3x3(x, k[:, :, 0, :]),
        lambda x, k: _reference_conv(x, k, groups=7),
        x,
        (kernel,),
    )
    # The module reads its parameter the same way.
    np.testing.assert_allclose(conv(x), _reference_conv(x, kernel, groups=7), atol=1e-5)


@pytest.mark.parametrize("out_channels", [1, 3, 4, 12])
def test_conv3x3_both_paths_have_nnx_convs_parameters_values_and_gradients(out_channels):
    # From 4 input channels: 1 and 3 outputs take the tap-outputs form, 4 and 12 im2col.
    init = nnx.initializers.constant(0.25)
    conv = Conv3x3(4, out_channels, bias_init=init, rngs=nnx.Rngs(2))
    twin = nnx.Conv(4, out_channels, kernel_size=(3, 3), bias_init=init, rngs=nnx.Rngs(2))
    np.testing.assert_array_equal(conv.kernel[...], twin.kernel[...])
    np.testing.assert_array_equal(conv.bias[...], twin.bias[...])
    x = jnp.asarray(RNG.normal(size=(2, 6, 10, 4)), jnp.float32)
    np.testing.assert_allclose(conv(x), twin(x), atol=1e-5)
    bias = jnp.asarray(RNG.normal(size=(out_channels,)), jnp.float32)
    _assert_matches(convolutions.conv3x3, _reference_conv, x, (conv.kernel[...], bias))


@pytest.mark.parametrize("form", ["tap_outputs_conv3x3", "im2col_conv3x3"])
@pytest.mark.parametrize("shape", [(2, 6, 10, 8, 2), (1, 1, 1, 3, 5), (3, 2, 9, 17, 1)])
def test_each_dense_form_equals_the_convolution_and_its_gradients(form, shape):
    # Each form alone, whichever conv3x3 would pick, down to 1x1 images (every tap but the
    # centre falls outside).
    b, h, w, c, o = shape
    rng = np.random.default_rng(sum(shape))
    x = jnp.asarray(rng.normal(size=(b, h, w, c)), jnp.float32)
    kernel = jnp.asarray(rng.normal(size=(3, 3, c, o)), jnp.float32)
    _assert_matches(getattr(convolutions, form), _reference_conv, x, (kernel,))
    # Under jit too, as the train steps run it (the tap form's backward is written out).
    _assert_matches(jax.jit(getattr(convolutions, form)), _reference_conv, x, (kernel,))


@contextlib.contextmanager
def _reference_convolutions(monkeypatch):
    """Every rewritten convolution computed by lax.conv_general_dilated instead."""

    def pointwise(self, x):
        return _reference_conv(x, self.kernel[...], None if self.bias is None else self.bias[...])

    def depthwise(self, x):
        return _reference_conv(x, self.kernel[...], groups=x.shape[-1])

    with monkeypatch.context() as patch:
        patch.setattr(PointwiseConv, "__call__", pointwise)
        patch.setattr(DepthwiseConv3x3, "__call__", depthwise)
        patch.setattr(convolutions, "conv3x3", _reference_conv)
        patch.setattr("ed_jax.models.decoder.conv3x3", _reference_conv)
        yield


@pytest.mark.parametrize("native", [False, True], ids=["xla_kernel_grad", "native_kernel_grad"])
def test_whole_model_gradients_equal_those_on_xlas_convolutions(monkeypatch, native):
    # small's widths (every convolution path: im2col and not, skips, gate, sampler) at a
    # quarter of its image size, for compile time.
    config = model_config("small", image_size=(48, 80))
    h, w = config.image_size
    model = init_model(config, 0)
    graphdef, params, rest = nnx.split(model, nnx.Param, ...)
    rng = np.random.default_rng(0)  # the same inputs for both kernel-gradient paths
    rgb = jnp.asarray(rng.uniform(size=(2, h, w, 3)), jnp.float32)
    prior = jnp.asarray(rng.uniform(2, 60, size=(2, h, w)), jnp.float32)
    text = jnp.asarray(rng.normal(size=(2, config.text_feature_dim)), jnp.float32)
    target = jnp.asarray(rng.uniform(2, 60, size=(2, h, w)), jnp.float32)
    key = jax.random.key(0)
    if native:
        monkeypatch.setattr(depthwise_kernel_grad, "usable", lambda x: True)

    def loss(params):
        model = nnx.merge(graphdef, params, rest)
        mu, sigma, _ = model.text_prior(text, 2)
        image_depth, _ = model.image_branch(rgb, prior, mu, sigma)
        text_depth, _ = model.text_branch(text, key, prior)
        return jnp.mean(jnp.log(image_depth / target) ** 2) + jnp.mean(
            jnp.log(text_depth / target) ** 2
        )

    grads = jax.grad(loss)(params)
    with _reference_convolutions(monkeypatch):
        reference = jax.grad(loss)(params)
    flat, flat_ref = jax.tree.leaves_with_path(grads), jax.tree.leaves(reference)
    assert len(flat) == len(flat_ref) > 20
    moved = 0
    for (path, grad), ref in zip(flat, flat_ref, strict=True):
        scale = float(np.max(np.abs(ref)))
        moved += scale > 0
        assert _relative_error(grad, ref) < 1e-5, jax.tree_util.keystr(path)
    assert moved > len(flat) // 2  # the comparison is not between zeros
