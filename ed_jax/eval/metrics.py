"""Standard monocular-depth error metrics (Eigen et al. 2014), per image.

Every formula here follows the evaluation code shared by BTS, NeWCRFs and
WorDepth (``compute_errors``), so numbers are comparable with published tables:

- abs_rel  = mean(|gt - pred| / gt)
- sq_rel   = mean((gt - pred)^2 / gt)
- rmse     = sqrt(mean((gt - pred)^2))                       (metres)
- rmse_log = sqrt(mean((log gt - log pred)^2))
- log10    = mean(|log10 gt - log10 pred|)
- silog    = 100 * sqrt(mean(d^2) - mean(d)^2),  d = log pred - log gt
- d1, d2, d3 = fraction of pixels with max(gt/pred, pred/gt) < 1.25, 1.25^2, 1.25^3

Metrics are computed per image on the valid pixels and averaged over images
(:class:`MetricAverager`), never pooled over all pixels of a data set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from ed_jax.errors import InputError

#: Names in the order of published KITTI tables (lower is better, then higher).
METRIC_NAMES: tuple[str, ...] = (
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "log10",
    "silog",
    "d1",
    "d2",
    "d3",
)

#: Metrics where a larger value is better (the δ thresholds).
HIGHER_IS_BETTER: frozenset[str] = frozenset({"d1", "d2", "d3"})


def compute_depth_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Error metrics between matching valid depth samples of one image.

    Args:
      pred: [N] predicted depth in metres, > 0 (clip before calling).
      gt: [N] ground-truth depth in metres, > 0 (already masked to the valid range).

    Returns:
      Dict with every name in :data:`METRIC_NAMES` (floats; δ as fractions in [0, 1]).

    Raises:
      ValueError: if the shapes differ, no samples are given, or any value is <= 0 or
        not finite.
    """
    pred = np.asarray(pred, dtype=np.float64).reshape(-1)
    gt = np.asarray(gt, dtype=np.float64).reshape(-1)
    if pred.shape != gt.shape:
        raise InputError(
            f"pred and gt must have the same number of samples, got {pred.shape} and {gt.shape}"
        )
    if pred.size == 0:
        raise InputError("gt has no valid samples (size 0); mask images without ground truth out")
    if not (np.all(np.isfinite(pred)) and np.all(pred > 0)):
        raise InputError(f"pred must be finite and > 0, got min {pred.min()} max {pred.max()}")
    if not (np.all(np.isfinite(gt)) and np.all(gt > 0)):
        raise InputError(f"gt must be finite and > 0, got min {gt.min()} max {gt.max()}")

    ratio = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    log_diff = np.log(pred) - np.log(gt)
    # The variance under the square root can be a tiny negative number by rounding.
    silog_var = max(float(np.mean(log_diff**2) - np.mean(log_diff) ** 2), 0.0)
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(log_diff**2))),
        "log10": float(np.mean(np.abs(np.log10(gt) - np.log10(pred)))),
        "silog": 100.0 * math.sqrt(silog_var),
        "d1": float(np.mean(ratio < 1.25)),
        "d2": float(np.mean(ratio < 1.25**2)),
        "d3": float(np.mean(ratio < 1.25**3)),
    }


class MetricAverager:
    """Per-image averaging of metric dicts (the protocol of every KITTI table).

    Example:
      >>> avg = MetricAverager()
      >>> avg.add({"abs_rel": 0.1}); avg.add({"abs_rel": 0.3})
      >>> avg.result()["abs_rel"]
      0.2
    """

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self.count = 0

    def add(self, metrics: Mapping[str, float]) -> None:
        """Adds one image's metrics; every image must report the same names."""
        if self.count and set(metrics) != set(self._sums):
            raise InputError(f"metrics names changed: {sorted(metrics)} vs {sorted(self._sums)}")
        for name, value in metrics.items():
            self._sums[name] = self._sums.get(name, 0.0) + float(value)
        self.count += 1

    def result(self) -> dict[str, float]:
        """Mean of each metric over the images added so far.

        Raises:
          ValueError: if no image was added.
        """
        if self.count == 0:
            raise InputError("no images were evaluated (count 0)")
        return {name: total / self.count for name, total in self._sums.items()}
