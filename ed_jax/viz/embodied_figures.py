"""The paper's embodied-depth figures: the nine panels of Fig. 2 and the errors of Fig. 3."""

from __future__ import annotations

import pathlib

import numpy as np

from ed_jax.embodied.accuracy import relative_errors
from ed_jax.embodied.label_sets import colorize_labels
from ed_jax.viz.colormaps import DEFAULT_ERROR_CMAP
from ed_jax.viz.panels import DepthPanel, save_panels

STAGE_TITLES = (
    ("surface", "Embodied Surface Depth"),
    ("road", "Embodied Road Depth"),
    ("ground", "Embodied Ground Depth"),
    ("extended_ground", "Extended Embodied Ground Depth"),
    ("scene", "Embodied Scene Depth"),
)


def save_nine_panel(
    path: str | pathlib.Path,
    image: np.ndarray,
    labels: np.ndarray,
    stages,
    *,
    max_depth: float = 80.0,
    title: str | None = None,
) -> pathlib.Path:
    """Paper Fig. 2: (a) segmentation, (b) RGB, (c) surface, (d) road mask, (e) road depth,
    (f) ground mask, (g) ground depth, (h) extended ground depth, (i) scene depth.

    Args:
        path: PNG to write.
        image: uint8 RGB [H, W, 3].
        labels: uint8 [H, W] Cityscapes label ids.
        stages: ``EmbodiedStages`` of one frame.
        max_depth: far end of the depth colour bars, metres.
        title: optional figure title.
    """

    def depth(values):
        return DepthPanel(values, vmax=max_depth)

    panels = [
        colorize_labels(labels),
        image,
        depth(stages.surface),
        stages.label_masks["road"],
        depth(stages.road),
        stages.label_masks["ground"],
        depth(stages.ground),
        depth(stages.extended_ground),
        depth(stages.scene),
    ]
    titles = [
        "(a) Semantic segmentation",
        "(b) RGB image",
        "(c) Embodied Surface Depth",
        "(d) Road (segmentation)",
        "(e) Embodied Road Depth",
        "(f) Ground (segmentation)",
        "(g) Embodied Ground Depth",
        "(h) Extended Embodied Ground Depth",
        "(i) Embodied Scene Depth",
    ]
    return save_panels(path, panels, titles, columns=3, suptitle=title)


def save_error_distribution(
    path: str | pathlib.Path,
    stages,
    gt: np.ndarray,
    *,
    max_depth: float = 80.0,
    error_limit: float = 0.2,
    title: str | None = None,
) -> pathlib.Path:
    """Paper Fig. 3: each stage's depth, its signed relative error at the LiDAR points and the
    histogram of those errors (with the ±5 % / ±10 % bands); last row the sparse LiDAR.

    Args:
        path: PNG to write.
        stages: ``EmbodiedStages`` of one frame.
        gt: [H, W] LiDAR depth, metres, 0 = none.
        max_depth: far end of the depth colour bars / ground-truth range, metres.
        error_limit: relative error at the ends of the error colour bar.
        title: optional figure title.
    """
    from matplotlib.figure import Figure

    gt = np.asarray(gt, np.float64)
    height, width = gt.shape
    rows = len(STAGE_TITLES) + 1
    panel_height = 5.0 * height / width * 1.3
    fig = Figure(figsize=(16, panel_height * rows + 0.5), layout="constrained")
    grid = fig.add_gridspec(rows, 3, width_ratios=[1, 1, 0.55])
    # The points are a pixel wide: draw each as a 3x3 dot so that they are visible.
    import cv2

    dilate = np.ones((3, 3), np.uint8)
    for row, (name, stage_title) in enumerate(STAGE_TITLES):
        letter = "abcde"[row]
        values = np.asarray(stages.stage(name), np.float64)
        ax = fig.add_subplot(grid[row, 0])
        shown = np.ma.masked_array(values, values <= 0)
        image = ax.imshow(shown, cmap="turbo_r", vmin=0, vmax=max_depth, interpolation="nearest")
        fig.colorbar(image, ax=ax, fraction=0.025, pad=0.01).set_label("depth (m)", fontsize=7)
        ax.set_title(f"({letter}) {stage_title}", fontsize=9)
        ax.axis("off")

        errors = relative_errors(values, np.where(gt <= max_depth, gt, 0), max_depth=max_depth)
        sampled = np.isfinite(errors)
        spread = cv2.dilate(np.nan_to_num(errors, nan=0.0).astype(np.float32), dilate)
        spread_min = -cv2.dilate(-np.nan_to_num(errors, nan=0.0).astype(np.float32), dilate)
        spread = np.where(np.abs(spread_min) > np.abs(spread), spread_min, spread)
        has = cv2.dilate(sampled.astype(np.uint8), dilate) > 0
        ax = fig.add_subplot(grid[row, 1])
        image = ax.imshow(
            np.ma.masked_array(spread, ~has),
            cmap=DEFAULT_ERROR_CMAP,
            vmin=-error_limit,
            vmax=error_limit,
            interpolation="nearest",
        )
        bar = fig.colorbar(image, ax=ax, fraction=0.025, pad=0.01)
        bar.set_label("(d - gt) / gt", fontsize=7)
        within5 = within10 = float("nan")
        if sampled.any():
            magnitude = np.abs(errors[sampled])
            within5, within10 = (magnitude < 0.05).mean(), (magnitude < 0.10).mean()
        ax.set_title(
            f"({letter}) error at {int(sampled.sum())} LiDAR points: "
            f"{100 * within5:.1f}% within 5%, {100 * within10:.1f}% within 10%",
            fontsize=9,
        )
        ax.axis("off")

        ax = fig.add_subplot(grid[row, 2])
        if sampled.any():
            clipped = np.clip(errors[sampled], -2 * error_limit, 2 * error_limit)
            ax.hist(clipped, bins=80, range=(-2 * error_limit, 2 * error_limit), color="0.3")
        for bound, color in ((0.05, "tab:green"), (0.10, "tab:orange")):
            ax.axvspan(-bound, bound, color=color, alpha=0.15)
        ax.set_xlabel("relative error (clipped)", fontsize=7)
        ax.set_ylabel("pixels", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title("error distribution", fontsize=9)

    ax = fig.add_subplot(grid[rows - 1, 0])
    lidar = cv2.dilate(np.where(gt <= max_depth, gt, 0).astype(np.float32), dilate)
    image = ax.imshow(
        np.ma.masked_array(lidar, lidar <= 0),
        cmap="turbo_r",
        vmin=0,
        vmax=max_depth,
        interpolation="nearest",
    )
    fig.colorbar(image, ax=ax, fraction=0.025, pad=0.01).set_label("depth (m)", fontsize=7)
    ax.set_title(
        f"(f) Sparse LiDAR depth as ground truth ({int((gt > 0).sum())} points)", fontsize=9
    )
    ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path
