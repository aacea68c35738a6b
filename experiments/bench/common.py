"""Shared timing helpers for the benchmark scripts (they print JSON, never assert)."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import jax


def median_ms(fn: Callable[[], object], *, runs: int = 20, warmup: int = 3) -> float:
    """Median wall time of `fn()` in milliseconds, blocking on JAX results."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def machine() -> dict:
    """What the numbers were measured on."""
    return {
        "cores": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "jax_version": jax.__version__,
    }
