"""Accuracy of the five embodied depth stages against KITTI LiDAR (paper Tables 2-4, Figs 2-3).

    python -m experiments.embodied_eval --kitti-root DIR \\
        [--labels-root DIR | --segmenter onnx:PATH] [--plane nominal|calib|lidar] \\
        --out results.json [--figures DIR]

Discovers every frame under ``--kitti-root`` in the KITTI raw and object layouts (see
``ed_jax.embodied.kitti_frames``), segments it (label maps at the same relative path under
``--labels-root``, or an ONNX model), computes the stages with the chosen ground plane and
compares each with the LiDAR ground truth (0 < gt <= 80 m). Writes per-frame and pooled
numbers (every pixel weighs the same) as JSON and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from ed_jax.embodied.accuracy import ErrorSums, error_sums
from ed_jax.embodied.fill import FILL_METHODS
from ed_jax.embodied.kitti_frames import discover_frames, load_ground_truth, read_rgb
from ed_jax.embodied.label_sets import LabelGroups, label_mask
from ed_jax.embodied.plane_choice import (
    KITTI_CAMERA_HEIGHT,
    PLANE_CHOICES,
    calib_plane,
    lidar_plane,
    nominal_plane,
    plane_description,
)
from ed_jax.embodied.segmenter import LabelFileSegmenter, OnnxSegmenter
from ed_jax.embodied.stages import STAGES, embodied_depth_stages

STAGE_TITLES = {
    "surface": "Embodied Surface Depth",
    "road": "Embodied Road Depth",
    "ground": "Embodied Ground Depth",
    "extended_ground": "Extended Embodied Ground Depth",
    "scene": "Embodied Scene Depth",
}
DEFAULT_ONNX = (
    pathlib.Path(__file__).resolve().parents[1].parent
    / "shared/models/espnetv2_cityscapes/espnetv2_cityscapes.onnx"
)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kitti-root", required=True, type=pathlib.Path)
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--labels-root",
        type=pathlib.Path,
        help="label-id PNGs at the image's path relative to --kitti-root",
    )
    source.add_argument(
        "--segmenter",
        help="onnx:PATH of a Cityscapes ONNX model (default: the ESPNetv2 model "
        "in ../shared/models when neither option is given)",
    )
    parser.add_argument("--plane", choices=PLANE_CHOICES, default="nominal")
    parser.add_argument("--out", required=True, type=pathlib.Path)
    parser.add_argument("--figures", type=pathlib.Path)
    parser.add_argument("--fill", choices=FILL_METHODS, default="fast")
    parser.add_argument("--max-depth", type=float, default=80.0)
    parser.add_argument(
        "--camera-height",
        type=float,
        default=KITTI_CAMERA_HEIGHT,
        help="nominal plane: metres above the road, rectified camera-0 frame",
    )
    parser.add_argument("--pitch-deg", type=float, default=0.0)
    parser.add_argument("--roll-deg", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0, help="RANSAC seed for --plane lidar")
    args = parser.parse_args(argv)
    if args.labels_root is None and args.segmenter is None:
        if not DEFAULT_ONNX.is_file():
            parser.error("give --labels-root DIR or --segmenter onnx:PATH")
        args.segmenter = f"onnx:{DEFAULT_ONNX}"
    if args.segmenter is not None and not args.segmenter.startswith("onnx:"):
        parser.error(f"--segmenter must be onnx:PATH, got {args.segmenter!r}")
    if not args.max_depth > 0:
        parser.error(f"--max-depth must be > 0, got {args.max_depth}")
    return args


def choose_plane(args, frame, gt, labels, groups):
    """(normal, offset, source) of the plane for one frame, or None to skip the frame."""
    offset2 = frame.calibration.cam2_offset
    if args.plane == "calib":
        if frame.camera_to_road is None:
            return None
        return (*calib_plane(frame.camera_to_road, offset2), "calib")
    if args.plane == "lidar":
        fitted = lidar_plane(
            frame.calibration.K,
            gt,
            label_mask(labels, groups.road),
            seed=args.seed,
            max_depth=args.max_depth,
        )
        if fitted is not None:
            return (*fitted, "lidar")
    normal, offset = nominal_plane(
        offset2, height=args.camera_height, pitch_deg=args.pitch_deg, roll_deg=args.roll_deg
    )
    return normal, offset, "nominal" if args.plane == "nominal" else "nominal (lidar fit failed)"


def markdown_tables(pooled: dict, by_group: dict) -> str:
    """The paper's Table 2 (stages) and Tables 3/4 (road / ground per group) in Markdown."""

    def pct(value):
        return "—" if value is None else f"{100 * value:.2f}%"

    lines = [
        "| | " + " | ".join(STAGE_TITLES[s] for s in STAGES) + " |",
        "|---" * (len(STAGES) + 1) + "|",
    ]
    for key, title in (("within_5", "+/- 5% error"), ("within_10", "+/- 10% error")):
        lines.append(f"| {title} | " + " | ".join(pct(pooled[s][key]) for s in STAGES) + " |")
    lines.append(
        "| abs rel | "
        + " | ".join(
            "—" if pooled[s]["abs_rel"] is None else f"{pooled[s]['abs_rel']:.3f}" for s in STAGES
        )
        + " |"
    )
    lines.append(
        "| RMSE (m) | "
        + " | ".join(
            "—" if pooled[s]["rmse"] is None else f"{pooled[s]['rmse']:.2f}" for s in STAGES
        )
        + " |"
    )
    lines.append("| pixels | " + " | ".join(str(pooled[s]["pixels"]) for s in STAGES) + " |")
    lines += [
        "",
        "| frames | Road +/- 5% | Road +/- 10% | Ground +/- 5% | Ground +/- 10% |",
        "|---|---|---|---|---|",
    ]
    for name, stages in list(by_group.items()) + [("all", pooled)]:
        lines.append(
            f"| {name} | {pct(stages['road']['within_5'])} | {pct(stages['road']['within_10'])}"
            f" | {pct(stages['ground']['within_5'])} | {pct(stages['ground']['within_10'])} |"
        )
    return "\n".join(lines)


def main(argv=None) -> dict:
    args = parse_args(argv)
    frames = discover_frames(args.kitti_root)
    if not frames:
        raise SystemExit(f"no KITTI frames with calibration and LiDAR under {args.kitti_root}")
    if args.labels_root is not None:
        segmenter = LabelFileSegmenter(args.kitti_root, args.labels_root)
    else:
        segmenter = OnnxSegmenter(args.segmenter[len("onnx:") :])
    groups = LabelGroups()
    if args.figures is not None:
        from ed_jax.viz.embodied_figures import save_error_distribution, save_nine_panel

        args.figures.mkdir(parents=True, exist_ok=True)

    results, skipped = [], []
    pooled = {stage: ErrorSums() for stage in STAGES}
    by_group: dict[str, dict[str, ErrorSums]] = {}
    started = time.perf_counter()
    for frame in frames:
        image = read_rgb(frame.image_path)
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        gt = load_ground_truth(frame, image.shape[:2])
        choice = choose_plane(args, frame, gt, labels, groups)
        if choice is None:
            skipped.append({"id": frame.frame_id, "reason": "no Tr_cam_to_road in calibration"})
            continue
        normal, offset, source = choice
        stages = embodied_depth_stages(
            frame.calibration.K,
            normal,
            offset,
            labels,
            max_depth=args.max_depth,
            fill=args.fill,
            groups=groups,
        )
        sums = {s: error_sums(stages.stage(s), gt, max_depth=args.max_depth) for s in STAGES}
        group = by_group.setdefault(frame.group, {s: ErrorSums() for s in STAGES})
        for s in STAGES:
            pooled[s] = pooled[s] + sums[s]
            group[s] = group[s] + sums[s]
        results.append(
            {
                "id": frame.frame_id,
                "group": frame.group,
                "ground_truth": frame.gt_kind,
                "plane": {**plane_description(normal, offset), "source": source},
                "stages": {s: sums[s].summary() for s in STAGES},
            }
        )
        if args.figures is not None:
            stem = frame.frame_id.replace("/", "__")
            save_nine_panel(
                args.figures / f"{stem}_stages.png",
                image,
                labels,
                stages,
                max_depth=args.max_depth,
                title=frame.frame_id,
            )
            save_error_distribution(
                args.figures / f"{stem}_errors.png",
                stages,
                gt,
                max_depth=args.max_depth,
                title=frame.frame_id,
            )
        print(
            f"{frame.frame_id}: road within_10 {results[-1]['stages']['road']['within_10']}",
            file=sys.stderr,
        )
    if not results:
        raise SystemExit(f"no frame could be evaluated with --plane {args.plane}: {skipped}")

    output = {
        "frames": results,
        "pooled": {s: pooled[s].summary() for s in STAGES},
        "pooled_by_group": {
            name: {s: sums[s].summary() for s in STAGES} for name, sums in by_group.items()
        },
        "skipped": skipped,
        "config": {
            "kitti_root": str(args.kitti_root),
            "segmentation": str(args.labels_root) if args.labels_root else args.segmenter,
            "plane": args.plane,
            "fill": args.fill,
            "max_depth": args.max_depth,
            "nominal_plane": {
                "height": args.camera_height,
                "pitch_deg": args.pitch_deg,
                "roll_deg": args.roll_deg,
                "frame": "rectified camera 0",
            },
            "seconds": round(time.perf_counter() - started, 2),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(output, indent=1))
    print(markdown_tables(output["pooled"], output["pooled_by_group"]))
    return output


if __name__ == "__main__":
    main()
