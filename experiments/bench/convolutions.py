"""Convolution forms benchmark: ``python -m experiments.bench.convolutions [--batch-size 4]``.

Prints JSON: forward + backward ms (median; gradients with respect to the input and the
kernel of ``sum(tanh(conv(x)))``) of each way to compute the network's three convolution
kinds, at the shapes the ``small`` preset runs them (96×320 images):

- ``pointwise``: 1x1 as ``conv_general_dilated`` against the matmul over pixels that
  ``ed_jax.models.convolutions.PointwiseConv`` uses;
- ``depthwise``: grouped ``conv_general_dilated`` against the nine shifted multiply-adds of
  ``depthwise_conv3x3``, differentiated by XLA (``shifted_multiply_adds``) and with the native
  kernel gradient of ``ed_jax.models.depthwise_kernel_grad`` (``native_kernel_grad``, where
  it is usable: one CPU device);
- ``dense3x3``: ``conv_general_dilated`` against ``im2col_conv3x3`` and
  ``tap_outputs_conv3x3`` (``conv3x3`` takes the tap-outputs form where C_out < C_in, im2col
  otherwise).

Each row also gives the largest relative difference of the gradients from the first form's.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
from jax import lax

from ed_jax import cli
from ed_jax.models import convolutions, depthwise_kernel_grad
from experiments.bench.common import machine, median_ms

_NHWC = ("NHWC", "HWIO", "NHWC")

#: (H, W, C_in, C_out) per kind, at the small preset's sizes.
POINTWISE_SHAPES = [(24, 80, 24, 126), (24, 80, 63, 24), (12, 40, 48, 254), (48, 160, 8, 32)]
DEPTHWISE_SHAPES = [(24, 80, 126), (12, 40, 254), (48, 160, 16)]
DENSE_SHAPES = [
    (96, 320, 8, 1),  # depth head (text branch)
    (96, 320, 8, 2),  # depth head + prior trust (image branch)
    (96, 320, 8, 4),  # RGB encoder's first downsample
    (48, 160, 16, 6),
    (96, 320, 3, 8),  # RGB patch embedding
    (48, 160, 8, 32),  # decoder upsamples
    (24, 80, 24, 32),
    (12, 40, 48, 96),
]


def _xla_conv(x, kernel, groups=1):
    return lax.conv_general_dilated(
        x, kernel, (1, 1), "SAME", dimension_numbers=_NHWC, feature_group_count=groups
    )


def _matmul_1x1(x, kernel):
    b, h, w, c = x.shape
    return (x.reshape(-1, c) @ kernel.reshape(c, -1)).reshape(b, h, w, -1)


def _time_forms(forms: dict, x, kernel, runs: int) -> dict:
    row, reference = {}, None
    for name, fn in forms.items():
        loss = lambda x, k, fn=fn: jnp.sum(jnp.tanh(fn(x, k)))
        grad = jax.jit(jax.grad(loss, argnums=(0, 1))).lower(x, kernel).compile()
        grads = grad(x, kernel)
        if reference is None:
            reference = grads
        diff = max(
            float(jnp.max(jnp.abs(g - r)) / jnp.maximum(jnp.max(jnp.abs(r)), 1e-30))
            for g, r in zip(grads, reference, strict=True)
        )
        row[name] = {
            "forward_backward_ms": round(median_ms(lambda g=grad: g(x, kernel), runs=runs), 3),
            "max_relative_difference": float(f"{diff:.2e}"),
        }
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-size", type=cli.positive_int, default=4)
    parser.add_argument("--runs", type=cli.positive_int, default=20)
    args = parser.parse_args(argv)
    b, key = args.batch_size, jax.random.key(0)
    normal = lambda shape, i: jax.random.normal(jax.random.fold_in(key, i), shape, jnp.float32)
    out = {"machine": machine(), "batch_size": b, "pointwise": [], "depthwise": [], "dense3x3": []}
    for h, w, c, o in POINTWISE_SHAPES:
        forms = {"conv_general_dilated": _xla_conv, "matmul": _matmul_1x1}
        row = _time_forms(forms, normal((b, h, w, c), 0), normal((1, 1, c, o), 1), args.runs)
        out["pointwise"].append({"shape": [b, h, w, c, o], **row})
    for h, w, c in DEPTHWISE_SHAPES:
        forms = {
            "grouped_conv_general_dilated": lambda x, k: _xla_conv(x, k, groups=x.shape[-1]),
            "shifted_multiply_adds": lambda x, k: convolutions._depthwise_taps(x, k[:, :, 0]),
        }
        if depthwise_kernel_grad.usable(x := normal((b, h, w, c), 0)):
            forms["native_kernel_grad"] = lambda x, k: convolutions.depthwise_conv3x3(x, k[:, :, 0])
        row = _time_forms(forms, x, normal((3, 3, 1, c), 1), args.runs)
        out["depthwise"].append({"shape": [b, h, w, c], **row})
    for h, w, c, o in DENSE_SHAPES:
        forms = {
            "conv_general_dilated": _xla_conv,
            "im2col": convolutions.im2col_conv3x3,
            "tap_outputs": convolutions.tap_outputs_conv3x3,
        }
        kernel = 0.1 * normal((3, 3, c, o), 1)
        row = _time_forms(forms, normal((b, h, w, c), 0), kernel, args.runs)
        out["dense3x3"].append({"shape": [b, h, w, c, o], **row})
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    cli.run(main)
