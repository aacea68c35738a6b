"""Train-step benchmark: ``python -m experiments.bench.train [--config small] [--batch-size 8]``.

``--peer torch`` also times the same two steps in PyTorch eager
(``experiments/bench/torch_peer.py``, the ``parity`` extra: ``pip install torch==2.13.0``) on
the same batch and parameters, and adds ``peer`` (its step ms) and
``step_ms_ratio_torch_over_jax`` (> 1: the JAX step is faster) to the JSON. The two take
``--rounds`` rounds of ``--repeats`` steps in turn, so that the machine's drift (tens of
percent within a minute on a shared VM) reaches both alike; each step also reports its
``ratio_torch_over_jax_per_round``.

Prints JSON: compile seconds of each step, step ms (median of all timed runs, each round after
two warm-up steps), images/s, FLOPs per step from XLA's cost analysis, achieved GFLOP/s,
the machine's measured f32 matmul peak (2048² matmul under jit) and the achieved
fraction of it, with ``os.cpu_count()``. It also measures memory bandwidth and
reports XLA's bytes accessed per step, so the roofline bound (min(peak,
intensity × bandwidth)) shows whether a step is memory- or compute-bound.

How to read it (what limits the step):

- ``memory_bandwidth_gbs``: *sustained* bandwidth over resident buffers (see
  :func:`memory_bandwidth`): the best of a reduction (read only) and an in-place
  scale into a donated buffer (read + write), at the largest size (well beyond the caches).
  ``fresh_output_bandwidth_gbs`` is the old measurement (``x * 2`` into a newly allocated
  output): on this VM it is ~5-10x lower because first-touch page faults of freshly mmapped
  buffers dominate. XLA CPU allocates its temporaries afresh every execution, so a step whose
  ``achieved`` rate sits between the two roofline bounds is paying for page faults.
- ``roofline_gflops`` = min(peak, intensity × sustained bandwidth); ``fraction_of_roofline``
  ≤ 1 now. ``roofline_gflops_fresh_buffers`` uses the fresh-output bandwidth instead.
- ``op_time_fraction`` (``--profile``, default on): share of thunk time by kind, from one
  profiled step: ``dot_conv`` (matmuls and convolutions: the only work that can approach the
  matmul peak), ``transpose_copy``, ``pad_slice_concat`` (shifted views: the 3x3 depthwise
  convs, pixel (un)shuffle), ``reduce`` and ``elementwise``. When dot_conv is a minority, the
  step is bound by memory traffic of the non-matmul ops, whatever the matmul peak.
- ``modules`` (``--breakdown``): forward and forward+backward ms of each sub-network alone at the
  bench's shapes (cotangent of ones, gradients w.r.t. parameters and inputs), so the sum
  overestimates the step slightly (the raw-image input gradient is not needed there).
"""

from __future__ import annotations

import argparse
import functools
import glob
import json
import os
import re
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from ed_jax import cli
from ed_jax.errors import InputError

#: The bench's learning-rate schedule (``schedules.polynomial_lr`` arguments).
_LR_SCHEDULE = dict(init_lr=1e-3, end_lr=1e-4, total_steps=1000)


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


def memory_bandwidth(sizes_mib=(16, 64, 256), repeats: int = 10) -> dict:
    """Sustained and fresh-allocation memory bandwidth (GB/s, medians) over f32 buffers.

    - ``read``: ``jnp.sum`` over a resident array (bytes read / time);
    - ``read_write_donated``: ``x * c`` into the donated input buffer (2 × bytes / time): no
      new allocation, so no page faults;
    - ``read_write_fresh``: ``x * 2`` into a new output (the previous, misleading measurement:
      each call mmaps a fresh buffer whose first touch page-faults, ~5-10x slower on this VM).

    Returns {"sizes_mib": [...], each kind: [GB/s per size], "sustained_gbs": best of read and
    read_write_donated at the largest size, "fresh_gbs": read_write_fresh at the largest size}.
    """

    def med(fn, arg):
        jax.block_until_ready(fn(arg))
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn(arg))
            times.append(time.perf_counter() - t)
        return statistics.median(times)

    reduce_fn = jax.jit(jnp.sum)
    fresh_fn = jax.jit(lambda a: a * 2.0)
    donated_fn = jax.jit(lambda a: a * 0.5, donate_argnums=0)
    out = {"sizes_mib": list(sizes_mib), "read": [], "read_write_donated": []}
    out["read_write_fresh"] = []
    for mib in sizes_mib:
        n = mib * (1 << 20) // 4
        x = jnp.ones((n,), jnp.float32)
        out["read"].append(round(4 * n / med(reduce_fn, x) / 1e9, 2))
        out["read_write_fresh"].append(round(8 * n / med(fresh_fn, x) / 1e9, 2))
        y = donated_fn(jnp.ones((n,), jnp.float32))
        jax.block_until_ready(y)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            y = donated_fn(y)  # the output reuses the donated input's pages
            jax.block_until_ready(y)
            times.append(time.perf_counter() - t)
        out["read_write_donated"].append(round(8 * n / statistics.median(times) / 1e9, 2))
        del x, y
    out["sustained_gbs"] = max(out["read"][-1], out["read_write_donated"][-1])
    out["fresh_gbs"] = out["read_write_fresh"][-1]
    return out


def memory_bandwidth_gbs() -> float:
    """Sustained GB/s (:func:`memory_bandwidth`'s ``sustained_gbs``)."""
    return memory_bandwidth()["sustained_gbs"]


_OP_KINDS = ("dot_conv", "transpose_copy", "pad_slice_concat", "reduce", "elementwise")


def _op_kind(name: str, instructions: dict, computations: dict) -> str | None:
    """Kind of one executed HLO instruction (see the module docstring), None if not an op."""
    line = instructions.get(name)
    if line is None:
        return None
    called = re.search(r"calls=%([\w.\-]+)", line)
    ops = set(computations.get(called.group(1), ())) if called else set()
    opcode = re.match(r"\S+ ([\w-]+)\(", line)
    ops.add(opcode.group(1) if opcode else "")
    if "__ynn_fusion" in line or ops & {"convolution", "dot", "custom-call"}:
        return "dot_conv"  # YNNPACK fusions hold dots, convolutions and some reductions
    if ops & {"transpose", "copy"}:
        return "transpose_copy"
    if ops & {"reduce", "reduce-window"}:
        return "reduce"
    if ops & {"pad", "slice", "concatenate", "dynamic-slice", "dynamic-update-slice"}:
        return "pad_slice_concat"
    return "elementwise"


def op_time_fraction(compiled, run) -> dict | None:
    """Profile ``run()`` once; share of XLA thunk time per op kind (None if unavailable)."""
    import tempfile

    from experiments.bench.common import xplane_event_durations

    hlo = compiled.as_text()
    instructions = dict(re.findall(r"^\s*(?:ROOT )?%(\S+) = (.*)$", hlo, re.M))
    computations, current = {}, None
    for line in hlo.splitlines():
        head = re.match(r"^(?:ENTRY )?%(\S+) .*\{$", line)
        if head:
            current = computations.setdefault(head.group(1), [])
        elif current is not None:
            op = re.search(r"= \S+ ([\w-]+)\(", line)
            if op:
                current.append(op.group(1))
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp):
            run()
        traces = glob.glob(os.path.join(tmp, "**", "*.xplane.pb"), recursive=True)
        if not traces:
            return None
        durations = xplane_event_durations(traces[0])
    totals = dict.fromkeys(_OP_KINDS, 0.0)
    for name, ms in durations.items():
        kind = _op_kind(name, instructions, computations)
        if kind is not None:
            totals[kind] += ms
    total = sum(totals.values())
    if not total:
        return None
    return {k: round(v / total, 3) for k, v in totals.items()}


def module_breakdown(config, model, batch) -> dict:
    """Forward and forward+backward ms (median of 5) of each sub-network at the step's shapes."""
    from flax import nnx

    from ed_jax.models.encoders import normalize_embodied_depth, normalize_rgb

    def timed(compiled, args):
        jax.block_until_ready(compiled(*args))
        times = []
        for _ in range(5):
            t = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t)
        return round(statistics.median(times) * 1e3, 1)

    def one(module, *inputs):
        graphdef, params = nnx.split(module)

        def forward(params, *xs):
            return nnx.merge(graphdef, params)(*xs)

        def loss(params, *xs):
            leaves = jax.tree.leaves(forward(params, *xs))
            return sum(jnp.sum(leaf) for leaf in leaves if leaf.dtype == jnp.float32)

        argnums = tuple(range(len(inputs) + 1))
        fwd = jax.jit(forward).lower(params, *inputs).compile()
        grad = jax.jit(jax.grad(loss, argnums=argnums)).lower(params, *inputs).compile()
        row = {"forward_ms": timed(fwd, (params, *inputs))}
        row["forward_backward_ms"] = timed(grad, (params, *inputs))
        return row, fwd(params, *inputs)

    rgb = jnp.asarray(batch["image"], jnp.float32) / 255.0
    out = {}
    out["rgb_encoder"], rgb_features = one(model.rgb_encoder, normalize_rgb(rgb))
    depth_in = normalize_embodied_depth(batch["embodied_depth"], config.max_depth)
    out["depth_encoder"], depth_features = one(model.depth_encoder, depth_in)
    out["fusion"], (fused, _) = one(model.fusion, rgb_features[-1], depth_features[-1])
    mu, sigma, _ = model.encode_text(batch["text_feature"])
    out["sampler"], (eps, _) = one(model.sampler, fused, mu, sigma)  # mean, log scale
    z = mu[:, None, None, :] + eps * sigma[:, None, None, :]
    skips = [
        jnp.concatenate([rgb_features[level], depth_features[level]], -1)
        for level in range(len(rgb_features) - 2, -1, -1)
    ]
    prior = batch["embodied_depth"] if config.has_embodied_prior else None
    out["decoder_image_branch"], _ = one(
        model.decoder, z, skips if config.decoder_skips else None, prior
    )
    out["decoder_text_branch"], _ = one(model.decoder, z)
    return out


def _cost(compiled, name: str) -> float | None:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, list):
        analysis = analysis[0] if analysis else {}
    value = (analysis or {}).get(name)
    return float(value) if value is not None else None


def bench(
    config_name: str,
    batch_size: int,
    repeats: int,
    compiler_options: dict | None,
    *,
    rounds: int = 1,
    profile: bool = True,
    breakdown: bool = False,
    peer=None,
):
    from ed_jax.models import model_config
    from ed_jax.train import schedules, steps, train_state
    from ed_jax.train.losses import LossConfig
    from ed_jax.train.model_init import init_model

    config = model_config(config_name)
    h, w = config.image_size
    model = init_model(config, 0)
    optimizer = train_state.make_optimizer(train_state.OptimizerConfig())
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(0))
    lr = functools.partial(schedules.polynomial_lr, **_LR_SCHEDULE)
    fns = steps.make_train_steps(graphdef, optimizer, loss_config=LossConfig(), learning_rate=lr)
    peer_params = None
    if peer is not None:
        peer.TorchDepthModel(config)  # InputError now, not after the JAX timing, if unported
        # Host copy, taken before the donating steps consume the state's buffers.
        peer_params = peer.flat_jax_params(state.params)
    rng = np.random.default_rng(0)
    batch = {
        "image": rng.integers(0, 255, (batch_size, h, w, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 60, (batch_size, h, w)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 60, (batch_size, h, w)).astype(np.float32),
        "text_feature": rng.normal(size=(batch_size, config.text_feature_dim)).astype(np.float32),
    }
    host_batch = batch
    batch = jax.device_put(batch)
    out = {}
    kinds = ["text", "image"] if config.uses_text else ["image"]
    compiled_steps = {}
    for kind in kinds:
        fn = getattr(fns, kind)
        t = time.perf_counter()
        lowered = fn.lower(state, batch)
        compiled = lowered.compile(compiler_options=compiler_options)
        compile_s = time.perf_counter() - t
        compiled_steps[kind] = compiled
        out[kind] = {
            "compile_s": round(compile_s, 2),
            "flops_per_step": _cost(compiled, "flops"),
            "bytes_accessed_per_step": _cost(compiled, "bytes accessed"),
        }

    def run_jax(kind: str) -> None:
        nonlocal state
        # Donation consumes the state: keep feeding the returned one.
        state, m = compiled_steps[kind](state, batch)
        jax.block_until_ready(m)

    runners = {"jax": run_jax}
    if peer is not None:
        peer_info, runners["peer"] = peer.step_runner(
            config,
            peer_params,
            host_batch,
            optimizer_config=train_state.OptimizerConfig(),
            loss_config=LossConfig(),
            learning_rate=_python_lr,
            threads=os.cpu_count() or 1,
        )
        out["peer"] = {**peer_info, "steps": {}}
    for kind in kinds:
        times = interleaved_step_times(runners, kind, rounds=rounds, repeats=repeats)
        median = statistics.median(times["jax"])
        flops, bytes_accessed = out[kind]["flops_per_step"], out[kind]["bytes_accessed_per_step"]
        out[kind].update(
            {
                "step_ms_median": round(median * 1e3, 1),
                "images_per_s": round(batch_size / median, 2),
                "achieved_gflops": round(flops / median / 1e9, 2) if flops else None,
                # FLOPs per byte of memory traffic (XLA's estimate): below peak / bandwidth the
                # step is memory-bound, whatever the matmul peak.
                "arithmetic_intensity": round(flops / bytes_accessed, 2)
                if flops and bytes_accessed
                else None,
            }
        )
        if peer is not None:
            peer_median = statistics.median(times["peer"])
            out["peer"]["steps"][kind] = {
                "step_ms_median": round(peer_median * 1e3, 1),
                "images_per_s": round(batch_size / peer_median, 2),
            }
            out[kind]["ratio_torch_over_jax_per_round"] = [
                round(statistics.median(p) / statistics.median(j), 3)
                for p, j in zip(
                    _chunks(times["peer"], repeats), _chunks(times["jax"], repeats), strict=True
                )
            ]
        if profile:
            out[kind]["op_time_fraction"] = op_time_fraction(
                compiled_steps[kind], functools.partial(run_jax, kind)
            )
    if breakdown and config.uses_text and config.use_esd and config.use_eff:
        # A fresh model: the steps donated the arrays the first one shared with the state.
        out["modules"] = module_breakdown(config, init_model(config, 0), batch)
    return out


def interleaved_step_times(
    runners: dict, kind: str, *, rounds: int, repeats: int, warmup: int = 2
) -> dict[str, list[float]]:
    """Wall seconds of ``repeats`` timed steps of ``kind`` per runner, in ``rounds`` rounds that
    take the runners in turn (each round starts with ``warmup`` untimed steps).

    On a shared VM the machine's speed drifts by tens of percent within a minute; taking the
    JAX steps and the peer's in alternating rounds exposes both to the same drift, so their
    ratio (per round, and of the medians) stays fair where the absolute times do not.

    Args:
        runners: {name: run(kind)}, each taking one step and returning when it has finished.

    Returns:
        {name: [seconds] × (rounds · repeats)}, round by round.
    """
    times = {name: [] for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            for _ in range(warmup):
                run(kind)
            for _ in range(repeats):
                start = time.perf_counter()
                run(kind)
                times[name].append(time.perf_counter() - start)
    return times


def _chunks(values: list, size: int) -> list[list]:
    return [values[i : i + size] for i in range(0, len(values), size)]


def _python_lr(step: int) -> float:
    """``schedules.polynomial_lr`` with ``_LR_SCHEDULE`` in plain Python (no JAX dispatch in
    the peer's timed step)."""
    frac = min(max(step / _LR_SCHEDULE["total_steps"], 0.0), 1.0)
    init, end = _LR_SCHEDULE["init_lr"], _LR_SCHEDULE["end_lr"]
    return (init - end) * (1.0 - frac) ** 0.9 + end


def load_peer(name: str | None):
    """The peer module for ``--peer`` (None for no peer); InputError when torch is missing."""
    if name is None:
        return None
    if name != "torch":
        raise InputError(f"--peer must be 'torch', got {name!r}")
    try:
        from experiments.bench import torch_peer
    except ModuleNotFoundError as error:
        if error.name != "torch":
            raise
        raise InputError(
            "--peer torch needs PyTorch: install the `parity` extra "
            "(pip install torch==2.13.0, or pip install -e '.[parity]')"
        ) from None
    return torch_peer


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="small", help="model preset")
    parser.add_argument("--batch-size", type=cli.positive_int, default=8)
    parser.add_argument(
        "--repeats", type=cli.positive_int, default=5, help="timed steps per round and kind"
    )
    parser.add_argument(
        "--rounds",
        type=cli.positive_int,
        default=5,
        help="timing rounds; with --peer, the JAX and peer steps take them in turn",
    )
    parser.add_argument(
        "--fast-compile", action="store_true", help="XLA CPU backend optimisation level 0"
    )
    parser.add_argument(
        "--no-profile", action="store_true", help="skip the profiled op-kind time shares"
    )
    parser.add_argument(
        "--breakdown", action="store_true", help="also time each sub-network (slow to compile)"
    )
    parser.add_argument(
        "--peer",
        default=None,
        help="also time the PyTorch eager peer of both steps ('torch'; needs torch==2.13.0)",
    )
    args = parser.parse_args(argv)
    peer = load_peer(args.peer)  # before any timing: a missing torch fails at once
    from ed_jax.train.model_init import FAST_COMPILE_OPTIONS

    options = FAST_COMPILE_OPTIONS if args.fast_compile else None
    peak = matmul_peak_gflops()
    bw = memory_bandwidth()
    bandwidth, fresh = bw["sustained_gbs"], bw["fresh_gbs"]
    result = {
        "config": args.config,
        "batch_size": args.batch_size,
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        # glibc.malloc.hugetlb=1 (set by the Makefile) backs XLA's fresh temporaries with huge
        # pages: 1.25-1.45x faster steps here, since first-touch page faults bound the step.
        "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""),
        "backend": jax.default_backend(),
        "devices": jax.device_count(),
        "fast_compile": bool(args.fast_compile),
        "matmul_peak_gflops": round(peak, 2),
        "memory_bandwidth_gbs": round(bandwidth, 2),
        "fresh_output_bandwidth_gbs": round(fresh, 2),
        "memory_bandwidth_detail": bw,
        "ridge_point_flops_per_byte": round(peak / bandwidth, 2),
        "steps": bench(
            args.config,
            args.batch_size,
            args.repeats,
            options,
            rounds=args.rounds,
            profile=not args.no_profile,
            breakdown=args.breakdown,
            peer=peer,
        ),
    }
    peer_result = result["steps"].pop("peer", None)
    if peer_result is not None:
        result["peer"] = {"name": args.peer, **peer_result}
        result["step_ms_ratio_torch_over_jax"] = {
            kind: round(row["step_ms_median"] / result["steps"][kind]["step_ms_median"], 3)
            for kind, row in peer_result["steps"].items()
        }
    for step in result["steps"].values():
        if step.get("achieved_gflops") is not None:
            step["fraction_of_peak"] = round(step["achieved_gflops"] / peak, 4)
        if step.get("arithmetic_intensity") is not None:
            roofline = min(peak, step["arithmetic_intensity"] * bandwidth)
            step["roofline_gflops"] = round(roofline, 2)
            step["fraction_of_roofline"] = round(step["achieved_gflops"] / roofline, 4)
            fresh_roof = min(peak, step["arithmetic_intensity"] * fresh)
            step["roofline_gflops_fresh_buffers"] = round(fresh_roof, 2)
            step["bound"] = "memory" if roofline < peak else "compute"
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    cli.run(main)
