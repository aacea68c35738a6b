"""The estimated ground plane on the synthetic roads, against the nominal and the true one.

    python -m experiments.plane_estimation_synthetic [--splits test test_shifted] \\
        [--examples 64] [--image-size 96 320] [--seed 0] [--out table.json]

The synthetic examples of the nominal-camera benchmark (``data.prior_camera = nominal``,
``data.label_noise = espnetv2``: what the small preset trains and is scored on) know their
true plane; their embodied prior reads the ESPNetv2-like ``prior_labels`` and assumes the
nominal camera (1.65 m, level). Per example, ``ed_jax.embodied.plane_estimation.estimate_plane``
corrects the nominal plane from the same ``prior_labels`` (no depth, no true plane), alone
(``estimated_labels``) and with the image's line segments (``estimated_image``), and the
embodied depth (scene stage, the network's input) is computed from the same labels with each
plane: nominal, the two estimates and the true one. Printed per split (one JSON object):

* ``road``: within 5 % / 10 % of the embodied depth on the renderer's road pixels against the
  true depth (0 < gt <= 80 m), pooled over pixels, for each plane;
* ``pitch_error_deg`` / ``roll_error_deg``: |estimate − truth| in degrees, median and 90th
  percentile, over every example (a fallback counts with the nominal plane's error) and over
  the examples that did not fall back; the nominal plane's error beside them;
* ``fallback_rate`` and the count of each fallback reason.

The examples are rendered once and cached (``ED_JAX_CACHE``, as for training).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import pathlib

import numpy as np

from data_pipelines.synthetic.source import synthetic_split
from ed_jax import cli
from ed_jax.embodied.accuracy import ErrorSums, error_sums
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.model_inputs import embodied_depth_and_text

ROAD = 7  # Cityscapes label id
MAX_DEPTH = 80.0
#: Planes of the table: ``estimated_labels`` from the labels alone, ``estimated_image`` from
#: the image's line segments and the labels (``estimate_plane(..., image=...)``).
ESTIMATES = ("estimated_labels", "estimated_image")
PLANES = ("nominal", *ESTIMATES, "true")


def pitch_roll_deg(normal) -> tuple[float, float]:
    """(pitch, roll) degrees of a ground normal (``geometry.plane_to_height_pitch_roll``)."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    return math.degrees(math.asin(float(np.clip(n[2], -1, 1)))), math.degrees(
        math.atan2(-float(n[0]), float(n[1]))
    )


def spread(values) -> dict:
    """{"median", "p90", "n"} of absolute values (None when empty)."""
    values = np.abs(np.asarray(values, np.float64))
    if values.size == 0:
        return {"median": None, "p90": None, "n": 0}
    return {
        "median": round(float(np.median(values)), 3),
        "p90": round(float(np.percentile(values, 90)), 3),
        "n": int(values.size),
    }


def road_sums(K, normal, offset, labels, road, depth) -> ErrorSums:
    """Error sums of the embodied scene depth of one plane on the true road pixels."""
    inputs = embodied_depth_and_text(K, normal, offset, labels, max_depth=MAX_DEPTH, text=False)
    embodied = inputs["embodied_depth"]
    return error_sums(np.where(road, embodied, 0.0), depth, max_depth=MAX_DEPTH)


def evaluate_split(arrays: dict, *, max_correction_deg: float) -> dict:
    """The table of one split's arrays (``data_pipelines.synthetic.source.synthetic_split``)."""
    sums = {name: ErrorSums() for name in PLANES}
    errors = collections.defaultdict(list)
    reasons = {name: collections.Counter() for name in ESTIMATES}
    for i in range(len(arrays["K"])):
        K, labels = arrays["K"][i], arrays["prior_labels"][i]
        planes = {
            "nominal": (arrays["prior_plane_normal"][i], float(arrays["prior_plane_offset"][i])),
            "true": (arrays["plane_normal"][i], float(arrays["plane_offset"][i])),
        }
        estimates = {
            name: estimate_plane(
                labels, K, *planes["nominal"], image=image, max_correction_deg=max_correction_deg
            )
            for name, image in zip(ESTIMATES, (None, arrays["image"][i]), strict=True)
        }
        for name, estimate in estimates.items():
            planes[name] = (estimate.normal, estimate.offset)
            reasons[name][estimate.reason or "not a fallback"] += 1
        road = arrays["labels"][i] == ROAD
        for name, (normal, offset) in planes.items():
            sums[name] += road_sums(K, normal, offset, labels, road, arrays["depth"][i])
        true_pitch, true_roll = pitch_roll_deg(planes["true"][0])
        for name in ("nominal", *ESTIMATES):
            pitch, roll = pitch_roll_deg(planes[name][0])
            errors[f"{name}_pitch"].append(pitch - true_pitch)
            errors[f"{name}_roll"].append(roll - true_roll)
            if name in estimates and not estimates[name].fallback:
                errors[f"{name}_not_fallback_pitch"].append(pitch - true_pitch)
                errors[f"{name}_not_fallback_roll"].append(roll - true_roll)
    n = len(arrays["K"])
    return {
        "examples": n,
        "road": {
            name: {
                key: round(value, 4)
                for key, value in sums[name].summary().items()
                if key in ("within_5", "within_10", "abs_rel")
            }
            for name in PLANES
        },
        **{
            f"{angle}_error_deg": {
                "nominal": spread(errors[f"nominal_{angle}"]),
                **{
                    key: spread(errors[f"{key}_{angle}"])
                    for name in ESTIMATES
                    for key in (name, f"{name}_not_fallback")
                },
            }
            for angle in ("pitch", "roll")
        },
        "fallback_rate": {
            name: round(1.0 - len(errors[f"{name}_not_fallback_pitch"]) / n, 3)
            for name in ESTIMATES
        },
        "reasons": {name: dict(reasons[name].most_common()) for name in ESTIMATES},
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--splits", nargs="+", default=["test", "test_shifted"])
    parser.add_argument("--examples", type=cli.positive_int, default=64)
    parser.add_argument(
        "--image-size", type=cli.positive_int, nargs=2, default=[96, 320], metavar=("H", "W")
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-correction-deg",
        type=float,
        default=3.0,
        help="larger corrections of the nominal pitch fall back (estimate_plane's default 3; "
        "test_shifted's cameras are 3-5 degrees off)",
    )
    parser.add_argument("--out", type=pathlib.Path, help="also write the JSON here")
    args = parser.parse_args(argv)
    if not args.max_correction_deg > 0:
        parser.error(f"--max-correction-deg must be > 0, got {args.max_correction_deg}")
    result = {
        "config": {
            "examples": args.examples,
            "image_size": list(args.image_size),
            "seed": args.seed,
            "prior_camera": "nominal",
            "label_noise": "espnetv2",
            "max_depth": MAX_DEPTH,
            "max_correction_deg": args.max_correction_deg,
        }
    }
    for split in args.splits:
        arrays = synthetic_split(
            split, args.examples, image_size=tuple(args.image_size), seed=args.seed
        )
        result[split] = evaluate_split(arrays, max_correction_deg=args.max_correction_deg)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return result


if __name__ == "__main__":
    cli.run(main)
