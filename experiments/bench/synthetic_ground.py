"""How far the synthetic ground departs from the camera's plane, and what a frame costs.

    python -m experiments.bench.synthetic_ground [--examples 64] [--timed 32] [--flat]

Prints one JSON object: for `examples` examples of `test` at 96×320, the embodied depth
computed from the TRUE camera plane (`plane_normal`, `plane_offset`, the render's labels and
instances) scored against the rendered depth (< 80 m): road abs_rel, the fraction of road
pixels within 5 % and 10 %, and the mean per-image abs_rel over every non-sky pixel; and the
time per example of sampling + rendering a scene on `timed` examples (single process, after a
warm-up; wall and CPU seconds, the best of 3 runs). `--flat` turns the ground's relief off
(kerbs, camber, vertical curves, rising terrain), for comparison.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ed_jax import cli

LABEL_ROAD = 7


def prior_errors(count: int, config) -> dict:
    from data_pipelines.synthetic.examples import generate_arrays
    from ed_jax.model_inputs import embodied_depth_and_text

    arrays = generate_arrays(count, split="test", config=config)
    road_rel, scene_rel = [], []
    for i in range(count):
        prior = embodied_depth_and_text(
            arrays["K"][i],
            arrays["plane_normal"][i],
            arrays["plane_offset"][i],
            arrays["labels"][i],
            instances=arrays["instances"][i],
            text=False,
        )["embodied_depth"]
        truth = arrays["depth"][i]
        valid = (truth > 1e-3) & (truth < 80.0)
        road = valid & (arrays["labels"][i] == LABEL_ROAD)
        road_rel.append(np.abs(prior[road] - truth[road]) / truth[road])
        scene_rel.append(np.mean(np.abs(prior[valid] - truth[valid]) / truth[valid]))
    road_rel = np.concatenate(road_rel)
    return {
        "road_abs_rel": round(float(road_rel.mean()), 5),
        "road_within_5pct": round(float((road_rel < 0.05).mean()), 4),
        "road_within_10pct": round(float((road_rel < 0.10).mean()), 4),
        "scene_abs_rel": round(float(np.mean(scene_rel)), 5),
    }


def render_seconds(count: int, config) -> dict:
    from data_pipelines.synthetic.render import render_scene
    from data_pipelines.synthetic.scene import sample_scene, split_config, split_seed

    split = split_config("test", config)

    def run(start, n):
        for index in range(start, start + n):
            rng = np.random.default_rng(split_seed("test", 0, index))
            render_scene(sample_scene(rng, split), rng)

    run(10_000, 2)  # warm-up: numba cache, lru caches
    wall, cpu = [], []
    for _ in range(3):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        run(0, count)
        wall.append((time.perf_counter() - start_wall) / count)
        cpu.append((time.process_time() - start_cpu) / count)
    return {"wall_ms": round(1e3 * min(wall), 2), "cpu_ms": round(1e3 * min(cpu), 2)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=64)
    parser.add_argument("--timed", type=int, default=32)
    parser.add_argument("--flat", action="store_true", help="no kerbs, camber, curves, terrain")
    args = parser.parse_args(argv)
    from data_pipelines.synthetic.scene import SceneConfig

    relief = ("kerb", "camber", "grade_change", "terrain_rise")
    config = SceneConfig(**{f"{name}_probability": 0.0 for name in relief} if args.flat else {})
    out = {"split": "test", "image_size": [96, 320], "examples": args.examples, "flat": args.flat}
    out["true_plane_prior"] = prior_errors(args.examples, config)
    out["sample_and_render_per_example"] = render_seconds(args.timed, config)
    print(json.dumps(out))


if __name__ == "__main__":
    cli.run(main)
