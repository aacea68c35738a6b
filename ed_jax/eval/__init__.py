"""Evaluation: Eigen metrics per image, Garg/Eigen crops (both Garg variants), protocols.

Typical use::

    from ed_jax.eval import KITTI_GARG_FULL, evaluate_batch
    averager = evaluate_batch(KITTI_GARG_FULL, predictions, ground_truth)
    averager.result()  # {"abs_rel": ..., ..., "d3": ...}, averaged over images
"""

from ed_jax.eval.crops import eigen_crop_mask, garg_crop_mask, kb_crop, uncrop_kb
from ed_jax.eval.metrics import METRIC_NAMES, MetricAverager, compute_depth_metrics
from ed_jax.eval.protocols import (
    DDAD,
    KITTI_EIGEN,
    KITTI_GARG_FULL,
    KITTI_GARG_KB,
    PROTOCOLS,
    SYNTHETIC,
    EvalProtocol,
    evaluate_batch,
    evaluate_image,
    get_protocol,
    prepare_pair,
    resize_depth,
)

__all__ = [
    "DDAD",
    "KITTI_EIGEN",
    "KITTI_GARG_FULL",
    "KITTI_GARG_KB",
    "METRIC_NAMES",
    "PROTOCOLS",
    "SYNTHETIC",
    "EvalProtocol",
    "MetricAverager",
    "compute_depth_metrics",
    "eigen_crop_mask",
    "evaluate_batch",
    "evaluate_image",
    "garg_crop_mask",
    "get_protocol",
    "kb_crop",
    "prepare_pair",
    "resize_depth",
    "uncrop_kb",
]
