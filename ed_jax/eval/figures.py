"""Result figures: prediction, ground truth, error, text-branch depth and uncertainty per row."""

from __future__ import annotations

import pathlib

import numpy as np


def save_result_figure(
    path,
    *,
    images: np.ndarray,
    predictions: np.ndarray,
    ground_truth: np.ndarray,
    embodied_depth: np.ndarray | None = None,
    text_depth: np.ndarray | None = None,
    uncertainty: np.ndarray | None = None,
    max_depth: float = 80.0,
    title: str | None = None,
) -> pathlib.Path:
    """Writes one row per example: RGB, embodied depth, prediction, GT, |rel. error|,
    text-branch depth, uncertainty (std of latent samples).

    Args:
      path: PNG path (folders created).
      images: [N, H, W, 3] uint8.
      predictions, ground_truth: [N, H, W] metres (GT 0 = invalid).
      embodied_depth, text_depth, uncertainty: optional [N, H, W] metres.
      max_depth: colour range of depth maps.
      title: figure title.
    """
    from matplotlib.figure import Figure

    columns = [("RGB", images, None)]
    if embodied_depth is not None:
        columns.append(("embodied depth (m)", embodied_depth, "depth"))
    columns.append(("prediction (m)", predictions, "depth"))
    columns.append(("ground truth (m)", ground_truth, "depth"))
    with np.errstate(divide="ignore", invalid="ignore"):
        error = np.where(
            ground_truth > 0, np.abs(predictions - ground_truth) / ground_truth, np.nan
        )
    columns.append(("|pred − gt| / gt", error, "error"))
    if text_depth is not None:
        columns.append(("text-branch depth (m)", text_depth, "depth"))
    if uncertainty is not None:
        columns.append(("uncertainty: std (m)", uncertainty, "std"))
    n = len(images)
    h, w = images.shape[1:3]
    fig = Figure(figsize=(2.6 * len(columns), 2.6 * h / w * n + 0.8), layout="constrained")
    axes = fig.subplots(n, len(columns), squeeze=False)
    for col, (name, data, kind) in enumerate(columns):
        for row in range(n):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(name, fontsize=8)
            value = data[row]
            if kind is None:
                ax.imshow(value)
                continue
            if kind == "depth":
                shown = np.ma.masked_less_equal(value, 0)
                im = ax.imshow(shown, cmap="turbo_r", vmin=0, vmax=max_depth)
            elif kind == "error":
                im = ax.imshow(np.ma.masked_invalid(value), cmap="magma", vmin=0, vmax=0.3)
            else:
                im = ax.imshow(value, cmap="viridis", vmin=0, vmax=max(float(np.max(value)), 1e-3))
            fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01).ax.tick_params(labelsize=5)
    if title:
        fig.suptitle(title, fontsize=9)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
