"""Accuracy of the five embodied depth stages against LiDAR (paper Tables 2-4, Figs 2-3).

KITTI (default)::

    python -m experiments.embodied_eval --kitti-root DIR \\
        [--labels-root DIR | --segmenter onnx:PATH] [--plane nominal|calib|lidar] \\
        --out results.json [--figures DIR]

DDAD (a DGP root holding ``ddad.json`` or one ``scene_dataset*.json``)::

    python -m experiments.embodied_eval --dataset ddad --ddad-root DIR \\
        [--labels-root DIR | --segmenter onnx:PATH|files:DIR] [--split val] \\
        [--cameras CAMERA_01 CAMERA_05 CAMERA_06 CAMERA_09] [--scenes NAME ...] \\
        [--masks DIR] [--plane extrinsics|lidar] --out results.json [--figures DIR]

KITTI: discovers every frame under ``--kitti-root`` in the KITTI raw and object layouts (see
``ed_jax.embodied.kitti_frames``), segments it (label maps at the same relative path under
``--labels-root``, or an ONNX model) and takes the plane from a nominal mounting
(``nominal``), the road calibration (``calib``) or a RANSAC fit to the LiDAR (``lidar``);
ground truth 0 < gt <= 80 m by default.

DDAD (``experiments.ddad_embodied``): every camera image of the split; the plane of each
camera comes from its extrinsics (``extrinsics``: DDAD's vehicle frame has the road at
z = 0, so this is DDAD's counterpart of KITTI's ``nominal``, which does not exist there and
is refused) or from the LiDAR (``lidar``); the ground truth is the projected LiDAR
(self-occlusion masked with ``--masks``), 0 < gt <= 200 m by default; frames are grouped
by camera.

Both write per-frame and pooled numbers (every pixel weighs the same) as JSON with one
shape (``frames``, ``pooled``, ``pooled_by_group``, ``skipped``, ``config``) and print
Markdown tables. The scoring loop, :func:`evaluate_prepared`, is shared by both datasets.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time
from collections.abc import Iterable

import numpy as np

from data_pipelines.ddad.embodied import DDAD_MAX_DEPTH
from ed_jax import cli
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
from ed_jax.eval.ddad_protocol import DDAD_CAMERAS  # the benchmark's four cameras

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
DATASETS = ("kitti", "ddad")
#: Plane choices per dataset; the first is the default.
DATASET_PLANES = {"kitti": PLANE_CHOICES, "ddad": ("extrinsics", "lidar")}
#: Ground-truth depth cap per dataset, metres (KITTI Eigen: 80; DDAD benchmark: 200).
DATASET_MAX_DEPTH = {"kitti": 80.0, "ddad": DDAD_MAX_DEPTH}
#: KITTI-only options and their defaults (refused with --dataset ddad when changed).
KITTI_ONLY = {"kitti_root": None, "camera_height": KITTI_CAMERA_HEIGHT, "pitch_deg": 0.0,
              "roll_deg": 0.0}  # fmt: skip
#: DDAD-only options and their defaults (refused with --dataset kitti when changed).
DDAD_ONLY = {"ddad_root": None, "split": "val", "cameras": DDAD_CAMERAS,
             "scenes": None, "masks": None}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """One image with everything :func:`evaluate_prepared` needs, from any dataset.

    Attributes:
        frame_id: unique id, e.g. "raw/.../0000000005" or "scene_02/00001/CAMERA_01".
        group: pooling group ("object", the drive, or the DDAD camera).
        image: uint8 RGB [H, W, 3] (only drawn in figures).
        labels: uint8 [H, W] Cityscapes label ids.
        gt: [H, W] LiDAR depth, metres, 0 = none.
        K: [3, 3] intrinsics of the image.
        normal: [3] road normal in the camera frame (towards the road).
        offset: camera height above the road plane, metres.
        plane_source: where the plane came from (e.g. "nominal", "extrinsics", "lidar").
        extra: further JSON fields of the frame's record (e.g. the ground-truth kind).
    """

    frame_id: str
    group: str
    image: np.ndarray = dataclasses.field(repr=False)
    labels: np.ndarray = dataclasses.field(repr=False)
    gt: np.ndarray = dataclasses.field(repr=False)
    K: np.ndarray
    normal: np.ndarray
    offset: float
    plane_source: str
    extra: dict = dataclasses.field(default_factory=dict)


def save_frame_figures(figures: pathlib.Path, frame: PreparedFrame, stages, *, max_depth: float):
    """Writes ``<id>_stages.png`` (paper Fig. 2) and ``<id>_errors.png`` (Fig. 3)."""
    from ed_jax.viz.embodied_figures import save_error_distribution, save_nine_panel

    stem = frame.frame_id.replace("/", "__")
    save_nine_panel(
        figures / f"{stem}_stages.png",
        frame.image,
        frame.labels,
        stages,
        max_depth=max_depth,
        title=frame.frame_id,
    )
    save_error_distribution(
        figures / f"{stem}_errors.png",
        stages,
        frame.gt,
        max_depth=max_depth,
        title=frame.frame_id,
    )


def evaluate_prepared(
    frames: Iterable[PreparedFrame],
    *,
    max_depth: float,
    fill: str = "fast",
    groups: LabelGroups | None = None,
    figures: pathlib.Path | None = None,
    log=None,
) -> dict:
    """Computes the five stages of every frame and scores them against its ground truth.

    Args:
        frames: prepared frames (consumed lazily, one image in memory at a time).
        max_depth: stage depth cap and ground-truth range (0, max_depth], metres.
        fill: hole-filling method of the scene stage (``FILL_METHODS``).
        groups: label groups (default: the paper's Cityscapes groups).
        figures: folder for the per-frame figures, or None for none.
        log: optional ``log(frame_record)`` called after each frame (progress output).

    Returns:
        {"frames": [{"id", "group", **extra, "plane", "stages"}], "pooled": {stage: stats},
        "pooled_by_group": {group: {stage: stats}}}; stats = ``ErrorSums.summary()``.
    """
    groups = groups or LabelGroups()
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
    results = []
    pooled = {stage: ErrorSums() for stage in STAGES}
    by_group: dict[str, dict[str, ErrorSums]] = {}
    for frame in frames:
        stages = embodied_depth_stages(
            frame.K,
            frame.normal,
            frame.offset,
            frame.labels,
            max_depth=max_depth,
            fill=fill,
            groups=groups,
        )
        sums = {s: error_sums(stages.stage(s), frame.gt, max_depth=max_depth) for s in STAGES}
        group = by_group.setdefault(frame.group, {s: ErrorSums() for s in STAGES})
        for s in STAGES:
            pooled[s] = pooled[s] + sums[s]
            group[s] = group[s] + sums[s]
        results.append(
            {
                "id": frame.frame_id,
                "group": frame.group,
                **frame.extra,
                "plane": {
                    **plane_description(frame.normal, frame.offset),
                    "source": frame.plane_source,
                },
                "stages": {s: sums[s].summary() for s in STAGES},
            }
        )
        if figures is not None:
            save_frame_figures(figures, frame, stages, max_depth=max_depth)
        if log is not None:
            log(results[-1])
    return {
        "frames": results,
        "pooled": {s: pooled[s].summary() for s in STAGES},
        "pooled_by_group": {
            name: {s: sums[s].summary() for s in STAGES} for name, sums in by_group.items()
        },
    }


def parse_args(argv=None) -> argparse.Namespace:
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
        help="onnx:PATH of a Cityscapes ONNX model (default: the ESPNetv2 model "
        "in ../shared/models when neither option is given); DDAD also takes files:DIR",
    )
    parser.add_argument(
        "--plane",
        choices=sorted(set(PLANE_CHOICES) | set(DATASET_PLANES["ddad"])),
        help="kitti: nominal (default), calib or lidar; ddad: extrinsics (default) or lidar",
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
        if not DEFAULT_ONNX.is_file():
            parser.error("give --labels-root DIR or --segmenter onnx:PATH")
        args.segmenter = f"onnx:{DEFAULT_ONNX}"
    prefixes = ("onnx:",) if args.dataset == "kitti" else ("onnx:", "files:")
    if args.segmenter is not None and not args.segmenter.startswith(prefixes):
        parser.error(
            f"--segmenter must be {' or '.join(p + 'PATH' for p in prefixes)}, "
            f"got {args.segmenter!r}"
        )
    if not args.max_depth > 0:
        parser.error(f"--max-depth must be > 0, got {args.max_depth}")
    return args


def choose_plane(args, frame, gt, labels, groups):
    """(normal, offset, source) of the plane for one KITTI frame, or None to skip the frame."""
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


def prepare_kitti_frames(args, frames, segmenter, groups, skipped: list):
    """Yields a :class:`PreparedFrame` per KITTI frame; appends the skipped ones to ``skipped``."""
    for frame in frames:
        image = read_rgb(frame.image_path)
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        gt = load_ground_truth(frame, image.shape[:2])
        choice = choose_plane(args, frame, gt, labels, groups)
        if choice is None:
            skipped.append({"id": frame.frame_id, "reason": "no Tr_cam_to_road in calibration"})
            continue
        normal, offset, source = choice
        yield PreparedFrame(
            frame_id=frame.frame_id,
            group=frame.group,
            image=image,
            labels=labels,
            gt=gt,
            K=frame.calibration.K,
            normal=normal,
            offset=offset,
            plane_source=source,
            extra={"ground_truth": frame.gt_kind},
        )


def markdown_tables(pooled: dict, by_group: dict, *, group_title: str = "frames") -> str:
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
        f"| {group_title} | Road +/- 5% | Road +/- 10% | Ground +/- 5% | Ground +/- 10% |",
        "|---|---|---|---|---|",
    ]
    for name, stages in list(by_group.items()) + [("all", pooled)]:
        lines.append(
            f"| {name} | {pct(stages['road']['within_5'])} | {pct(stages['road']['within_10'])}"
            f" | {pct(stages['ground']['within_5'])} | {pct(stages['ground']['within_10'])} |"
        )
    return "\n".join(lines)


def log_road(record: dict) -> None:
    """Progress line on stderr: the frame's road within_10."""
    print(
        f"{record['id']}: road within_10 {record['stages']['road']['within_10']}", file=sys.stderr
    )


def evaluate_kitti(args) -> tuple[dict, dict]:
    """(evaluation, config) of KITTI; SystemExit when no frame can be evaluated."""
    frames = discover_frames(args.kitti_root)
    if not frames:
        raise SystemExit(f"no KITTI frames with calibration and LiDAR under {args.kitti_root}")
    if args.labels_root is not None:
        segmenter = LabelFileSegmenter(args.kitti_root, args.labels_root)
    else:
        segmenter = OnnxSegmenter(args.segmenter[len("onnx:") :])
    groups = LabelGroups()
    skipped: list[dict] = []
    evaluation = evaluate_prepared(
        prepare_kitti_frames(args, frames, segmenter, groups, skipped),
        max_depth=args.max_depth,
        fill=args.fill,
        groups=groups,
        figures=args.figures,
        log=log_road,
    )
    if not evaluation["frames"]:
        raise SystemExit(f"no frame could be evaluated with --plane {args.plane}: {skipped}")
    config = {
        "kitti_root": str(args.kitti_root),
        "nominal_plane": {
            "height": args.camera_height,
            "pitch_deg": args.pitch_deg,
            "roll_deg": args.roll_deg,
            "frame": "rectified camera 0",
        },
    }
    return {**evaluation, "skipped": skipped}, config


def evaluate_ddad(args) -> tuple[dict, dict]:
    """(evaluation, config) of DDAD through ``experiments.ddad_embodied``."""
    # Imported here: the KITTI path needs none of the DGP reader.
    from experiments import ddad_embodied

    frames = ddad_embodied.load_frames(
        args.ddad_root, args.split, args.cameras, masks=args.masks, scenes=args.scenes
    )
    spec = args.segmenter if args.segmenter is not None else f"files:{args.labels_root}"
    evaluation = ddad_embodied.evaluate_frames(
        frames,
        ddad_embodied.build_segmenter(spec, frames),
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
