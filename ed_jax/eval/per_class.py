"""Per-class abs_rel and the embodied prior scored as a row of its own.

Two checks that keep an evaluation from flattering the network:

- **the embodied prior alone**: the embodied depth the network reads, scored with the same
  protocol (crop, depth range, per-image averaging) as the network's prediction. A model
  that does not beat this row has learnt nothing its input did not already hold;
- **per-class abs_rel** (road, sidewalk, building, vegetation, pole, person, car, truck,
  Cityscapes label ids): a mean over the whole image hides a network that makes the road
  worse while it mends the cars.

Per-class abs_rel follows the per-image protocol of :mod:`ed_jax.eval.metrics`: for each
image, abs_rel over the valid pixels of the class; then the mean over the images that have
at least one such pixel. Classes no image contains are ``None`` (JSON null), so every table
has the same eight keys. The labels should be the true ones (the renderer's, a data set's
annotation), not a segmenter's: with a segmenter's, a class's number mixes its pixels with
the segmenter's mistakes.
"""

from __future__ import annotations

import numpy as np

from ed_jax.embodied.label_sets import CITYSCAPES_LABELS
from ed_jax.errors import InputError
from ed_jax.eval import crops
from ed_jax.eval.metrics import MetricAverager
from ed_jax.eval.protocols import EvalProtocol, evaluate_batch, prepare_pair

#: Classes reported per class, in table order.
EVAL_CLASS_NAMES: tuple[str, ...] = (
    "road",
    "sidewalk",
    "building",
    "vegetation",
    "pole",
    "person",
    "car",
    "truck",
)
#: Class name → Cityscapes label id (road 7, sidewalk 8, building 11, vegetation 21, pole 17,
#: person 24, car 26, truck 27).
EVAL_CLASS_IDS: dict[str, int] = {
    name: next(label.label_id for label in CITYSCAPES_LABELS if label.name == name)
    for name in EVAL_CLASS_NAMES
}


class PerClassAverager:
    """Per-image abs_rel of each class, averaged over the images that contain the class.

    Args:
      classes: name → Cityscapes label id (default :data:`EVAL_CLASS_IDS`).
    """

    def __init__(self, classes: dict[str, int] | None = None) -> None:
        self.classes = dict(EVAL_CLASS_IDS if classes is None else classes)
        self._sums = dict.fromkeys(self.classes, 0.0)
        self.counts = dict.fromkeys(self.classes, 0)

    def add(self, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, labels: np.ndarray):
        """Adds one image (arrays of one shape, as :func:`prepare_pair` returns them).

        Args:
          pred: [H, W] metres, clipped to the protocol's range.
          gt: [H, W] metres.
          valid: [H, W] bool, the protocol's valid pixels.
          labels: [H, W] Cityscapes label ids.
        """
        if not (pred.shape == gt.shape == valid.shape == np.shape(labels)):
            raise InputError(
                f"pred, gt, valid and labels must have one shape, got {pred.shape}, "
                f"{gt.shape}, {valid.shape} and {np.shape(labels)}"
            )
        rel = np.abs(gt.astype(np.float64) - pred) / np.where(valid, gt, 1.0)
        scores = {}
        for name, label_id in self.classes.items():
            mask = valid & (labels == label_id)
            scores[name] = float(np.mean(rel[mask])) if mask.any() else None
        self.add_scores(scores)

    def add_scores(self, scores: dict[str, float | None]) -> None:
        """Adds one image given as its per-class abs_rel ({class: value, None where the image
        holds no pixel of it}), e.g. another averager's ``result()`` of that image alone."""
        for name in self.classes:
            if scores[name] is not None:
                self._sums[name] += scores[name]
                self.counts[name] += 1

    def result(self) -> dict[str, float | None]:
        """Class name → mean per-image abs_rel, None for a class no image contained."""
        return {
            name: (self._sums[name] / self.counts[name] if self.counts[name] else None)
            for name in self.classes
        }


def _labels_like(labels: np.ndarray, gt_shape: tuple[int, int]) -> np.ndarray:
    """Labels at the size of the protocol's ground truth (the KB crop for Garg "kb")."""
    labels = np.asarray(labels)
    if labels.shape == gt_shape:
        return labels
    if gt_shape == crops.KB_CROP_HW:
        return crops.kb_crop(labels)
    raise InputError(
        f"labels must have the ground truth's shape, got {labels.shape} and {gt_shape}"
    )


def score_per_class(protocol: EvalProtocol, preds, gts, labels) -> PerClassAverager:
    """Per-class abs_rel of a set of predictions under ``protocol``.

    Args:
      protocol: the protocol (crop, depth range).
      preds: sequence / [N, h, w] predictions, metres (any resolution, as ``evaluate_batch``).
      gts: sequence / [N, H, W] ground truth, metres, 0 = invalid.
      labels: sequence / [N, H, W] Cityscapes label ids at the ground truth's resolution.
    """
    if not (len(preds) == len(gts) == len(labels)):
        raise InputError(
            f"preds, gts and labels must have one length, got {len(preds)}, {len(gts)} "
            f"and {len(labels)}"
        )
    averager = PerClassAverager()
    for pred, gt, lab in zip(preds, gts, labels, strict=True):
        pred, gt, valid = prepare_pair(protocol, pred, gt)
        averager.add(pred, gt, valid, _labels_like(lab, gt.shape))
    return averager


def prior_and_class_scores(protocol: EvalProtocol, preds, embodied, gts, labels=None) -> dict:
    """The embodied prior's row and, with labels, per-class abs_rel of model and prior.

    Args:
      protocol: the protocol the model's own metrics used.
      preds: [N, h, w] the model's predictions, metres.
      embodied: [N, h', w'] the embodied depth the model read, metres (scored as a prediction:
        resized to the ground truth and clipped to the protocol's range, like ``preds``).
      gts: [N, H, W] ground truth, metres, 0 = invalid.
      labels: [N, H, W] true Cityscapes label ids, or None (no per-class keys then).

    Returns:
      {"embodied_prior": {metric: per-image mean}} and, with labels, "per_class" and
      "embodied_prior_per_class" ({class: abs_rel or None}) and "per_class_images"
      ({class: images that contain it}).
    """
    prior: MetricAverager = evaluate_batch(protocol, embodied, gts)
    out: dict = {"embodied_prior": prior.result()}
    if labels is not None:
        model_classes = score_per_class(protocol, preds, gts, labels)
        out["per_class"] = model_classes.result()
        out["embodied_prior_per_class"] = score_per_class(protocol, embodied, gts, labels).result()
        out["per_class_images"] = dict(model_classes.counts)
    return out
