"""Benchmark: the five embodied depth stages on 375x1242 KITTI frames, fast fill vs Telea.

    python -m experiments.bench.embodied_depth [--runs 30]

Uses the real KITTI sample frames and their ESPNetv2 label maps from ../shared when present
(else a synthetic road scene of the same size). Prints JSON: median ms of each stage and of
the whole pipeline for one frame and for a batch of 8, with each fill, the speed-up of the
fast fill, the scene-stage accuracy of both fills on the frames, and the machine (cores,
load average: the machine may be shared).

``*_new_plane_every_frame_*`` time what a camera that moves pays per frame: the plane
estimated from the frame's labels (``ed_jax.embodied.plane_estimation.estimate_plane``, timed
alone as ``plane_estimation_ms``) and the whole pipeline with that plane, its surface cache
cleared first (a new plane is never in the cache).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import time

import numba
import numpy as np

from data_pipelines.kitti.frames import discover_frames, load_ground_truth, read_rgb
from ed_jax import cli
from ed_jax.embodied import stages as stage_module
from ed_jax.embodied.accuracy import error_sums
from ed_jax.embodied.fill import (
    compose_scene,
    fill_and_compose_scene,
    fill_holes,
    pyramid_estimate,
)
from ed_jax.embodied.ground_extension import extend_frame, split_row
from ed_jax.embodied.label_sets import group_codes
from ed_jax.embodied.plane_choice import nominal_plane
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.embodied.segmenter import LabelFileSegmenter
from ed_jax.embodied.stages import DEFAULT_GROUPS, embodied_depth_stages, surface_depth
from experiments.bench.common import machine, median_ms

SAMPLES = pathlib.Path(__file__).resolve().parents[2].parent / "shared/data/kitti_samples"
HEIGHT, WIDTH = 375, 1242


def sample_frames():
    """[(K, normal, offset, labels, gt)] for the 375x1242 sample frames (may be empty)."""
    if not SAMPLES.is_dir():
        return []
    segmenter = LabelFileSegmenter(SAMPLES, SAMPLES / "labels_espnetv2")
    out = []
    for frame in discover_frames(SAMPLES):
        image = read_rgb(frame.image_path)
        if image.shape[:2] != (HEIGHT, WIDTH):
            continue
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        normal, offset = nominal_plane(frame.calibration.cam2_offset)
        gt = load_ground_truth(frame, (HEIGHT, WIDTH))
        out.append((frame.calibration.K, normal, offset, labels, gt))
    return out


def median_cpu_ms(fn, *, runs: int = 20, warmup: int = 3) -> float:
    """Median CPU time of ``fn()`` in ms (this process, all threads): on a shared machine
    this is what the work costs, while wall time also counts waiting for a core."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.process_time()
        fn()
        times.append((time.process_time() - start) * 1e3)
    return statistics.median(times)


def synthetic_frame():
    """A road with cars, a wall and sky, KITTI-sized, for machines without ../shared."""
    K = np.array([[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]])
    labels = np.full((HEIGHT, WIDTH), 23, np.uint8)
    labels[180:] = 7
    labels[180:, :200] = 8
    labels[90:200, 100:700] = 11
    rng = np.random.default_rng(0)
    for _ in range(8):
        top, left = rng.integers(150, 260), rng.integers(0, WIDTH - 200)
        labels[top : top + 60, left : left + 150] = 26
    return K, np.array([0.0, 1.0, 0.0]), 1.65, labels, None


@numba.njit(cache=True, nogil=True)
def _split_only(labels, table, surface, codes, vertical, extended):
    """The label-split part of the pipeline's fused sweep (codes + ground), alone."""
    for r in range(labels.shape[0]):
        split_row(r, labels, table, surface, codes, vertical, extended)


def stage_times(K, normal, offset, labels, runs):
    """Median ms of each stage of one frame, with the same kernels the pipeline calls."""
    K, normal, offset = stage_module._batch_camera(K, normal, offset, 1)
    table = group_codes(DEFAULT_GROUPS)
    surface = surface_depth(K, normal, offset, HEIGHT, WIDTH)[0]
    codes = np.empty(labels.shape, np.uint8)
    vertical = np.empty(labels.shape, bool)
    extended = np.empty_like(surface)

    def split():
        _split_only(labels, table, surface, codes, vertical, extended)

    def extend():
        extend_frame(labels, table, surface, labels, codes, vertical, extended)

    extend()
    holes = extended <= 0
    scene = np.empty_like(surface)

    def uncached_surface():
        stage_module._SURFACE_CACHE.clear()
        return surface_depth(K, normal, offset, HEIGHT, WIDTH)

    times = {
        "surface_uncached": median_ms(uncached_surface, runs=max(5, runs // 3)),
        "surface_cached": median_ms(
            lambda: surface_depth(K, normal, offset, HEIGHT, WIDTH), runs=runs
        ),
        "split_by_labels": median_ms(split, runs=runs),
    }
    times["extended_ground"] = median_ms(extend, runs=runs) - times["split_by_labels"]
    far = np.float32(80)
    for method in ("fast", "telea"):
        times[f"fill_{method}"] = median_ms(
            lambda m=method: fill_holes(extended, holes, method=m), runs=runs
        )
    # The scene stage as the pipeline runs it: Telea then the sky and cap; the fast fill's
    # last level fused with them (no holes mask).
    filled = fill_holes(extended, holes, method="telea")
    times["scene_telea"] = times["fill_telea"] + median_ms(
        lambda: compose_scene(filled, codes, far, far, scene), runs=runs
    )
    times["scene_fast"] = median_ms(
        lambda: fill_and_compose_scene(
            pyramid_estimate(extended, None), extended, codes, far, far, scene
        ),
        runs=runs,
    )
    return times


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=cli.positive_int, default=30)
    args = parser.parse_args(argv)
    frames = sample_frames()
    source = "kitti_samples (ESPNetv2 labels, nominal plane)" if frames else "synthetic"
    if not frames:
        frames = [synthetic_frame()]
    K, normal, offset, labels, _ = frames[0]
    batch = [frames[i % len(frames)] for i in range(8)]
    batch_args = [np.stack([f[i] for f in batch]) for i in range(4)]

    result = {
        "source": source,
        "image_size": [HEIGHT, WIDTH],
        **machine(),
        "load_average": list(os.getloadavg()),
        "runs": args.runs,
    }
    result["stages_one_frame_ms"] = stage_times(K, normal, offset, labels, args.runs)
    for method in ("fast", "telea"):
        runs = args.runs if method == "fast" else max(5, args.runs // 3)
        result[f"pipeline_one_frame_{method}_ms"] = median_ms(
            lambda m=method: embodied_depth_stages(K, normal, offset, labels, fill=m), runs=runs
        )
        result[f"pipeline_batch8_{method}_ms"] = median_ms(
            lambda m=method: embodied_depth_stages(*batch_args, fill=m), runs=max(3, runs // 4)
        )
    for method in ("fast", "telea"):
        result[f"pipeline_one_frame_{method}_cpu_ms"] = median_cpu_ms(
            lambda m=method: embodied_depth_stages(K, normal, offset, labels, fill=m),
            runs=args.runs if method == "fast" else max(5, args.runs // 3),
        )
    result["plane_estimation_ms"] = median_ms(
        lambda: estimate_plane(labels, K, normal, offset), runs=args.runs
    )

    def new_plane_every_frame(method):
        """Estimate the frame's plane, then the whole pipeline with it (nothing cached)."""
        estimate = estimate_plane(labels, K, normal, offset)
        stage_module._SURFACE_CACHE.clear()
        return embodied_depth_stages(K, estimate.normal, estimate.offset, labels, fill=method)

    for method in ("fast", "telea"):
        result[f"pipeline_one_frame_{method}_new_plane_every_frame_ms"] = median_ms(
            lambda m=method: new_plane_every_frame(m),
            runs=args.runs if method == "fast" else max(5, args.runs // 3),
        )
        result[f"pipeline_one_frame_{method}_new_plane_every_frame_cpu_ms"] = median_cpu_ms(
            lambda m=method: new_plane_every_frame(m),
            runs=args.runs if method == "fast" else max(5, args.runs // 3),
        )
    result["speedup_fast_vs_telea_new_plane_every_frame"] = (
        result["pipeline_one_frame_telea_new_plane_every_frame_ms"]
        / result["pipeline_one_frame_fast_new_plane_every_frame_ms"]
    )
    result["speedup_fast_vs_telea_one_frame"] = (
        result["pipeline_one_frame_telea_ms"] / result["pipeline_one_frame_fast_ms"]
    )
    result["speedup_fast_vs_telea_batch8"] = (
        result["pipeline_batch8_telea_ms"] / result["pipeline_batch8_fast_ms"]
    )
    if frames[0][4] is not None:
        # Scene accuracy of both fills, pooled over the frames; "filled" = only the pixels the
        # fill produced (not ground, not an upright object with a contact, not sky).
        accuracy = {}
        for method in ("fast", "telea"):
            scene_sums = filled_sums = None
            for K_, n_, h_, lab, gt in frames:
                stages = embodied_depth_stages(K_, n_, h_, lab, fill=method)
                filled_only = np.where(
                    (stages.extended_ground > 0) | stages.label_masks["sky"], 0, stages.scene
                )
                s, f = error_sums(stages.scene, gt), error_sums(filled_only, gt)
                scene_sums = s if scene_sums is None else scene_sums + s
                filled_sums = f if filled_sums is None else filled_sums + f
            accuracy[method] = {
                "scene": scene_sums.summary(),
                "filled_pixels": filled_sums.summary(),
            }
        result["scene_accuracy"] = accuracy
        result["scene_within_10_fast_minus_telea"] = (
            accuracy["fast"]["scene"]["within_10"] - accuracy["telea"]["scene"]["within_10"]
        )
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    cli.run(main)
