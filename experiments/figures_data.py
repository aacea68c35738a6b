"""Figure of the data: synthetic samples beside a real KITTI frame.

    python -m experiments.figures_data [--out docs/images/data_synthetic_vs_kitti.png]

Columns: RGB, Cityscapes labels, depth ground truth, embodied scene depth. Rows: synthetic
examples (train, train, test_shifted) and KITTI raw 2011_09_26 drive 0023 frame 0 from
../shared/data/kitti_samples (labels predicted by ESPNetv2, depth = the projected Velodyne
scan, embodied depth from the nominal 1.65 m plane). The KITTI row is left out when the
samples are absent; when present, the figure holds KITTI data (CC BY-NC-SA 3.0, attribution to
Geiger et al.), which the caption says.
"""

from __future__ import annotations

import argparse
import pathlib

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from data_pipelines.synthetic.derived_fields import compute_embodied_depth  # noqa: E402
from data_pipelines.synthetic.examples import generate_example  # noqa: E402
from data_pipelines.synthetic.scene import SceneConfig  # noqa: E402
from ed_jax import cli

REPO = pathlib.Path(__file__).resolve().parents[1]
KITTI_RAW = REPO.parent / "shared" / "data" / "kitti_samples" / "raw" / "2011_09_26"
KITTI_LABELS = REPO.parent / "shared" / "data" / "kitti_samples" / "labels_espnetv2" / "raw"
DRIVE = "2011_09_26_drive_0023_sync"

# Cityscapes colours (cityscapesScripts labels.py) of the label ids that occur here.
CITYSCAPES_COLORS = {
    6: (81, 0, 81), 7: (128, 64, 128), 8: (244, 35, 232), 9: (250, 170, 160),
    10: (230, 150, 140), 11: (70, 70, 70), 12: (102, 102, 156), 13: (190, 153, 153),
    17: (153, 153, 153), 19: (250, 170, 30), 20: (220, 220, 0), 21: (107, 142, 35),
    22: (152, 251, 152), 23: (70, 130, 180), 24: (220, 20, 60), 25: (255, 0, 0),
    26: (0, 0, 142), 27: (0, 0, 70), 28: (0, 60, 100), 32: (0, 0, 230), 33: (119, 11, 32),
}  # fmt: skip


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """uint8 [H, W] label ids → uint8 [H, W, 3] Cityscapes colours (black = other)."""
    table = np.zeros((256, 3), np.uint8)
    for label, color in CITYSCAPES_COLORS.items():
        table[label] = color
    return table[labels]


def colorize_depth(depth: np.ndarray, max_depth: float = 80.0, dilate: int = 1) -> np.ndarray:
    """float metres [H, W] → RGB (near = bright); 0 = black. `dilate` thickens sparse points."""
    valid = depth > 0
    if dilate > 1:
        kernel = np.ones((dilate, dilate), np.uint8)
        # Nearest point wins: dilate the inverse depth.
        inverse = np.where(valid, 1.0 / np.maximum(depth, 1e-3), 0).astype(np.float32)
        inverse = cv2.dilate(inverse, kernel)
        valid = inverse > 0
        depth = np.where(valid, 1.0 / np.maximum(inverse, 1e-6), 0)
    scaled = np.clip(np.log1p(depth) / np.log1p(max_depth), 0, 1)
    rgb = (plt.get_cmap("magma_r")(scaled)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def synthetic_rows(image_size) -> list[tuple[str, list[np.ndarray]]]:
    rows = []
    config = SceneConfig(image_size=image_size)
    for title, split, index in (
        ("synthetic train #0", "train", 0),
        ("synthetic train #7", "train", 7),
        ("synthetic shifted #1", "test_shifted", 1),
    ):
        example = generate_example(index, split=split, config=config, embodied=True)
        height = float(example["camera_height"])
        pitch = np.degrees(float(example["camera_pitch"]))
        rows.append(
            (
                f"{title}  (camera {height:.2f} m, pitch {pitch:+.1f}°)",
                [
                    example["image"],
                    colorize_labels(example["labels"]),
                    colorize_depth(example["depth"]),
                    colorize_depth(example["embodied_depth"]),
                ],
            )
        )
    return rows


def kitti_row() -> tuple[str, list[np.ndarray]] | None:
    image_path = KITTI_RAW / DRIVE / "image_02" / "data" / "0000000000.png"
    if not image_path.is_file():
        return None
    from data_pipelines.kitti.eigen import decode_depth_png
    from ed_jax.geometry import (
        plane_from_height_pitch_roll,
        read_kitti_raw_calibration,
        translate_plane,
    )

    image = cv2.imread(str(image_path))[..., ::-1]
    labels = cv2.imread(
        str(KITTI_LABELS / "2011_09_26" / DRIVE / "image_02" / "data" / "0000000000.png"),
        cv2.IMREAD_UNCHANGED,
    )
    depth = decode_depth_png(KITTI_RAW / DRIVE / "proj_depth/velodyne_raw/image_02/0000000000.png")
    calibration = read_kitti_raw_calibration(KITTI_RAW)
    normal, offset = translate_plane(*plane_from_height_pitch_roll(1.65), calibration.cam2_offset)
    embodied = compute_embodied_depth(
        {"K": calibration.K, "plane_normal": normal, "plane_offset": offset, "labels": labels}
    )
    return (
        "KITTI 0023 #0  (raw 2011_09_26 drive 0023 frame 0, ESPNetv2 labels, LiDAR depth, "
        "nominal 1.65 m plane; KITTI frame: Geiger et al., CC BY-NC-SA 3.0)",
        [image, colorize_labels(labels), colorize_depth(depth, dilate=3), colorize_depth(embodied)],
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--out", default=str(REPO / "docs" / "images" / "data_synthetic_vs_kitti.png")
    )
    parser.add_argument("--height", type=cli.positive_int, default=188)
    parser.add_argument("--width", type=cli.positive_int, default=621)
    args = parser.parse_args(argv)
    rows = synthetic_rows((args.height, args.width))
    kitti = kitti_row()
    if kitti is not None:
        rows.append(kitti)
    columns = ("RGB", "labels (Cityscapes ids)", "depth ground truth", "embodied depth")
    figure, axes = plt.subplots(len(rows), 4, figsize=(20, 1.9 * len(rows) + 0.4))
    for r, (title, panels) in enumerate(rows):
        for c, panel in enumerate(panels):
            axis = axes[r, c]
            axis.imshow(panel, aspect="auto", interpolation="nearest")
            axis.set_xticks([])
            axis.set_yticks([])
            if r == 0:
                axis.set_title(columns[c], fontsize=12)
        axes[r, 0].set_ylabel(title.split("  ")[0], fontsize=9)
        axes[r, 1].set_xlabel(title.split("  ")[1] if "  " in title else "", fontsize=9)
    figure.tight_layout()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=80)
    print(f"wrote {out}")


if __name__ == "__main__":
    cli.run(main)
