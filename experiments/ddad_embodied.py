"""Embodied depth on DDAD against the projected LiDAR, per frame and pooled.

    python -m experiments.ddad_embodied --ddad-root DIR --segmenter onnx:MODEL.onnx \
        [--split val] [--cameras CAMERA_01 ...] [--scenes 000150 ...] [--masks DIR] \
        [--plane extrinsics|lidar] [--out results.json]

For every camera frame: the road plane from the extrinsics (DDAD's vehicle frame has the
road at z = 0) or, with ``--plane lidar``, a RANSAC plane fitted to the ground-truth
LiDAR points on road pixels (``ed_jax.embodied.lidar_plane``; an oracle diagnostic, not a
camera-only method); labels from the segmenter (ESPNetv2 at 1024×640 for an ONNX spec);
the five stages at full resolution; and, for each stage, over pixels where both the stage
and the ground truth are valid (0 < gt ≤ 200 m): ``pixels``, ``within_5`` and
``within_10`` (fraction with |d − gt| / gt below 5 % / 10 %), ``abs_rel`` and ``rmse``.
``pooled`` weights every pixel equally (``ed_jax.embodied.accuracy``, the code of the
KITTI tables). The JSON has the shape of ``experiments.embodied_eval``'s output.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
from collections.abc import Sequence

import numpy as np

from data_pipelines.ddad.embodied import (
    DDAD_MAX_DEPTH,
    frame_embodied_stages,
    make_ddad_segmenter,
)
from data_pipelines.ddad.frames import DdadFrame, iter_ddad_frames
from ed_jax.embodied import STAGES, lidar_plane, make_segmenter
from ed_jax.embodied.accuracy import ErrorSums, error_sums

ROAD_LABEL = 7
PLANES = ("extrinsics", "lidar")


def lidar_road_plane(frame: DdadFrame, gt: np.ndarray, labels: np.ndarray):
    """RANSAC plane through the ground-truth points on road pixels, or None if too few."""
    plane = lidar_plane(frame.K, gt, labels == ROAD_LABEL, max_depth=DDAD_MAX_DEPTH)
    return None if plane is None else (np.asarray(plane[0], np.float32), float(plane[1]))


def evaluate_frames(frames: Sequence[DdadFrame], segmenter, *, plane: str = "extrinsics") -> dict:
    """Per-frame and pooled stage statistics (the JSON written by :func:`main`)."""
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {PLANES}, got {plane!r}")
    results, pooled = [], {stage: ErrorSums() for stage in STAGES}
    for frame in frames:
        gt = frame.ground_truth()
        labels = segmenter.segment(frame.load_image(), image_path=str(frame.image_path))
        plane_source = "extrinsics"
        if plane == "lidar":
            fitted = lidar_road_plane(frame, gt, labels)
            if fitted is not None:  # otherwise keep the extrinsics plane, and say so
                plane_source = "lidar"
                frame = dataclasses.replace(frame, plane_normal=fitted[0], plane_offset=fitted[1])
        stages = frame_embodied_stages(frame, labels)
        per_stage = {}
        for stage in STAGES:
            sums = error_sums(stages.stage(stage), gt, max_depth=DDAD_MAX_DEPTH)
            per_stage[stage] = sums.summary()
            pooled[stage] = pooled[stage] + sums
        results.append(
            {
                "id": frame.key,
                "plane": {
                    "normal": [float(v) for v in frame.plane_normal],
                    "height": float(frame.plane_offset),
                    "source": plane_source,
                },
                "road_label_fraction": float(np.mean(labels == ROAD_LABEL)),
                "stages": per_stage,
            }
        )
    summary = {stage: sums.summary() for stage, sums in pooled.items()}
    return {"plane": plane, "frames": results, "pooled": summary}


def markdown_table(result: dict) -> str:
    """The pooled numbers in the layout of the paper's embodied-depth tables."""
    lines = [
        "| stage | pixels | within 5 % | within 10 % | AbsRel | RMSE (m) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for stage, s in result["pooled"].items():
        if s["pixels"]:
            lines.append(
                f"| {stage} | {s['pixels']} | {s['within_5']:.3f} | {s['within_10']:.3f} "
                f"| {s['abs_rel']:.3f} | {s['rmse']:.2f} |"
            )
    return "\n".join(lines)


def _segmenter(spec: str, root: pathlib.Path):
    if spec.startswith("onnx:"):
        return make_ddad_segmenter(spec[len("onnx:") :])
    return make_segmenter(spec, image_root=root)


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ddad-root", required=True, type=pathlib.Path)
    parser.add_argument("--segmenter", required=True, help="onnx:PATH or files:DIR")
    parser.add_argument("--split", default="val")
    parser.add_argument("--cameras", nargs="+", default=["CAMERA_01"])
    parser.add_argument("--scenes", nargs="+", default=None)
    parser.add_argument("--masks", type=pathlib.Path, default=None)
    parser.add_argument("--plane", choices=PLANES, default="extrinsics")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)

    frames = list(
        iter_ddad_frames(
            args.ddad_root, args.split, args.cameras, masks_dir=args.masks, scenes=args.scenes
        )
    )
    if not frames:
        raise ValueError(f"no frames for cameras {args.cameras} in {args.ddad_root}")
    root = frames[0].scene.directory.parent
    result = evaluate_frames(frames, _segmenter(args.segmenter, root), plane=args.plane)
    result["camera_heights"] = {f.key: f.camera_to_vehicle[2, 3] for f in frames}
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2))
    for frame in result["frames"]:
        road = frame["stages"]["road"]
        print(
            f"{frame['id']}: height {frame['plane']['height']:.3f} m, road within_5 "
            f"{road['within_5']:.3f} within_10 {road['within_10']:.3f} ({road['pixels']} px)"
        )
    print(markdown_table(result))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
