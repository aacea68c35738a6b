"""Multi-panel figures of images, depth maps and masks, written as PNG with matplotlib (Agg)."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from ed_jax.errors import InputError
from ed_jax.viz.colormaps import DEFAULT_DEPTH_CMAP


@dataclasses.dataclass(frozen=True)
class DepthPanel:
    """A float map drawn with a colour map and a colour bar.

    Attributes:
        values: [H, W] floats; pixels where ``values <= 0`` (if ``mask_nonpositive``) or
            non-finite are drawn in the background colour.
        vmin, vmax: colour range.
        cmap: matplotlib colour map.
        label: colour-bar label.
        mask_nonpositive: treat values <= 0 as missing (depth maps).
    """

    values: np.ndarray
    vmin: float = 0.0
    vmax: float = 80.0
    cmap: str = DEFAULT_DEPTH_CMAP
    label: str = "depth (m)"
    mask_nonpositive: bool = True


def _draw(ax, panel, fig):
    if isinstance(panel, DepthPanel):
        values = np.asarray(panel.values, np.float64)
        missing = ~np.isfinite(values)
        if panel.mask_nonpositive:
            missing |= values <= 0
        shown = np.ma.masked_array(values, missing)
        image = ax.imshow(
            shown, cmap=panel.cmap, vmin=panel.vmin, vmax=panel.vmax, interpolation="nearest"
        )
        bar = fig.colorbar(image, ax=ax, fraction=0.025, pad=0.01)
        bar.set_label(panel.label, fontsize=7)
        bar.ax.tick_params(labelsize=6)
        return
    array = np.asarray(panel)
    if array.ndim == 3 and array.shape[2] == 3:
        ax.imshow(array, interpolation="nearest")
    elif array.ndim == 2 and array.dtype == bool:
        ax.imshow(array, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    elif array.ndim == 2:
        _draw(
            ax,
            DepthPanel(
                array,
                vmin=float(np.nanmin(array)),
                vmax=float(max(np.nanmax(array), np.nanmin(array) + 1e-6)),
                label="",
                mask_nonpositive=False,
            ),
            fig,
        )
    else:
        raise InputError(
            f"panel must be RGB [H, W, 3], a 2-D map or a DepthPanel, got shape {array.shape}"
        )


def save_panels(
    path: str | pathlib.Path,
    panels: list,
    titles: list[str],
    *,
    columns: int = 3,
    panel_width: float = 5.0,
    suptitle: str | None = None,
    dpi: int = 100,
) -> pathlib.Path:
    """Writes a grid of titled panels as a PNG.

    Args:
        path: output file (folders are created).
        panels: each an RGB image uint8 [H, W, 3], a bool mask [H, W], a float map [H, W]
            (own colour range) or a :class:`DepthPanel` (fixed range + colour bar).
        titles: one per panel.
        columns: panels per row.
        panel_width: inches per panel.
        suptitle: optional figure title.
        dpi: resolution.

    Returns:
        The path written.
    """
    if len(panels) != len(titles) or not panels:
        raise InputError(
            f"need one title per panel, got {len(panels)} panels, {len(titles)} titles"
        )
    if columns < 1:
        raise InputError(f"columns must be >= 1, got {columns}")
    # A bare Figure renders with Agg and keeps no global pyplot state (safe in threads and
    # on machines without a display).
    from matplotlib.figure import Figure

    first = panels[0].values if isinstance(panels[0], DepthPanel) else np.asarray(panels[0])
    aspect = first.shape[0] / first.shape[1]
    rows = -(-len(panels) // columns)
    fig = Figure(
        figsize=(panel_width * columns, panel_width * aspect * rows * 1.25 + 0.4),
        layout="constrained",
    )
    axes = fig.subplots(rows, columns, squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, panel, title in zip(axes.flat, panels, titles, strict=False):
        _draw(ax, panel, fig)
        ax.set_title(title, fontsize=9)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
