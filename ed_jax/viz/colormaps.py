"""Depth and error colour maps as uint8 RGB images (for PNGs, TensorBoard, figures)."""

from __future__ import annotations

import functools

import numpy as np

from ed_jax.errors import InputError

DEFAULT_DEPTH_CMAP = "turbo_r"  # near = red, far = blue
DEFAULT_ERROR_CMAP = "coolwarm"  # too near = blue, too far = red


@functools.lru_cache(maxsize=16)
def colormap_table(name: str, size: int = 256) -> np.ndarray:
    """uint8 [size, 3] RGB lookup table of a matplotlib colour map."""
    import matplotlib

    try:
        cmap = matplotlib.colormaps[name]
    except KeyError:
        raise InputError(f"cmap must be a matplotlib colour map name, got {name!r}") from None
    return (cmap(np.linspace(0.0, 1.0, size))[:, :3] * 255).round().astype(np.uint8)


def colorize(
    values: np.ndarray,
    vmin: float,
    vmax: float,
    *,
    cmap: str,
    valid: np.ndarray | None = None,
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """uint8 RGB [..., 3] of ``values`` [...] mapped linearly from [vmin, vmax] (clipped).

    Pixels outside ``valid`` (default: finite values) get ``invalid_color``.
    """
    values = np.asarray(values, np.float64)
    if not (np.isfinite(vmin) and np.isfinite(vmax) and vmax > vmin):
        raise InputError(f"vmin < vmax must be finite, got vmin={vmin}, vmax={vmax}")
    table = colormap_table(cmap)
    valid = (
        np.isfinite(values) if valid is None else (np.asarray(valid, bool) & np.isfinite(values))
    )
    scaled = np.clip((np.nan_to_num(values) - vmin) / (vmax - vmin), 0.0, 1.0)
    rgb = table[(scaled * (len(table) - 1)).round().astype(np.int64)]
    rgb[~valid] = invalid_color
    return rgb


def colorize_depth(
    depth: np.ndarray,
    max_depth: float = 80.0,
    *,
    min_depth: float = 0.0,
    cmap: str = DEFAULT_DEPTH_CMAP,
    invalid_color: tuple[int, int, int] = (0, 0, 0),
) -> np.ndarray:
    """uint8 RGB [H, W, 3] of a depth map [H, W] in metres; depth <= 0 (invalid) is black.

    Args:
        depth: metres, 0 = invalid.
        max_depth: depth at the far end of the colour map, metres.
        min_depth: depth at the near end, metres.
        cmap: matplotlib colour map name (default: near red, far blue).
        invalid_color: RGB of invalid pixels.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must have shape [H, W], got {depth.shape}")
    return colorize(
        depth, min_depth, max_depth, cmap=cmap, valid=depth > 0, invalid_color=invalid_color
    )


def colorize_relative_error(
    relative_error: np.ndarray,
    limit: float = 0.2,
    *,
    cmap: str = DEFAULT_ERROR_CMAP,
    invalid_color: tuple[int, int, int] = (255, 255, 255),
) -> np.ndarray:
    """uint8 RGB of signed relative errors (d - gt) / gt in [-limit, limit]; NaN = no sample."""
    if not limit > 0:
        raise InputError(f"limit must be > 0, got {limit}")
    return colorize(relative_error, -limit, limit, cmap=cmap, invalid_color=invalid_color)
