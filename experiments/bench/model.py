"""Benchmark of the network presets: parameters, XLA FLOPs, forward time, compile time.

Run ``python -m experiments.bench.model`` (all presets) or ``--presets tiny small``.
Prints one JSON object per preset (one line each). "forward" is inference at the preset's
image size: text VAE + image branch (``DepthModel.predict``), batch ``--batch`` (default 1).
For ``small`` it also times one gradient step of the image branch (batch 8, a scale-invariant
log loss), the cost of the CPU training step apart from the optimiser update.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
from flax import nnx

from ed_jax import cli
from ed_jax.models import PARAMETER_GROUPS, DepthModel, count_parameters, model_config

#: Timed repetitions after one warm-up; the paper preset is costly on CPU, so fewer.
REPEATS = {"tiny": 20, "small": 10, "paper": 3}


def _inputs(config, batch, key):
    h, w = config.image_size
    k1, k2, k3 = jax.random.split(key, 3)
    rgb = jax.random.uniform(k1, (batch, h, w, 3))
    embodied = jax.random.uniform(k2, (batch, h, w), minval=1.0, maxval=config.max_depth)
    text = jax.random.normal(k3, (batch, config.text_feature_dim))
    return rgb, embodied, text


def _median_ms(fn, args, repeats):
    jax.block_until_ready(fn(*args))  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def bench_preset(name: str, batch: int, repeats: int | None = None) -> dict:
    config = model_config(name)
    model = DepthModel(config, rngs=nnx.Rngs(0))
    graphdef, state = nnx.split(model)
    rgb, embodied, text = _inputs(config, batch, jax.random.key(0))

    def forward(state, rgb, embodied, text):
        return nnx.merge(graphdef, state).predict(rgb, embodied, text)

    start = time.perf_counter()
    compiled = jax.jit(forward).lower(state, rgb, embodied, text).compile()
    compile_s = time.perf_counter() - start
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    repeats = repeats or REPEATS[name]
    result = {
        "preset": name,
        "image_size": list(config.image_size),
        "batch": batch,
        "parameters": count_parameters(model),
        "parameters_by_submodule": {
            k: count_parameters(getattr(model, k)) for k in PARAMETER_GROUPS
        },
        "forward_flops": float(cost.get("flops", float("nan"))),
        "forward_gflops_per_image": float(cost.get("flops", float("nan"))) / batch / 1e9,
        "forward_ms_median": _median_ms(compiled, (state, rgb, embodied, text), repeats),
        "jit_compile_s": compile_s,
        "repeats": repeats,
        "cpu_count": os.cpu_count(),
        "device": jax.devices()[0].device_kind,
    }
    if name == "small":
        result.update(_bench_image_gradient(config, graphdef, state, repeats))
    return result


def _bench_image_gradient(config, graphdef, state, repeats, batch=8):
    rgb, embodied, text = _inputs(config, batch, jax.random.key(1))
    gt = embodied

    def loss_fn(state):
        model = nnx.merge(graphdef, state)
        mu, sigma, _ = model.encode_text(text)
        depth, _ = model.image_branch(rgb, embodied, mu, sigma)
        g = jnp.log(depth) - jnp.log(gt)
        return jnp.sqrt(jnp.mean(g**2) - 0.85 * jnp.mean(g) ** 2)

    start = time.perf_counter()
    step = jax.jit(jax.value_and_grad(loss_fn)).lower(state).compile()
    compile_s = time.perf_counter() - start
    return {
        "image_grad_step_batch": batch,
        "image_grad_step_ms_median": _median_ms(step, (state,), repeats),
        "image_grad_step_compile_s": compile_s,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["tiny", "small", "paper"])
    parser.add_argument("--batch", type=cli.positive_int, default=1)
    parser.add_argument(
        "--repeats", type=cli.positive_int, default=None, help="override timed repetitions"
    )
    args = parser.parse_args(argv)
    for name in args.presets:
        print(json.dumps(bench_preset(name, args.batch, args.repeats)), flush=True)


if __name__ == "__main__":
    cli.run(main)
