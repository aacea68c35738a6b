"""Evaluation protocols: depth range, crop, Garg variant and resizing, by data set.

A protocol turns one (prediction, ground truth) pair into the metric dict of
:func:`ed_jax.eval.metrics.compute_depth_metrics`, following the reference
evaluation code (BTS / NeWCRFs / WorDepth ``online_eval``):

1. the prediction is brought to the ground truth's resolution (pasted back into
   the full frame when it covers exactly the KB crop, otherwise resized
   bilinearly; resizing does not change z-depth values);
2. it is clipped to [min_depth, max_depth] (NaN → min, inf → max);
3. valid pixels are min_depth < gt < max_depth inside the crop;
4. metrics are computed per image and averaged over images by the caller.

The protocol's :meth:`EvalProtocol.describe` is written next to every result,
so a number always says which crop and Garg variant it used.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.eval import crops
from ed_jax.eval.metrics import MetricAverager, compute_depth_metrics


@dataclasses.dataclass(frozen=True, kw_only=True)
class EvalProtocol:
    """How predictions are compared with ground truth on one data set.

    Attributes:
      name: identifier written into result files.
      min_depth: metres; ground truth <= this is ignored, predictions clipped up to it.
      max_depth: metres; ground truth >= this is ignored, predictions clipped down to it.
      crop: "none", "garg" or "eigen".
      garg_variant: "full" (crop fractions on the full-resolution ground truth) or "kb"
        (ground truth first cut to the 352×1216 KB crop). Only read when crop != "none".
    """

    name: str
    min_depth: float
    max_depth: float
    crop: str = "none"
    garg_variant: str = "full"

    def __post_init__(self):
        if not (0.0 <= self.min_depth < self.max_depth):
            raise InputError(
                f"need 0 <= min_depth < max_depth, got min_depth={self.min_depth} "
                f"max_depth={self.max_depth}"
            )
        if self.crop not in crops.CROP_NAMES:
            raise InputError(f"crop must be one of {crops.CROP_NAMES}, got {self.crop!r}")
        if self.garg_variant not in crops.GARG_VARIANTS:
            raise InputError(
                f"garg_variant must be one of {crops.GARG_VARIANTS}, got {self.garg_variant!r}"
            )

    def describe(self) -> dict:
        """JSON-ready description recorded with every metric table."""
        return dataclasses.asdict(self)


#: KITTI Eigen split, Garg crop on the full-resolution ground truth (BTS/WorDepth default).
KITTI_GARG_FULL = EvalProtocol(
    name="kitti_eigen_garg_full", min_depth=1e-3, max_depth=80.0, crop="garg", garg_variant="full"
)
#: KITTI Eigen split, Garg crop applied to the 352×1216 KB crop of the ground truth.
KITTI_GARG_KB = EvalProtocol(
    name="kitti_eigen_garg_kb", min_depth=1e-3, max_depth=80.0, crop="garg", garg_variant="kb"
)
#: KITTI Eigen split with the Eigen crop.
KITTI_EIGEN = EvalProtocol(
    name="kitti_eigen_eigen_crop", min_depth=1e-3, max_depth=80.0, crop="eigen", garg_variant="full"
)
#: DDAD: depth (1e-3, 200], prediction resized to the ground truth, no crop.
DDAD = EvalProtocol(name="ddad", min_depth=1e-3, max_depth=200.0, crop="none")
#: The built-in synthetic roads: dense exact ground truth, KITTI's range, no crop.
SYNTHETIC = EvalProtocol(name="synthetic_roads", min_depth=1e-3, max_depth=80.0, crop="none")

PROTOCOLS: dict[str, EvalProtocol] = {
    p.name: p for p in (KITTI_GARG_FULL, KITTI_GARG_KB, KITTI_EIGEN, DDAD, SYNTHETIC)
}


def get_protocol(name: str) -> EvalProtocol:
    """Protocol by name (see :data:`PROTOCOLS`)."""
    if name not in PROTOCOLS:
        raise InputError(f"protocol must be one of {sorted(PROTOCOLS)}, got {name!r}")
    return PROTOCOLS[name]


def resize_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a [h, w] depth map to [height, width] (values unchanged in scale).

    Uses OpenCV's half-pixel-centre convention (same as PyTorch
    ``interpolate(..., align_corners=False)``).
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise InputError(f"depth must be [H, W], got shape {depth.shape}")
    if depth.shape == (height, width):
        return depth
    return cv2.resize(depth, (int(width), int(height)), interpolation=cv2.INTER_LINEAR)


def prepare_pair(
    protocol: EvalProtocol, pred: np.ndarray, gt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aligns prediction and ground truth and returns (pred, gt, valid) per the protocol.

    Args:
      protocol: the protocol.
      pred: [h, w] predicted depth in metres (any resolution).
      gt: [H, W] ground-truth depth in metres, 0 = invalid.

    Returns:
      (pred [H', W'] clipped, gt [H', W'], valid [H', W'] bool) where H', W' is the
      ground truth's size, or the KB crop size for the "kb" Garg variant.
    """
    pred = np.asarray(pred, dtype=np.float32)
    gt = np.asarray(gt, dtype=np.float32)
    if pred.ndim != 2 or gt.ndim != 2:
        raise InputError(f"pred and gt must be [H, W], got {pred.shape} and {gt.shape}")
    use_kb = protocol.crop != "none" and protocol.garg_variant == "kb"
    if use_kb and gt.shape != crops.KB_CROP_HW:
        # The prediction either covers the KB crop already or the whole frame.
        if pred.shape != crops.KB_CROP_HW:
            pred = crops.kb_crop(resize_depth(pred, *gt.shape))
        gt = crops.kb_crop(gt)
    elif pred.shape == crops.KB_CROP_HW and gt.shape != crops.KB_CROP_HW:
        pred = crops.uncrop_kb(pred, gt.shape)
    else:
        pred = resize_depth(pred, *gt.shape)

    pred = np.where(np.isnan(pred), protocol.min_depth, pred)
    pred = np.clip(pred, protocol.min_depth, protocol.max_depth)  # also maps ±inf
    valid = (gt > protocol.min_depth) & (gt < protocol.max_depth)
    valid &= crops.crop_mask(protocol.crop, *gt.shape)
    return pred, gt, valid


def evaluate_image(protocol: EvalProtocol, pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Metrics of one image under ``protocol``.

    Raises:
      ValueError: if the image has no valid ground-truth pixel (callers skip such
        images, as the reference evaluation does for the 45 Eigen frames without GT).
    """
    pred, gt, valid = prepare_pair(protocol, pred, gt)
    return compute_depth_metrics(pred[valid], gt[valid])


def evaluate_batch(
    protocol: EvalProtocol,
    preds,
    gts,
    averager: MetricAverager | None = None,
) -> MetricAverager:
    """Adds each image of a batch to a per-image averager (images without GT are skipped).

    Args:
      protocol: the protocol.
      preds: sequence or [B, h, w] array of predictions (metres).
      gts: sequence or [B, H, W] array of ground truth (metres, 0 = invalid).
      averager: accumulates across calls; a new one when None.

    Returns:
      The averager; ``averager.result()`` gives the per-image means.
    """
    averager = averager if averager is not None else MetricAverager()
    if len(preds) != len(gts):
        raise InputError(
            f"preds and gts must have the same length, got {len(preds)} and {len(gts)}"
        )
    for pred, gt in zip(preds, gts, strict=True):
        pred, gt, valid = prepare_pair(protocol, pred, gt)
        if not valid.any():
            continue
        averager.add(compute_depth_metrics(pred[valid], gt[valid]))
    return averager
