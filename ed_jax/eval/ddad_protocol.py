"""DDAD evaluation: per camera and pooled, per-image averaging.

The standard DDAD depth protocol (PackNet-SfM / vidar, repeated by the paper's Table 2):
cameras CAMERA_01, 05, 06 and 09; ground truth is the LiDAR projected at full resolution
(1216×1936) with the self-occlusion masks applied; the prediction (e.g. 384×640) is
resized bilinearly to the ground truth's resolution; depth range (1e-3, 200] m; no crop;
metrics per image, then averaged over the images of each camera ("per_camera") and over
all images of all cameras ("pooled"; with the same number of frames per camera this is
also the mean of the per-camera numbers).

Alignment, clipping and the valid range come from :data:`ed_jax.eval.protocols.DDAD`
and the formulas from :mod:`ed_jax.eval.metrics`; this module only adds the grouping.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import numpy as np

from ed_jax.errors import InputError
from ed_jax.eval.metrics import MetricAverager, compute_depth_metrics
from ed_jax.eval.protocols import DDAD, EvalProtocol, prepare_pair

#: The four cameras of the DDAD depth benchmark.
DDAD_CAMERAS: tuple[str, ...] = ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09")

MetricsFn = Callable[[np.ndarray, np.ndarray], Mapping[str, float]]


class DdadEvaluator:
    """Accumulates per-image DDAD metrics grouped by camera.

    Args:
      protocol: alignment and depth range; :data:`ed_jax.eval.protocols.DDAD` by default.
      metrics_fn: ``(pred[N], gt[N]) -> {name: value}`` on the valid pixels of one image;
        :func:`ed_jax.eval.metrics.compute_depth_metrics` by default.

    Example:
      >>> evaluator = DdadEvaluator()
      >>> evaluator.add("CAMERA_01", prediction_384x640, gt_1216x1936, valid_mask=mask)
      >>> evaluator.result()["pooled"]["abs_rel"]
    """

    def __init__(
        self, protocol: EvalProtocol = DDAD, metrics_fn: MetricsFn = compute_depth_metrics
    ):
        self.protocol = protocol
        self.metrics_fn = metrics_fn
        self._per_camera: dict[str, MetricAverager] = {}
        self._pooled = MetricAverager()
        self.skipped = 0

    def add(self, camera: str, pred, gt, *, valid_mask=None) -> dict[str, float] | None:
        """Evaluates one image.

        Args:
          camera: camera name, e.g. "CAMERA_01".
          pred: [h, w] predicted depth, metres (any resolution).
          gt: [H, W] ground-truth depth, metres, 0 = no LiDAR point.
          valid_mask: optional bool [H, W], False where pixels must be ignored (the
            self-occlusion mask, if not applied to gt already).

        Returns:
          This image's metrics, or None when it has no valid pixel (counted in ``skipped``).
        """
        if not isinstance(camera, str) or not camera:
            raise InputError(f"camera must be a non-empty string, got {camera!r}")
        gt = np.asarray(gt, np.float32)
        if valid_mask is not None:
            valid_mask = np.asarray(valid_mask, bool)
            if valid_mask.shape != gt.shape:
                raise InputError(f"valid_mask must have shape {gt.shape}, got {valid_mask.shape}")
            gt = np.where(valid_mask, gt, 0.0)
        pred, gt, valid = prepare_pair(self.protocol, pred, gt)
        if not valid.any():
            self.skipped += 1
            return None
        metrics = dict(self.metrics_fn(pred[valid], gt[valid]))
        self._per_camera.setdefault(camera, MetricAverager()).add(metrics)
        self._pooled.add(metrics)
        return metrics

    def result(self) -> dict:
        """``{"protocol", "per_camera": {camera: metrics + count}, "pooled": metrics + count}``.

        Raises:
          ValueError: if no image with ground truth was added.
        """
        per_camera = {
            camera: {**averager.result(), "count": averager.count}
            for camera, averager in sorted(self._per_camera.items())
        }
        pooled = {**self._pooled.result(), "count": self._pooled.count}
        return {
            "protocol": self.protocol.describe(),
            "per_camera": per_camera,
            "pooled": pooled,
            "skipped": self.skipped,
        }


def evaluate_ddad(
    items: Iterable[tuple], *, protocol: EvalProtocol = DDAD, metrics_fn: MetricsFn | None = None
) -> dict:
    """Evaluates ``(camera, pred, gt)`` or ``(camera, pred, gt, valid_mask)`` tuples.

    Returns:
      :meth:`DdadEvaluator.result`.
    """
    evaluator = DdadEvaluator(protocol, metrics_fn or compute_depth_metrics)
    for item in items:
        if len(item) not in (3, 4):
            raise InputError(f"items must be (camera, pred, gt[, valid_mask]), got {len(item)}")
        camera, pred, gt, *mask = item
        evaluator.add(camera, pred, gt, valid_mask=mask[0] if mask else None)
    return evaluator.result()
