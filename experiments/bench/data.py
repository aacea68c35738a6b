"""Data speed: synthetic frames/s (96×320 and 375×1242) and input-pipeline batches/s.

    python -m experiments.bench.data [--repeats 5] [--frames 40]

Prints one JSON object. Every number is the median over `repeats` timed runs after one
warm-up run; frames/s counts whole examples (scene sampling + ray casting + shading + LiDAR),
single process, with and without the embodied depth and text fields.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from ed_jax import cli


def _median_rate(run, count: int, repeats: int) -> dict:
    run()  # warm-up (caches, JIT of the embodied-depth kernels)
    wall, cpu = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        run()
        wall.append(time.perf_counter() - start_wall)
        cpu.append(time.process_time() - start_cpu)
    return {
        "per_second": round(count / statistics.median(wall), 2),
        "per_cpu_second": round(count / statistics.median(cpu), 2),
        "median_seconds": round(statistics.median(wall), 4),
    }


def bench_synthetic(image_size, frames: int, repeats: int, derived: bool) -> dict:
    from data_pipelines.synthetic.examples import generate_example
    from data_pipelines.synthetic.scene import SceneConfig

    config = SceneConfig(image_size=image_size)
    counter = iter(range(10**9))

    def run():
        # Fresh indices every run: a different scene each time, like building a dataset.
        for _ in range(frames):
            generate_example(next(counter), config=config, embodied=derived, text=derived)

    return _median_rate(run, frames, repeats)


def bench_pipeline(batches: int, repeats: int, batch_size: int = 8) -> dict:
    from data_pipelines.input_pipeline import make_input_pipeline
    from data_pipelines.synthetic.examples import ArraySource, generate_arrays
    from data_pipelines.synthetic.scene import SceneConfig

    arrays = generate_arrays(64, config=SceneConfig(image_size=(96, 320)), embodied=True)
    seeds = iter(range(10**9))

    def run():
        pipeline = make_input_pipeline(
            ArraySource(arrays),
            batch_size=batch_size,
            seed=next(seeds),
            train=True,
            crop="random",
            crop_size=(96, 288),
        )
        for _ in range(batches):
            next(pipeline)

    result = _median_rate(run, batches, repeats)
    result["batch_size"] = batch_size
    result["setup"] = "in-memory source, random crop 96x288, flip, colour jitter, 2 threads"
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=cli.positive_int, default=5)
    parser.add_argument(
        "--frames", type=cli.positive_int, default=40, help="frames per run at 96x320"
    )
    parser.add_argument(
        "--large-frames", type=cli.positive_int, default=4, help="frames per run, 375x1242"
    )
    parser.add_argument("--batches", type=cli.positive_int, default=40)
    args = parser.parse_args(argv)
    result = {
        "cpu_count": os.cpu_count(),
        "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
        "repeats": args.repeats,
        "synthetic_96x320": bench_synthetic((96, 320), args.frames, args.repeats, False),
        "synthetic_96x320_with_embodied_and_text": bench_synthetic(
            (96, 320), args.frames // 2, args.repeats, True
        ),
        "synthetic_375x1242": bench_synthetic((375, 1242), args.large_frames, args.repeats, False),
        "pipeline_batches": bench_pipeline(args.batches, args.repeats),
        "numpy": np.__version__,
    }
    result["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    cli.run(main)
