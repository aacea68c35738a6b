"""Benchmark: ray–plane depth for a full image, jit (XLA) vs a NumPy per-pixel-ray path.

    python -m experiments.bench.plane_depth [--runs 50]

Prints JSON: image size, cores, median ms of each path per size.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from ed_jax import cli
from ed_jax import geometry as g
from experiments.bench.common import machine, median_ms


def plane_depth_numpy(K, normal, offset, height, width, max_depth=80.0):
    """The textbook recipe in NumPy: a ray K⁻¹[u, v, 1] per pixel, z = h / (n·r)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    pixels = np.stack([u, v, np.ones_like(u)], -1)  # [H, W, 3]
    rays = pixels @ np.linalg.inv(K).astype(np.float32).T
    cosine = rays @ normal
    with np.errstate(divide="ignore"):
        z = np.where(cosine > 1e-6, offset / cosine, 0.0)
    valid = (cosine > 1e-6) & (z <= max_depth)
    return np.where(valid, z, 0.0).astype(np.float32), valid


def measure(K, normal, offset, height: int, width: int, runs: int) -> dict:
    """Median ms of the jit, NumPy and batch-of-8 jit paths at one image size."""
    Ks = np.asarray(g.resize_intrinsics(K, (375, 1242), (height, width)))
    jitted = jax.jit(g.plane_depth, static_argnums=(3, 4))
    batched = jax.jit(jax.vmap(g.plane_depth, in_axes=(0, 0, 0, None, None)), static_argnums=(3, 4))
    Kb, nb, hb = np.stack([Ks] * 8), np.stack([normal] * 8), np.full(8, offset)
    # Both paths compute the same map; a benchmark of a wrong answer is worthless.
    np.testing.assert_allclose(
        np.asarray(jitted(Ks, normal, offset, height, width)[0]),
        plane_depth_numpy(Ks, normal, offset, height, width)[0],
        rtol=1e-4,
    )
    jit_ms = median_ms(lambda: jitted(Ks, normal, offset, height, width), runs=runs)
    numpy_ms = median_ms(lambda: plane_depth_numpy(Ks, normal, offset, height, width), runs=runs)
    batch_ms = median_ms(lambda: batched(Kb, nb, hb, height, width), runs=runs)
    return {
        "image_size": [height, width],
        "jit_ms_median": round(jit_ms, 4),
        "numpy_ms_median": round(numpy_ms, 4),
        "jit_batch8_ms_median": round(batch_ms, 4),
        "speedup_vs_numpy": round(numpy_ms / jit_ms, 2),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=cli.positive_int, default=50)
    args = parser.parse_args(argv)
    if args.runs < 20:
        parser.error(f"--runs must be >= 20, got {args.runs}")

    K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]], np.float32)
    normal, offset = (np.asarray(x) for x in g.plane_from_height_pitch_roll(1.65, 0.01, 0.005))
    results = [measure(K, normal, offset, h, w, args.runs) for h, w in ((96, 320), (375, 1242))]
    report = {"benchmark": "plane_depth", **machine(), "runs": args.runs, "results": results}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    cli.run(main)
