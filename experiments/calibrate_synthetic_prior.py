"""Calibrates the synthetic embodied prior on real KITTI frames and prints what it gives.

    python -m experiments.calibrate_synthetic_prior --kitti-root ../shared/data/kitti_samples \\
        [--examples 64] [--fit-examples 32] [--out calibration.json]

1. **Camera.** On every KITTI frame with LiDAR under ``--kitti-root`` (raw and object layouts),
   a RANSAC plane through the LiDAR points on the road pixels of ESPNetv2's labels
   (``labels_espnetv2/``), as ``experiments.embodied_eval --plane lidar`` fits it, gives the
   frame's camera height, pitch and roll (rectified camera-0 frame). The uniform range of
   the same mean and standard deviation is the true camera's spread of the synthetic
   train/val/test splits. The same fit on the near and on
   the far half of the road points (split at the median depth) gives two estimates per frame;
   their differences / sqrt(2) are the errors of one plane estimate, whose RMS is the
   ``noisy`` prior's error standard deviation.
2. **Labels.** ESPNetv2's predictions on the 5 KITTI semantics frames against their ground
   truth give the region confusion rates (pixels farther than the boundary band), the
   missed-object rates of the object classes and the boundary error per edge; the
   displacement sigma of the noise model is the one that gives the same boundary error on
   ``--fit-examples`` synthetic ``val`` label maps (with the other two parts applied).
3. **What it gives.** On ``--examples`` synthetic ``test`` examples: the per-class IoU of the
   noisy labels against the renderer's truth (beside ESPNetv2's on KITTI), and the prior's
   road within 5 % / 10 % and scene abs_rel (0 < gt <= 80 m) for each prior camera, with
   the ESPNetv2-like labels and with the exact ones.

Prints one JSON object; the fitted constants go into ``data_pipelines/synthetic/prior_camera.py``
and ``label_noise.py`` by hand (with this command beside them).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

import cv2
import numpy as np

from data_pipelines.kitti.embodied_eval import kitti_segmenter, load_kitti_frames
from data_pipelines.kitti.frames import load_ground_truth, read_rgb
from data_pipelines.synthetic.derived_fields import compute_embodied_depth
from data_pipelines.synthetic.examples import generate_example, prior_fields
from data_pipelines.synthetic.label_noise import (
    LabelNoiseModel,
    apply_label_noise,
    fit_boundary_sigma,
    label_error_statistics,
    missed_object_rates,
    per_class_iou,
)
from data_pipelines.synthetic.prior_camera import PRIOR_CAMERAS, prior_plane
from data_pipelines.synthetic.scene import SceneConfig, split_seed
from ed_jax.cli import positive_int, run
from ed_jax.embodied.plane_choice import lidar_plane
from ed_jax.errors import InputError
from ed_jax.geometry import plane_to_height_pitch_roll, translate_plane

#: Classes of the IoU table (Cityscapes label ids).
IOU_CLASSES = {
    "road": 7,
    "sidewalk": 8,
    "building": 11,
    "wall": 12,
    "fence": 13,
    "pole": 17,
    "traffic sign": 20,
    "vegetation": 21,
    "terrain": 22,
    "sky": 23,
    "person": 24,
    "car": 26,
    "truck": 27,
    "bus": 28,
}
ROAD = 7
MAX_DEPTH = 80.0
#: Object classes whose missed regions the noise model draws (pole, traffic light, person, car,
#: bus); the other weak classes (wall, fence, sign, rider, truck) go to their confusions.
MISSED_CLASSES = (17, 19, 24, 26, 28)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti-root", required=True, help="kitti_samples folder")
    parser.add_argument(
        "--labels-root", default=None, help="ESPNetv2 label maps (default: ROOT/labels_espnetv2)"
    )
    parser.add_argument("--examples", type=positive_int, default=64, help="synthetic test examples")
    parser.add_argument(
        "--fit-examples", type=positive_int, default=32, help="synthetic val label maps (sigma fit)"
    )
    parser.add_argument("--image-size", type=positive_int, nargs=2, default=(96, 320))
    parser.add_argument("--out", default=None, help="also write the JSON here")
    return parser.parse_args(argv)


def camera_of(normal, offset, cam2_offset) -> dict:
    """Height (m), pitch and roll (degrees) of a plane given in image_02's frame, in the
    rectified camera-0 frame (the frame of KITTI's 1.65 m)."""
    normal, offset = translate_plane(normal, offset, -np.asarray(cam2_offset, np.float64))
    height, pitch, roll = plane_to_height_pitch_roll(normal, offset)
    return {
        "height": round(float(height), 4),
        "pitch_deg": round(math.degrees(float(pitch)), 3),
        "roll_deg": round(math.degrees(float(roll)), 3),
    }


def kitti_cameras(root: pathlib.Path, labels_root: pathlib.Path) -> list[dict]:
    """Per frame: the LiDAR plane's camera, and those of its near and far road halves."""
    segmenter = kitti_segmenter(root, labels_root=labels_root)
    rows = []
    for frame in load_kitti_frames(root):
        image = read_rgb(frame.image_path)
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        gt = load_ground_truth(frame, image.shape[:2])
        K, cam2 = frame.calibration.K, frame.calibration.cam2_offset
        road = (labels == ROAD) & (gt > 0) & (gt <= MAX_DEPTH)
        whole = lidar_plane(K, gt, road, max_depth=MAX_DEPTH)
        if whole is None:
            continue
        median = float(np.median(gt[road]))
        halves = [
            lidar_plane(K, gt, road & part, max_depth=MAX_DEPTH)
            for part in (gt <= median, gt > median)
        ]
        row = {"frame": frame.frame_id, **camera_of(*whole, cam2)}
        if all(h is not None for h in halves):
            row["near"], row["far"] = (camera_of(*h, cam2) for h in halves)
        rows.append(row)
    if not rows:
        raise InputError(f"no KITTI frame under {root} gave a LiDAR road plane")
    return rows


def camera_summary(rows: list[dict]) -> dict:
    """Mean, std, min, max of each camera quantity, and the split-half error RMS."""
    summary = {}
    for key in ("height", "pitch_deg", "roll_deg"):
        values = np.array([r[key] for r in rows])
        halves = np.array([r["near"][key] - r["far"][key] for r in rows if "near" in r])
        summary[key] = {
            "mean": round(float(values.mean()), 4),
            "std": round(float(values.std()), 4),
            "min": round(float(values.min()), 4),
            "max": round(float(values.max()), 4),
            # One estimate's error: the difference of two independent ones / sqrt(2).
            "estimate_error_rms": round(float(np.sqrt(np.mean(halves**2) / 2)), 4),
            # The uniform range of the same mean and std (half-width sqrt(3) std): the
            # synthetic camera range (nine frames' min and max would be a noisier spread).
            "uniform_range": [
                round(float(values.mean() - math.sqrt(3) * values.std()), 2),
                round(float(values.mean() + math.sqrt(3) * values.std()), 2),
            ],
        }
    return summary


def kitti_label_pairs(root: pathlib.Path, labels_root: pathlib.Path) -> list[tuple]:
    """(truth, ESPNetv2) label maps of the KITTI semantics frames at the truth's size."""
    truth_dir = root / "semantics" / "training" / "semantic"
    predicted_dir = labels_root / "semantics" / "training" / "image_2_RESIZED_1224x370"
    pairs = []
    for truth_path in sorted(truth_dir.glob("*.png")):
        truth = cv2.imread(str(truth_path), cv2.IMREAD_UNCHANGED)
        predicted = cv2.imread(str(predicted_dir / truth_path.name), cv2.IMREAD_UNCHANGED)
        if truth is None or predicted is None:
            raise InputError(
                f"missing label map for {truth_path.name} in {truth_dir} or {predicted_dir}"
            )
        # The predictions are of a third-party 1224×370 resize of the image.
        predicted = cv2.resize(predicted, truth.shape[::-1], interpolation=cv2.INTER_NEAREST)
        pairs.append((truth, predicted))
    if not pairs:
        raise InputError(f"no KITTI semantics frames in {truth_dir}")
    return pairs


def named_iou(pairs) -> dict:
    iou = per_class_iou(pairs, list(IOU_CLASSES.values()))
    return {name: (None if iou[c] is None else round(iou[c], 3)) for name, c in IOU_CLASSES.items()}


def prior_scores(examples: list[dict], embodied: list[np.ndarray]) -> dict:
    """Road within 5 % / 10 % and scene abs_rel of the prior, pooled over pixels."""
    rel, road = [], []
    for example, prior in zip(examples, embodied, strict=True):
        gt = example["depth"]
        valid = (gt > 1e-3) & (gt <= MAX_DEPTH)
        error = np.abs(prior[valid] - gt[valid]) / gt[valid]
        rel.append(error)
        road.append(error[example["labels"][valid] == ROAD])
    rel, road = np.concatenate(rel), np.concatenate(road)
    return {
        "road_within_5": round(float((road < 0.05).mean()), 3),
        "road_within_10": round(float((road < 0.10).mean()), 3),
        "road_abs_rel": round(float(road.mean()), 4),
        "scene_abs_rel": round(float(rel.mean()), 4),
    }


def main(argv=None) -> dict:
    args = parse_args(argv)
    root = pathlib.Path(args.kitti_root)
    labels_root = pathlib.Path(args.labels_root) if args.labels_root else root / "labels_espnetv2"
    rows = kitti_cameras(root, labels_root)
    out = {"kitti_cameras": rows, "kitti_camera_summary": camera_summary(rows)}

    kitti_pairs = kitti_label_pairs(root, labels_root)
    stats = label_error_statistics(kitti_pairs)
    confusions = stats.confusion_rates()
    misses = missed_object_rates(kitti_pairs, MISSED_CLASSES)
    config = SceneConfig(image_size=tuple(args.image_size))
    val_truths = [
        generate_example(i, split="val", config=config)["labels"] for i in range(args.fit_examples)
    ]
    sigma = fit_boundary_sigma(
        stats.band_error_per_edge, val_truths, confusions=confusions, misses=misses
    )
    model = LabelNoiseModel(boundary_sigma=sigma, confusions=confusions, misses=misses)
    out["label_noise"] = {
        "kitti_band_error_per_edge": round(stats.band_error_per_edge, 6),
        "kitti_error_fraction": round(stats.error_fraction, 4),
        "boundary_sigma": sigma,
        "confusions": [list(c) for c in confusions],
        "misses": [list(m) for m in misses],
    }

    examples = [
        generate_example(i, split="test", config=config, label_noise="none")
        for i in range(args.examples)
    ]
    noisy_pairs = []
    for i, example in enumerate(examples):
        # The example's own label-noise stream (as `prior_fields` draws it).
        noise_seed, _ = split_seed("test", 0, i).spawn(2)
        noisy = apply_label_noise(example["labels"], np.random.default_rng(noise_seed), model)
        noisy_pairs.append((example["labels"], noisy))
    out["iou"] = {
        "espnetv2_on_kitti": named_iou(kitti_pairs),
        "noise_model_on_synthetic_test": named_iou(noisy_pairs),
        "noise_model_unchanged_fraction": round(
            float(np.mean([np.mean(t == p) for t, p in noisy_pairs])), 4
        ),
    }

    prior = {}
    for label_noise in ("espnetv2", "none"):
        for camera in PRIOR_CAMERAS:
            embodied = []
            for i, example in enumerate(examples):
                fields = prior_fields(
                    example,
                    split="test",
                    seed=0,
                    index=i,
                    prior_camera=camera,
                    label_noise=label_noise,
                    instances=example["instances"],
                )
                if label_noise == "espnetv2":
                    fields["prior_labels"] = noisy_pairs[i][
                        1
                    ]  # the fitted model, not the constants
                    if camera == "estimated":  # the plane reads the labels the prior reads
                        fields["prior_plane_normal"], fields["prior_plane_offset"] = prior_plane(
                            camera,
                            example["plane_normal"],
                            example["plane_offset"],
                            image=example["image"],
                            labels=fields["prior_labels"],
                            K=example["K"],
                        )
                embodied.append(compute_embodied_depth({**example, **fields}, max_depth=MAX_DEPTH))
            prior[f"{camera}/{label_noise}"] = prior_scores(examples, embodied)
    out["prior_on_synthetic_test"] = prior
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text + "\n")
    return out


if __name__ == "__main__":
    run(main)
