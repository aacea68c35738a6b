"""Embodied depth on DDAD against the projected LiDAR, per frame and pooled.

    python -m experiments.ddad_embodied --ddad-root DIR --segmenter onnx:MODEL.onnx \
        [--split val] [--cameras CAMERA_01 ...] [--scenes 000150 ...] [--masks DIR] \
        [--plane extrinsics|lidar] [--out results.json] [--figures DIR]

(``python -m experiments.embodied_eval --dataset ddad ...`` runs the same evaluation with
the benchmark's four cameras by default.)

For every camera frame: the road plane from the extrinsics (DDAD's vehicle frame has the
road at z = 0) or, with ``--plane lidar``, a RANSAC plane fitted to the ground-truth
LiDAR points on road pixels (an oracle diagnostic, not a camera-only method); labels from
the segmenter (ESPNetv2 at 1024×640 for an ONNX spec); the five stages at full
resolution; and, for each stage, over pixels where both the stage and the ground truth are
valid (0 < gt ≤ 200 m): ``pixels``, ``within_5`` and ``within_10`` (fraction with
|d − gt| / gt below 5 % / 10 %), ``abs_rel`` and ``rmse``. ``pooled`` weights every pixel
equally and ``pooled_by_group`` pools per camera. The evaluation is
``data_pipelines.ddad.embodied_eval.evaluate_frames``, scored by
``ed_jax.embodied.evaluation.evaluate_prepared`` (the code of the KITTI tables), so the
JSON has the shape of ``experiments.embodied_eval``'s output.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence

from data_pipelines.ddad.embodied_eval import (
    DDAD_PLANES,
    build_segmenter,
    evaluate_frames,
    load_frames,
)
from ed_jax import cli
from ed_jax.embodied.evaluation import markdown_tables


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The flags; the segmenter spec and the paths are checked where they are read."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ddad-root", required=True, type=pathlib.Path)
    parser.add_argument(
        "--segmenter", default="espnetv2", help="espnetv2 (bundled, default), onnx:PATH, files:DIR"
    )
    parser.add_argument("--split", default="val")
    parser.add_argument("--cameras", nargs="+", default=["CAMERA_01"])
    parser.add_argument("--scenes", nargs="+", default=None)
    parser.add_argument("--masks", type=pathlib.Path, default=None)
    parser.add_argument("--plane", choices=DDAD_PLANES, default="extrinsics")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    parser.add_argument("--figures", type=pathlib.Path, default=None)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> dict:
    args = parse_args(argv)
    frames = load_frames(
        args.ddad_root, args.split, args.cameras, masks=args.masks, scenes=args.scenes
    )
    segmenter = build_segmenter(args.segmenter, frames)
    result = evaluate_frames(frames, segmenter, plane=args.plane, figures=args.figures)
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2))
    for frame in result["frames"]:
        road = frame["stages"]["road"]
        print(
            f"{frame['id']}: height {frame['plane']['height']:.3f} m, road within_5 "
            f"{road['within_5']:.3f} within_10 {road['within_10']:.3f} ({road['pixels']} px)"
        )
    print(markdown_tables(result["pooled"], result["pooled_by_group"], group_title="camera"))
    return result


if __name__ == "__main__":
    cli.run(main)
