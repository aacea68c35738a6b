"""The convolutions of the network (1x1, 3x3 depthwise, 3x3 dense), written for XLA's CPU backend.

All three keep ``nnx.Conv``'s parameters (names, shapes, initial values from the same random
draws), so checkpoints and the PyTorch peer's weight mapping are unaffected; only the
computation differs, within float32 rounding (tests/test_models_convolutions.py).

Why not ``nnx.Conv`` (forward + backward on 2 CPU cores, ``python -m
experiments.bench.convolutions``, and both train steps of ``small`` timed side by side in one
process; numbers in docs/results.md):

- a 1x1 convolution lowered as ``conv_general_dilated`` is 2-4x slower than the same product
  written as a matmul over the flattened pixels ([4, 24, 80, 24] → 126 channels: 5.8 ms
  against 1.5 ms): XLA transposes both operands of the kernel gradient first;
- a grouped (depthwise) ``conv_general_dilated`` is 15-25x slower than nine shifted
  multiply-adds; their kernel gradient, which XLA computes from nine materialised shifted copies
  of the input, comes from a native kernel on one CPU device
  (``ed_jax/models/depthwise_kernel_grad.py``): forward + backward 1.6-2.8x faster again;
- a dense 3x3 convolution shifts the narrower of its two sides: with fewer outputs than inputs
  (the depth head's 8 → 1 or 2 channels, every Restormer downsample's C → C/2) one matmul to
  the nine taps' products and their shifted sum (:func:`tap_outputs_conv3x3`, 3-4x faster than
  ``conv_general_dilated`` at the head's 96×320×8 → 1 or 2), otherwise one matmul over the nine
  taps stacked along the channels (:func:`im2col_conv3x3`, 1.3-2x faster). Both steps of
  ``small``: text 1.11x, image 1.26x faster than with ``conv_general_dilated`` below 8 output
  channels (the previous rule).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax.models import depthwise_kernel_grad

_PAD_HW = ((0, 0), (1, 1), (1, 1), (0, 0))  # 'SAME' zero padding of a 3x3 window, NHWC
_LECUN_NORMAL = nnx.initializers.lecun_normal()  # nnx.Conv's default kernel initialiser


def _conv_parameters(kernel_shape, use_bias, kernel_init, bias_init, rngs: nnx.Rngs):
    """(kernel Param [kh, kw, C_in, C_out], bias Param [C_out] or nnx.data(None)), their random
    keys drawn in nnx.Conv's order (kernel, then bias) so initial values are identical."""
    kernel = nnx.Param(kernel_init(rngs.params(), kernel_shape))
    if not use_bias:
        return kernel, nnx.data(None)
    return kernel, nnx.Param(bias_init(rngs.params(), (kernel_shape[-1],), jnp.float32))


class PointwiseConv(nnx.Module):
    """1x1 convolution as a matmul over pixels: [B, H, W, C_in] → [B, H, W, C_out].

    Same parameters as ``nnx.Conv(C_in, C_out, kernel_size=(1, 1))``: ``kernel``
    [1, 1, C_in, C_out] (LeCun normal by default) and, with ``use_bias``, ``bias`` [C_out].
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        use_bias: bool = True,
        kernel_init=_LECUN_NORMAL,
        rngs: nnx.Rngs,
    ):
        self.kernel, self.bias = _conv_parameters(
            (1, 1, in_channels, out_channels), use_bias, kernel_init, nnx.initializers.zeros, rngs
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        *lead, channels = x.shape
        kernel = self.kernel[...]
        out = x.reshape(-1, channels) @ kernel.reshape(channels, kernel.shape[-1])
        if self.bias is not None:
            out = out + self.bias[...]
        return out.reshape(*lead, kernel.shape[-1])


def _depthwise_taps(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """3x3 depthwise 'SAME' cross-correlation as nine shifted multiply-adds (XLA fuses them into
    one loop over the padded input): x [B, H, W, C], kernel [3, 3, C] → [B, H, W, C]."""
    _, h, w, _ = x.shape
    padded = jnp.pad(x, _PAD_HW)  # [B, H+2, W+2, C]
    out = jnp.zeros_like(x)
    for i in range(3):
        for j in range(3):
            out = out + padded[:, i : i + h, j : j + w, :] * kernel[i, j]
    return out


@jax.custom_vjp
def _depthwise_native_grad(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """:func:`_depthwise_taps` whose kernel gradient comes from the native CPU kernel."""
    return _depthwise_taps(x, kernel)


def _depthwise_native_grad_forward(x, kernel):
    return _depthwise_taps(x, kernel), (x, kernel)


def _depthwise_native_grad_backward(residuals, g):
    x, kernel = residuals
    # The input gradient is the correlation of g with the flipped kernel (one fused loop, as
    # the forward pass); the kernel gradient reads x and g once in native code.
    return _depthwise_taps(g, kernel[::-1, ::-1]), depthwise_kernel_grad.depthwise_kernel_grad(x, g)


_depthwise_native_grad.defvjp(_depthwise_native_grad_forward, _depthwise_native_grad_backward)


def depthwise_conv3x3(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """3x3 depthwise cross-correlation with zero 'SAME' padding, no bias.

    Nine shifted multiply-adds. JAX differentiates them, except on one CPU device, where the
    kernel gradient comes from ``ed_jax.models.depthwise_kernel_grad`` (XLA would keep nine
    shifted copies of x for it; the native kernel reads x once). Same numbers either way,
    within float32 rounding.

    Args:
        x: [B, H, W, C].
        kernel: [3, 3, C] (tap (i, j) multiplies the pixel at offset (i - 1, j - 1)).

    Returns:
        [B, H, W, C].
    """
    if depthwise_kernel_grad.usable(x):
        return _depthwise_native_grad(x, kernel)
    return _depthwise_taps(x, kernel)


class DepthwiseConv3x3(nnx.Module):
    """3x3 depthwise convolution, 'SAME' zero padding, no bias: [B, H, W, C] → [B, H, W, C].

    Same parameter (``kernel`` [3, 3, 1, C]) and result as ``nnx.Conv(C, C, 3,
    feature_group_count=C, use_bias=False)``, computed by :func:`depthwise_conv3x3`.
    """

    def __init__(self, channels: int, *, rngs: nnx.Rngs):
        self.kernel = nnx.Param(_LECUN_NORMAL(rngs.params(), (3, 3, 1, channels)))

    def __call__(self, x: jax.Array) -> jax.Array:
        return depthwise_conv3x3(x, self.kernel[:, :, 0, :])


class Conv3x3(nnx.Module):
    """3x3 convolution, stride 1, zero 'SAME' padding: [B, H, W, C_in] → [B, H, W, C_out].

    Same parameters as ``nnx.Conv(C_in, C_out, kernel_size=(3, 3), padding="SAME")``:
    ``kernel`` [3, 3, C_in, C_out] (HWIO) and, with ``use_bias``, ``bias`` [C_out].
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        *,
        use_bias: bool = True,
        kernel_init=_LECUN_NORMAL,
        bias_init=nnx.initializers.zeros,
        rngs: nnx.Rngs,
    ):
        self.kernel, self.bias = _conv_parameters(
            (3, 3, in_channels, out_channels), use_bias, kernel_init, bias_init, rngs
        )

    def __call__(self, x: jax.Array) -> jax.Array:
        return conv3x3(x, self.kernel[...], None if self.bias is None else self.bias[...])


def im2col_conv3x3(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """3x3 'SAME' convolution as one matmul over the nine taps stacked along the channels:
    x [B, H, W, C_in], kernel [3, 3, C_in, C_out] (HWIO) → [B, H, W, C_out]."""
    b, h, w, channels = x.shape
    out_channels = kernel.shape[-1]
    out = _im2col_patches(x) @ kernel.reshape(9 * channels, out_channels)
    return out.reshape(b, h, w, out_channels)


def _im2col_patches(x: jax.Array) -> jax.Array:
    """x [B, H, W, C] → [B·H·W, 9·C]: tap (i, j) holds x shifted by (i − 1, j − 1) (zero
    outside the image), tap-major (i, j, c), the order of kernel.reshape(9·C, C_out)."""
    _, h, w, channels = x.shape
    padded = jnp.pad(x, _PAD_HW)
    patches = jnp.concatenate(
        [padded[:, i : i + h, j : j + w, :] for i in range(3) for j in range(3)], axis=-1
    )
    return patches.reshape(-1, 9 * channels)


def _taps_kernel(kernel: jax.Array) -> jax.Array:
    """HWIO kernel [3, 3, C_in, C_out] → [C_in, 9·C_out], tap-major (i, j, o) along the columns."""
    channels, out_channels = kernel.shape[2:]
    return kernel.reshape(9, channels, out_channels).transpose(1, 0, 2).reshape(channels, -1)


def _sum_shifted_taps(taps: jax.Array, out_channels: int) -> jax.Array:
    """[B, H, W, 9·C_out] per-tap products → [B, H, W, C_out]: output pixel (y, x) adds tap
    (i, j)'s product at input pixel (y + i − 1, x + j − 1), zero outside the image."""
    _, h, w, _ = taps.shape
    padded = jnp.pad(taps, _PAD_HW)
    out = None
    for i in range(3):
        for j in range(3):
            tap = 3 * i + j
            term = padded[:, i : i + h, j : j + w, tap * out_channels : (tap + 1) * out_channels]
            out = term if out is None else out + term
    return out


@jax.custom_vjp
def tap_outputs_conv3x3(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """3x3 'SAME' convolution as one matmul to the nine taps' products, then their shifted sum:
    x [B, H, W, C_in], kernel [3, 3, C_in, C_out] (HWIO) → [B, H, W, C_out].

    The transpose of im2col: it shifts 9·C_out product channels instead of 9·C_in input ones,
    so it reads and writes less wherever C_out < C_in (the depth head's 8 → 1 or 2, every
    Restormer downsample's C → C/2). The backward pass is written out, as two matmuls
    against the shifted output gradient: XLA's own transpose of the channel slices is 2-4x
    slower.
    """
    b, h, w, channels = x.shape
    out_channels = kernel.shape[-1]
    taps = (x.reshape(-1, channels) @ _taps_kernel(kernel)).reshape(b, h, w, 9 * out_channels)
    return _sum_shifted_taps(taps, out_channels)


def _tap_outputs_forward(x, kernel):
    return tap_outputs_conv3x3(x, kernel), (x, kernel)


def _tap_outputs_backward(residuals, g):
    x, kernel = residuals
    channels, out_channels = kernel.shape[2:]
    # Tap (i, j)'s product at pixel p reached the output at p − (i − 1, j − 1), so its gradient
    # is g shifted the other way: im2col's patches of g against the flipped kernel's taps.
    flipped = kernel[::-1, ::-1]
    g_patches = _im2col_patches(g)  # [B·H·W, 9·C_out]
    dx = (g_patches @ _taps_kernel(flipped).T).reshape(x.shape)
    d_flipped = x.reshape(-1, channels).T @ g_patches  # [C_in, 9·C_out], the flipped taps
    d_flipped = d_flipped.reshape(channels, 9, out_channels).transpose(1, 0, 2)
    return dx, d_flipped.reshape(kernel.shape)[::-1, ::-1]


tap_outputs_conv3x3.defvjp(_tap_outputs_forward, _tap_outputs_backward)


def conv3x3(x: jax.Array, kernel: jax.Array, bias: jax.Array | None = None) -> jax.Array:
    """:class:`Conv3x3`'s computation: x [B, H, W, C_in], kernel [3, 3, C_in, C_out] (HWIO),
    bias [C_out] or None → [B, H, W, C_out].

    :func:`tap_outputs_conv3x3` where C_out < C_in, :func:`im2col_conv3x3` otherwise: each
    shifts the narrower side. Both beat ``conv_general_dilated`` forward + backward at every
    shape of ``small`` (``python -m experiments.bench.convolutions``).
    """
    if kernel.shape[-1] < kernel.shape[-2]:
        out = tap_outputs_conv3x3(x, kernel)
    else:
        out = im2col_conv3x3(x, kernel)
    return out if bias is None else out + bias
