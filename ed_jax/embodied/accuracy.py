"""Accuracy of an embodied depth stage against LiDAR: the paper's Tables 2-4 numbers.

For the pixels where both the ground truth (0 < gt <= max_depth) and the stage value (> 0) are
valid: ``within_5`` / ``within_10`` are the fractions with |d - gt| / gt below 5 % / 10 %,
``abs_rel`` = mean |d - gt| / gt, ``rmse`` = sqrt(mean (d - gt)^2) metres. Pooling adds
the sums of several frames, so every pixel weighs the same (the paper's convention), unlike
the per-image averages of the depth-estimation benchmarks (``ed_jax.eval.metrics``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ed_jax.errors import InputError


@dataclasses.dataclass
class ErrorSums:
    """Running sums over pixels; ``+`` pools two of them."""

    pixels: int = 0
    within_5: int = 0
    within_10: int = 0
    abs_rel: float = 0.0
    squared: float = 0.0

    def __add__(self, other: ErrorSums) -> ErrorSums:
        return ErrorSums(
            self.pixels + other.pixels,
            self.within_5 + other.within_5,
            self.within_10 + other.within_10,
            self.abs_rel + other.abs_rel,
            self.squared + other.squared,
        )

    def summary(self) -> dict:
        """{"pixels", "within_5", "within_10", "abs_rel", "rmse"}; NaN-free (None if empty)."""
        if self.pixels == 0:
            return {"pixels": 0, "within_5": None, "within_10": None, "abs_rel": None, "rmse": None}
        return {
            "pixels": self.pixels,
            "within_5": self.within_5 / self.pixels,
            "within_10": self.within_10 / self.pixels,
            "abs_rel": self.abs_rel / self.pixels,
            "rmse": math.sqrt(self.squared / self.pixels),
        }


def error_sums(depth: np.ndarray, gt: np.ndarray, *, max_depth: float = 80.0) -> ErrorSums:
    """Sums of one frame's stage ``depth`` [H, W] against ``gt`` [H, W] (metres, 0 = none)."""
    depth = np.asarray(depth, np.float64)
    gt = np.asarray(gt, np.float64)
    if depth.shape != gt.shape:
        raise InputError(f"depth {depth.shape} and gt {gt.shape} must have one shape")
    valid = (gt > 0) & (gt <= max_depth) & (depth > 0) & np.isfinite(depth)
    d, g = depth[valid], gt[valid]
    relative = np.abs(d - g) / g
    return ErrorSums(
        pixels=int(valid.sum()),
        within_5=int((relative < 0.05).sum()),
        within_10=int((relative < 0.10).sum()),
        abs_rel=float(relative.sum()),
        squared=float(((d - g) ** 2).sum()),
    )


def relative_errors(depth: np.ndarray, gt: np.ndarray, *, max_depth: float = 80.0) -> np.ndarray:
    """Signed relative error (d - gt) / gt [H, W] where both are valid, NaN elsewhere."""
    depth = np.asarray(depth, np.float64)
    gt = np.asarray(gt, np.float64)
    valid = (gt > 0) & (gt <= max_depth) & (depth > 0)
    out = np.full(depth.shape, np.nan)
    out[valid] = (depth[valid] - gt[valid]) / gt[valid]
    return out
