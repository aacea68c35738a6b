"""Embodied depth on DDAD against the projected LiDAR, per frame and pooled.

    python -m experiments.ddad_embodied --ddad-root DIR --segmenter onnx:MODEL.onnx \
        [--split val] [--cameras CAMERA_01 ...] [--scenes 000150 ...] [--masks DIR] \
        [--plane extrinsics|lidar] [--out results.json] [--figures DIR]

(``python -m experiments.embodied_eval --dataset ddad ...`` runs the same evaluation with
the benchmark's four cameras by default.)

For every camera frame: the road plane from the extrinsics (DDAD's vehicle frame has the
road at z = 0) or, with ``--plane lidar``, a RANSAC plane fitted to the ground-truth
LiDAR points on road pixels (``ed_jax.embodied.lidar_plane``; an oracle diagnostic, not a
camera-only method); labels from the segmenter (ESPNetv2 at 1024×640 for an ONNX spec);
the five stages at full resolution; and, for each stage, over pixels where both the stage
and the ground truth are valid (0 < gt ≤ 200 m): ``pixels``, ``within_5`` and
``within_10`` (fraction with |d − gt| / gt below 5 % / 10 %), ``abs_rel`` and ``rmse``.
``pooled`` weights every pixel equally and ``pooled_by_group`` pools per camera; the
scoring is ``experiments.embodied_eval.evaluate_prepared``, the code of the KITTI tables,
so the JSON has the shape of ``experiments.embodied_eval``'s output.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from data_pipelines.ddad.embodied import DDAD_MAX_DEPTH, make_ddad_segmenter
from data_pipelines.ddad.frames import DdadFrame, iter_ddad_frames
from ed_jax import cli
from ed_jax.embodied import LabelGroups, label_mask, lidar_plane, make_segmenter
from ed_jax.errors import InputError
from experiments.embodied_eval import (
    DATASET_PLANES,
    PreparedFrame,
    evaluate_prepared,
    markdown_tables,
)

PLANES = DATASET_PLANES["ddad"]  # ("extrinsics", "lidar")


def lidar_road_plane(
    frame: DdadFrame,
    gt: np.ndarray,
    labels: np.ndarray,
    *,
    max_depth: float = DDAD_MAX_DEPTH,
    seed: int = 0,
    groups: LabelGroups | None = None,
):
    """RANSAC plane (normal [3] float32, offset m) through the ground-truth points on road
    pixels, or None if too few."""
    road = label_mask(labels, (groups or LabelGroups()).road)
    plane = lidar_plane(frame.K, gt, road, seed=seed, max_depth=max_depth)
    return None if plane is None else (np.asarray(plane[0], np.float32), float(plane[1]))


def load_frames(
    root, split: str, cameras: Sequence[str], *, masks=None, scenes=None
) -> list[DdadFrame]:
    """The split's camera frames (``iter_ddad_frames``); ValueError when there are none."""
    frames = list(iter_ddad_frames(root, split, cameras, masks_dir=masks, scenes=scenes))
    if not frames:
        raise InputError(
            f"no frames for cameras {list(cameras)} and scenes {scenes} in split {split!r} "
            f"of {root}"
        )
    return frames


def build_segmenter(spec: str, frames: Sequence[DdadFrame]):
    """``onnx:PATH`` (ESPNetv2-style, at DDAD's 1024×640 input) or ``files:DIR`` of label
    maps at each image's path relative to the folder holding the scene folders."""
    if spec.startswith("onnx:"):
        return make_ddad_segmenter(spec[len("onnx:") :])
    return make_segmenter(spec, image_root=frames[0].scene.directory.parent)


def prepare_ddad_frames(
    frames: Iterable[DdadFrame],
    segmenter,
    *,
    plane: str,
    max_depth: float,
    seed: int,
    groups: LabelGroups,
) -> Iterator[PreparedFrame]:
    """Yields each frame's image, labels, ground truth and plane, grouped by camera."""
    for frame in frames:
        gt = frame.ground_truth()
        image = frame.load_image()
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        normal, offset, source = frame.plane_normal, frame.plane_offset, "extrinsics"
        if plane == "lidar":
            fitted = lidar_road_plane(
                frame, gt, labels, max_depth=max_depth, seed=seed, groups=groups
            )
            if fitted is None:  # keep the extrinsics plane, and say so
                source = "extrinsics (lidar fit failed)"
            else:
                (normal, offset), source = fitted, "lidar"
        yield PreparedFrame(
            frame_id=frame.key,
            group=frame.camera,
            image=image,
            labels=labels,
            gt=gt,
            K=frame.K.astype(np.float32),
            normal=np.asarray(normal, np.float32),
            offset=np.float32(offset),
            plane_source=source,
            extra={
                "camera_height": float(frame.camera_to_vehicle[2, 3]),
                "road_label_fraction": float(np.mean(label_mask(labels, groups.road))),
            },
        )


def evaluate_frames(
    frames: Sequence[DdadFrame],
    segmenter,
    *,
    plane: str = "extrinsics",
    max_depth: float = DDAD_MAX_DEPTH,
    fill: str = "fast",
    seed: int = 0,
    figures: pathlib.Path | None = None,
    log=None,
) -> dict:
    """Per-frame, per-camera and pooled stage statistics (the JSON written by :func:`main`).

    Args:
        frames: DDAD frames (``iter_ddad_frames`` / :func:`load_frames`).
        segmenter: any ``ed_jax.embodied.Segmenter`` (full-resolution label ids).
        plane: "extrinsics" or "lidar" (RANSAC on the road's LiDAR points; falls back to
            the extrinsics when too few).
        max_depth: stage cap and ground-truth range (0, max_depth], metres.
        fill: scene-stage hole filling.
        seed: RANSAC seed of ``plane="lidar"``.
        figures: folder for the nine-panel and error figures of each frame, or None.
        log: optional ``log(frame_record)`` after each frame.

    Returns:
        {"plane", "frames", "pooled", "pooled_by_group"} (see ``evaluate_prepared``).
    """
    if plane not in PLANES:
        raise InputError(f"plane must be one of {PLANES}, got {plane!r}")
    if not max_depth > 0:
        raise InputError(f"max_depth must be > 0, got {max_depth}")
    groups = LabelGroups()
    prepared = prepare_ddad_frames(
        frames, segmenter, plane=plane, max_depth=max_depth, seed=seed, groups=groups
    )
    result = evaluate_prepared(
        prepared, max_depth=max_depth, fill=fill, groups=groups, figures=figures, log=log
    )
    return {"plane": plane, **result}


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
    parser.add_argument("--figures", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)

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
