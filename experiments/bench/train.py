"""Train-step benchmark: ``python -m experiments.bench.train [--config small] [--batch-size 8]``.

Prints JSON: compile seconds of each step, step ms (median of repeated runs after
warm-up), images/s, FLOPs per step from XLA's cost analysis, achieved GFLOP/s,
the machine's measured f32 matmul peak (2048² matmul under jit) and the achieved
fraction of it, with ``os.cpu_count()``. It also measures memory bandwidth and
reports XLA's bytes accessed per step, so the roofline bound (min(peak,
intensity × bandwidth)) shows whether a step is memory- or compute-bound.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np


def matmul_peak_gflops(n: int = 2048, repeats: int = 10) -> float:
    """Median GFLOP/s of an n×n f32 matmul under jit (2n³ FLOPs)."""
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    f = jax.jit(jnp.matmul)
    f(a, b).block_until_ready()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(a, b).block_until_ready()
        times.append(time.perf_counter() - t)
    return 2 * n**3 / statistics.median(times) / 1e9


def memory_bandwidth_gbs(n: int = 1 << 25, repeats: int = 10) -> float:
    """Median GB/s of ``x * 2`` over 128 MiB of f32 under jit (one read + one write)."""
    x = jnp.ones((n,), jnp.float32)
    f = jax.jit(lambda a: a * 2.0)
    f(x).block_until_ready()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(x).block_until_ready()
        times.append(time.perf_counter() - t)
    return 2 * 4 * n / statistics.median(times) / 1e9


def _cost(compiled, name: str) -> float | None:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, list):
        analysis = analysis[0] if analysis else {}
    value = (analysis or {}).get(name)
    return float(value) if value is not None else None


def bench(config_name: str, batch_size: int, repeats: int, compiler_options: dict | None):
    from ed_jax.models import model_config
    from ed_jax.train import schedules, steps, train_state
    from ed_jax.train.losses import LossConfig
    from ed_jax.train.model_init import init_model

    config = model_config(config_name)
    h, w = config.image_size
    model = init_model(config, 0)
    optimizer = train_state.make_optimizer(train_state.OptimizerConfig())
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(0))
    lr = functools.partial(schedules.polynomial_lr, init_lr=1e-3, end_lr=1e-4, total_steps=1000)
    fns = steps.make_train_steps(graphdef, optimizer, loss_config=LossConfig(), learning_rate=lr)
    rng = np.random.default_rng(0)
    batch = {
        "image": rng.integers(0, 255, (batch_size, h, w, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 60, (batch_size, h, w)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 60, (batch_size, h, w)).astype(np.float32),
        "text_feature": rng.normal(size=(batch_size, config.text_feature_dim)).astype(np.float32),
    }
    batch = jax.device_put(batch)
    out = {}
    kinds = ["text", "image"] if config.uses_text else ["image"]
    for kind in kinds:
        fn = getattr(fns, kind)
        t = time.perf_counter()
        lowered = fn.lower(state, batch)
        compiled = lowered.compile(compiler_options=compiler_options)
        compile_s = time.perf_counter() - t
        flops = _cost(compiled, "flops")
        bytes_accessed = _cost(compiled, "bytes accessed")
        # Donation consumes the state: keep feeding the returned one.
        state, m = compiled(state, batch)
        jax.block_until_ready(m)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            state, m = compiled(state, batch)
            jax.block_until_ready(m)
            times.append(time.perf_counter() - t)
        median = statistics.median(times)
        out[kind] = {
            "compile_s": round(compile_s, 2),
            "step_ms_median": round(median * 1e3, 1),
            "images_per_s": round(batch_size / median, 2),
            "flops_per_step": flops,
            "achieved_gflops": round(flops / median / 1e9, 2) if flops else None,
            "bytes_accessed_per_step": bytes_accessed,
            # FLOPs per byte of memory traffic (XLA's estimate): below peak / bandwidth the
            # step is memory-bound, whatever the matmul peak.
            "arithmetic_intensity": round(flops / bytes_accessed, 2)
            if flops and bytes_accessed
            else None,
        }
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="small", help="model preset")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--fast-compile", action="store_true", help="XLA CPU backend optimisation level 0"
    )
    args = parser.parse_args(argv)
    from ed_jax.train.model_init import FAST_COMPILE_OPTIONS

    options = FAST_COMPILE_OPTIONS if args.fast_compile else None
    peak = matmul_peak_gflops()
    bandwidth = memory_bandwidth_gbs()
    result = {
        "config": args.config,
        "batch_size": args.batch_size,
        "cpu_count": os.cpu_count(),
        "backend": jax.default_backend(),
        "devices": jax.device_count(),
        "fast_compile": bool(args.fast_compile),
        "matmul_peak_gflops": round(peak, 2),
        "memory_bandwidth_gbs": round(bandwidth, 2),
        "ridge_point_flops_per_byte": round(peak / bandwidth, 2),
        "steps": bench(args.config, args.batch_size, args.repeats, options),
    }
    for step in result["steps"].values():
        if step["achieved_gflops"] is not None:
            step["fraction_of_peak"] = round(step["achieved_gflops"] / peak, 4)
        if step["arithmetic_intensity"] is not None:
            roofline = min(peak, step["arithmetic_intensity"] * bandwidth)
            step["roofline_gflops"] = round(roofline, 2)
            step["fraction_of_roofline"] = round(step["achieved_gflops"] / roofline, 4)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
