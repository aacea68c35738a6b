"""Accuracy of the five embodied depth stages against LiDAR (paper Tables 2-4, Figs 2-3).

KITTI (default)::

    python -m experiments.embodied_eval --kitti-root DIR \\
        [--labels-root DIR | --segmenter espnetv2|onnx:PATH] \\
        [--plane nominal|calib|lidar|estimated] \\
        --out results.json [--figures DIR]

DDAD (a DGP root holding ``ddad.json`` or one ``scene_dataset*.json``)::

    python -m experiments.embodied_eval --dataset ddad --ddad-root DIR \\
        [--labels-root DIR | --segmenter espnetv2|onnx:PATH|files:DIR] [--split val] \\
        [--cameras CAMERA_01 CAMERA_05 CAMERA_06 CAMERA_09] [--scenes NAME ...] \\
        [--masks DIR] [--plane extrinsics|lidar|estimated] --out results.json [--figures DIR]

KITTI (``data_pipelines.kitti.embodied_eval``): discovers every frame under ``--kitti-root``
in the KITTI raw and object layouts (see ``data_pipelines.kitti.frames``), segments it
(label maps at the same relative path under ``--labels-root``, or an ONNX model) and takes
the plane from a nominal mounting (``nominal``), the road calibration (``calib``), a
robust RANSAC fit to the LiDAR (``lidar``, an oracle) or the nominal mounting corrected
from the image's road labels (``estimated``: ``ed_jax.embodied.plane_estimation``, the
nominal plane where not confident; each frame's ``plane`` then holds ``pitch_deg``,
``roll_deg``, ``height_m`` and ``fallback``); ground truth 0 < gt <= 80 m by default.

DDAD (``data_pipelines.ddad.embodied_eval``, also run by ``experiments.ddad_embodied``):
every camera image of the split; the plane of each camera comes from its extrinsics
(``extrinsics``: DDAD's vehicle frame has the road at z = 0, so this is DDAD's counterpart
of KITTI's ``nominal``, which does not exist there and is refused), from the LiDAR
(``lidar``) or from the extrinsics corrected by the road labels (``estimated``, as for
KITTI, each frame's ``plane`` holding the estimate); the ground truth is the projected
LiDAR (self-occlusion masked with ``--masks``), 0 < gt <= 200 m by default; frames are
grouped by camera.

Both write per-frame and pooled numbers (every pixel weighs the same) as JSON with one
shape (``frames``, ``pooled``, ``pooled_by_group``, ``skipped``, ``config``) and print
Markdown tables. The scoring loop, ``ed_jax.embodied.evaluation.evaluate_prepared``, is
shared by both datasets.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from data_pipelines.ddad import embodied_eval as ddad
from data_pipelines.ddad.embodied import DDAD_MAX_DEPTH
from data_pipelines.kitti import embodied_eval as kitti
from ed_jax import cli
from ed_jax.embodied.evaluation import markdown_tables
from ed_jax.embodied.fill import FILL_METHODS
from ed_jax.embodied.plane_choice import KITTI_CAMERA_HEIGHT
from ed_jax.embodied.segmenter import bundled_espnetv2_path
from ed_jax.eval.ddad_protocol import DDAD_CAMERAS  # the benchmark's four cameras

DATASETS = ("kitti", "ddad")
#: Plane choices per dataset; the first is the default.
DATASET_PLANES = {"kitti": kitti.KITTI_PLANES, "ddad": ddad.DDAD_PLANES}
#: Ground-truth depth cap per dataset, metres (KITTI Eigen: 80; DDAD benchmark: 200).
DATASET_MAX_DEPTH = {"kitti": kitti.KITTI_MAX_DEPTH, "ddad": DDAD_MAX_DEPTH}
#: KITTI-only options and their defaults (refused with --dataset ddad when changed).
KITTI_ONLY = {"kitti_root": None, "camera_height": KITTI_CAMERA_HEIGHT, "pitch_deg": 0.0,
              "roll_deg": 0.0}  # fmt: skip
#: DDAD-only options and their defaults (refused with --dataset kitti when changed).
DDAD_ONLY = {"ddad_root": None, "split": "val", "cameras": DDAD_CAMERAS,
             "scenes": None, "masks": None}  # fmt: skip


def parse_args(argv=None) -> argparse.Namespace:
    """The flags, with the dataset's defaults filled in; argparse's error (exit 2) when they
    do not fit together (an option of the other dataset, a plane of the other dataset ...)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", choices=DATASETS, default="kitti")
    parser.add_argument("--kitti-root", type=pathlib.Path, help="required with --dataset kitti")
    parser.add_argument(
        "--ddad-root",
        type=pathlib.Path,
        help="DGP root holding ddad.json or one scene_dataset*.json (--dataset ddad)",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--labels-root",
        type=pathlib.Path,
        help="label-id PNGs at the image's path relative to --kitti-root (DDAD: relative "
        "to the folder holding the scene folders)",
    )
    source.add_argument(
        "--segmenter",
        help="espnetv2 (the bundled ESPNetv2 Cityscapes model, the default when neither option "
        "is given) or onnx:PATH of a Cityscapes ONNX model; DDAD also takes files:DIR",
    )
    parser.add_argument(
        "--plane",
        choices=sorted(set(DATASET_PLANES["kitti"]) | set(DATASET_PLANES["ddad"])),
        help="kitti: nominal (default), calib, lidar or estimated; ddad: extrinsics (default), "
        "lidar or estimated",
    )
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--figures", type=pathlib.Path)
    parser.add_argument("--fill", choices=FILL_METHODS, default="fast")
    parser.add_argument("--max-depth", type=float, help="metres; default 80 (kitti) or 200 (ddad)")
    parser.add_argument(
        "--camera-height",
        type=float,
        default=KITTI_CAMERA_HEIGHT,
        help="kitti nominal plane: metres above the road, rectified camera-0 frame",
    )
    parser.add_argument("--pitch-deg", type=float, default=0.0, help="kitti nominal plane")
    parser.add_argument("--roll-deg", type=float, default=0.0, help="kitti nominal plane")
    parser.add_argument("--seed", type=int, default=0, help="RANSAC seed for --plane lidar")
    parser.add_argument("--split", default=DDAD_ONLY["split"], help="ddad split (default val)")
    parser.add_argument("--cameras", nargs="+", default=DDAD_ONLY["cameras"], help="ddad cameras")
    parser.add_argument("--scenes", nargs="+", help="ddad scene folder names to keep")
    parser.add_argument(
        "--masks", type=pathlib.Path, help="ddad self-occlusion masks folder (01.png ...)"
    )
    args = parser.parse_args(argv)

    other = DDAD_ONLY if args.dataset == "kitti" else KITTI_ONLY
    for name, default in other.items():
        if getattr(args, name) != default and not (
            isinstance(default, tuple) and tuple(getattr(args, name)) == default
        ):
            parser.error(f"--{name.replace('_', '-')} does not apply to --dataset {args.dataset}")
    root_name = f"{args.dataset}_root"
    if getattr(args, root_name) is None:
        parser.error(f"--dataset {args.dataset} needs --{root_name.replace('_', '-')} DIR")
    planes = DATASET_PLANES[args.dataset]
    if args.plane is None:
        args.plane = planes[0]
    elif args.plane not in planes:
        hint = (
            " (DDAD has no nominal mounting: --plane extrinsics takes each camera's plane "
            "from its calibration)"
            if args.plane == "nominal"
            else ""
        )
        parser.error(f"--plane {args.plane} is not a {args.dataset} choice {planes}{hint}")
    if args.max_depth is None:
        args.max_depth = DATASET_MAX_DEPTH[args.dataset]

    if args.labels_root is None and args.segmenter is None:
        args.segmenter = "espnetv2"  # the bundled model
    prefixes = ("onnx:",) if args.dataset == "kitti" else ("onnx:", "files:")
    if (
        args.segmenter is not None
        and args.segmenter != "espnetv2"
        and not args.segmenter.startswith(prefixes)
    ):
        parser.error(
            f"--segmenter must be espnetv2 or {' or '.join(p + 'PATH' for p in prefixes)}, "
            f"got {args.segmenter!r}"
        )
    if not args.max_depth > 0:
        parser.error(f"--max-depth must be > 0, got {args.max_depth}")
    return args


def log_road(record: dict) -> None:
    """Progress line on stderr: the frame's road within_10."""
    print(
        f"{record['id']}: road within_10 {record['stages']['road']['within_10']}", file=sys.stderr
    )


def evaluate_kitti(args: argparse.Namespace) -> tuple[dict, dict]:
    """(evaluation, config) of KITTI; SystemExit when no frame can be evaluated."""
    frames = kitti.load_kitti_frames(args.kitti_root)
    onnx_path = (
        None
        if args.segmenter is None
        else bundled_espnetv2_path()
        if args.segmenter == "espnetv2"
        else args.segmenter[len("onnx:") :]
    )
    segmenter = kitti.kitti_segmenter(
        args.kitti_root, labels_root=args.labels_root, onnx_path=onnx_path
    )
    evaluation = kitti.evaluate_kitti_frames(
        frames,
        segmenter,
        plane=args.plane,
        camera_height=args.camera_height,
        pitch_deg=args.pitch_deg,
        roll_deg=args.roll_deg,
        max_depth=args.max_depth,
        fill=args.fill,
        seed=args.seed,
        figures=args.figures,
        log=log_road,
    )
    if not evaluation["frames"]:
        raise SystemExit(
            f"no frame could be evaluated with --plane {args.plane}: {evaluation['skipped']}"
        )
    config = {
        "kitti_root": str(args.kitti_root),
        "nominal_plane": {
            "height": args.camera_height,
            "pitch_deg": args.pitch_deg,
            "roll_deg": args.roll_deg,
            "frame": "rectified camera 0",
        },
    }
    return evaluation, config


def evaluate_ddad(args: argparse.Namespace) -> tuple[dict, dict]:
    """(evaluation, config) of DDAD (``data_pipelines.ddad.embodied_eval``)."""
    frames = ddad.load_frames(
        args.ddad_root, args.split, args.cameras, masks=args.masks, scenes=args.scenes
    )
    spec = args.segmenter if args.segmenter is not None else f"files:{args.labels_root}"
    evaluation = ddad.evaluate_frames(
        frames,
        ddad.build_segmenter(spec, frames),
        plane=args.plane,
        max_depth=args.max_depth,
        fill=args.fill,
        seed=args.seed,
        figures=args.figures,
        log=log_road,
    )
    evaluation.pop("plane")  # in the config instead, as for KITTI
    config = {
        "ddad_root": str(args.ddad_root),
        "split": args.split,
        "cameras": list(args.cameras),
        "scenes": args.scenes,
        "masks": None if args.masks is None else str(args.masks),
    }
    return {**evaluation, "skipped": []}, config


def main(argv=None) -> dict:
    args = parse_args(argv)
    started = time.perf_counter()
    evaluate = evaluate_kitti if args.dataset == "kitti" else evaluate_ddad
    evaluation, dataset_config = evaluate(args)
    output = {
        **evaluation,
        "config": {
            "dataset": args.dataset,
            **dataset_config,
            "segmentation": str(args.labels_root) if args.labels_root else args.segmenter,
            "plane": args.plane,
            "fill": args.fill,
            "max_depth": args.max_depth,
            "seconds": round(time.perf_counter() - started, 2),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(output, indent=1))
    group_title = "frames" if args.dataset == "kitti" else "camera"
    print(markdown_tables(output["pooled"], output["pooled_by_group"], group_title=group_title))
    return output


if __name__ == "__main__":
    cli.run(main)
