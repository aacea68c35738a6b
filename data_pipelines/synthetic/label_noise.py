"""Labels as a real segmenter gives them: a noise model fitted to ESPNetv2 on real KITTI frames.

The synthetic renderer knows every pixel's class exactly; a camera-only system sees the output
of a segmenter instead. The labels that feed the synthetic embodied depth, captions and depth
sentences are therefore the renderer's labels passed through `apply_label_noise`, a two-part
model of what the shipped ESPNetv2 (``ed_jax.embodied.segmenter``, bundled ``espnetv2``) does on
the KITTI semantics frames:

* **boundary error**: class boundaries move by a smooth random displacement field (every label
  is read ``sigma`` pixels away, in a direction that changes slowly over the image), so errors
  form coherent bands along the boundaries and thin objects (poles, far people) erode, as with
  a real network's blurred logits;
* **region confusions**: a whole connected region of one class is given another class
  (sidewalk read as road, terrain as vegetation, truck as car ...) with the per-class rate the
  segmenter confuses them away from boundaries;
* **missed objects**: a whole connected region of an object class (pole, person, car ...)
  takes the labels around it, with the class's rate of objects the segmenter misses (ESPNetv2
  finds less than half of 93 % of the KITTI poles, but of few car pixels).

All three are fitted by ``experiments/calibrate_synthetic_prior.py`` (ESPNetv2's predictions
against the KITTI semantics ground truth); `ESPNETV2_LABEL_NOISE` holds the fitted values, with
the command that refits them. Objects of the noisy labels are their connected components
(there are no instance ids on real data).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.experiment.config import LABEL_NOISE_MODES  # noqa: F401 (re-exported: defined once there)

#: Cityscapes label ids that the segmenter predicts and Cityscapes scores (its 19 train
#: classes); ground-truth pixels of other ids (void, ground, parking ...) are not scored.
EVALUATED_LABELS = (7, 8, 11, 12, 13, 17, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 31, 32, 33)

#: Boundary band half-width, as a fraction of the image width: errors nearer than this to a
#: true class boundary count as boundary errors, the rest as region confusions (about 19 px
#: at KITTI's 1242 px width).
BAND_FRACTION = 0.015

#: Correlation length of the displacement field, as a fraction of the image width (a fixed
#: choice, not fitted: it sets how far along a boundary its error keeps one direction).
DISPLACEMENT_CORRELATION = 1.0 / 16.0

#: Confusions rarer than this (fraction of a class's pixels) are left out of the model: they
#: are speckle (a few pixels of a person on a sidewalk), not a region read as another class.
MIN_CONFUSION_RATE = 0.03

#: Classes with fewer pixels than this beyond the band (over all fitted frames) get no
#: confusions: their rates would rest on a few hundred pixels of one object.
MIN_CLASS_PIXELS = 1000


@dataclasses.dataclass(frozen=True, kw_only=True)
class LabelNoiseModel:
    """Parameters of `apply_label_noise`.

    Attributes:
      boundary_sigma: standard deviation of each component of the boundary displacement, as a
        fraction of the image width.
      confusions: (true label, predicted label, rate) triples: a connected region of the true
        class becomes the predicted class with that probability.
      misses: (label, rate) pairs: a connected region of that (object) class is missed, i.e.
        takes the labels around it, with that probability.
    """

    boundary_sigma: float
    confusions: tuple[tuple[int, int, float], ...] = ()
    misses: tuple[tuple[int, float], ...] = ()

    def __post_init__(self):
        if not 0.0 <= self.boundary_sigma < 0.2:
            raise InputError(f"boundary_sigma must be in [0, 0.2), got {self.boundary_sigma}")
        by_class: dict[int, float] = {}
        for true, predicted, rate in self.confusions:
            if not 0.0 <= rate <= 1.0 or true == predicted:
                raise InputError(
                    f"confusions must be (true, other label, rate in [0, 1]), got "
                    f"{(true, predicted, rate)}"
                )
            by_class[true] = by_class.get(true, 0.0) + rate
        if any(total > 1.0 + 1e-6 for total in by_class.values()):
            raise InputError(f"confusion rates of one class must sum to <= 1, got {by_class}")
        for label, rate in self.misses:
            if not 0.0 <= rate <= 1.0:
                raise InputError(f"misses must be (label, rate in [0, 1]), got {(label, rate)}")


# Fitted by
#   python -m experiments.calibrate_synthetic_prior --kitti-root ../shared/data/kitti_samples
# (ESPNetv2's predictions in kitti_samples/labels_espnetv2 against the 5 KITTI semantics frames:
# boundary error 0.00474 wrong pixels per edge per image width, 19.7 % of the scored pixels
# wrong; sigma matched on 32 synthetic `val` label maps at 96×320, 0.63 px there, 2.4 px at
# KITTI's width; it moves with the scenes: 0.00235 before the calibrated camera ranges).
# The confusions and misses of the weak classes rest on few pixels (wall 1.4k, fence 1.6k,
# traffic sign 2.8k, truck 2.2k beyond the band): one object or two of each in these frames.
ESPNETV2_LABEL_NOISE = LabelNoiseModel(
    boundary_sigma=0.00197,
    # pole, traffic light, person, car, bus: share of their area in objects ESPNetv2 misses.
    misses=((17, 0.743), (19, 0.849), (24, 0.59), (26, 0.008), (28, 1.0)),
    confusions=(
        (8, 7, 0.346),  # sidewalk -> road
        (12, 11, 0.709),  # wall -> building
        (12, 13, 0.186),  # wall -> fence
        (13, 11, 0.814),  # fence -> building
        (13, 20, 0.127),  # fence -> traffic sign
        (20, 11, 0.48),  # traffic sign -> building
        (20, 21, 0.215),  # traffic sign -> vegetation
        (21, 11, 0.141),  # vegetation -> building
        (22, 7, 0.085),  # terrain -> road
        (22, 21, 0.344),  # terrain -> vegetation
        (25, 24, 0.977),  # rider -> person
        (27, 26, 0.466),  # truck -> car
        (27, 28, 0.534),  # truck -> bus
    ),
)


def displacement_field(
    shape: tuple[int, int], sigma_px: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random 2-D displacement of every pixel (the boundary error).

    White noise on a coarse grid (one node per `DISPLACEMENT_CORRELATION` of the width),
    upsampled bicubically and scaled to the standard deviation ``sigma_px``.

    Returns:
      (dx, dy): float32 [H, W] pixels each.
    """
    height, width = shape
    step = max(width * DISPLACEMENT_CORRELATION, 2.0)
    grid = (int(np.ceil(height / step)) + 2, int(np.ceil(width / step)) + 2)
    fields = []
    for _ in range(2):
        coarse = rng.standard_normal(grid).astype(np.float32)
        fine = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
        fine *= sigma_px / max(float(fine.std()), 1e-6)
        fields.append(fine)
    return fields[0], fields[1]


def displace_labels(labels: np.ndarray, sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    """``labels`` read through `displacement_field` (nearest label, edges replicated)."""
    if sigma_px <= 0:
        return labels.copy()
    height, width = labels.shape
    dx, dy = displacement_field((height, width), sigma_px, rng)
    columns, rows = np.meshgrid(
        np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)
    )
    return cv2.remap(
        labels,
        columns + dx,
        rows + dy,
        interpolation=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_REPLICATE,
    )


def confuse_regions(
    labels: np.ndarray, confusions: Sequence[tuple[int, int, float]], rng: np.random.Generator
) -> np.ndarray:
    """Relabels whole connected regions (8-connected, per class) by the confusion rates.

    Each region of a class with confusions draws one uniform number; the cumulative rates of
    its class decide which other class, if any, it becomes. Regions are visited in a fixed
    order (class, then component index), so the result depends only on the generator's state.
    """
    out = labels.copy()
    by_class: dict[int, list[tuple[int, float]]] = {}
    for true, predicted, rate in confusions:
        by_class.setdefault(int(true), []).append((int(predicted), float(rate)))
    for true in sorted(by_class):
        mask = labels == true
        if not mask.any():
            continue
        count, components = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        targets = by_class[true]
        bounds = np.cumsum([rate for _, rate in targets])
        for component, draw in zip(range(1, count), rng.random(count - 1), strict=True):
            hit = int(np.searchsorted(bounds, draw, side="right"))
            if hit < len(targets):
                out[components == component] = targets[hit][0]
    return out


def miss_regions(
    labels: np.ndarray, misses: Sequence[tuple[int, float]], rng: np.random.Generator
) -> np.ndarray:
    """Erases whole connected regions (8-connected, per class) by the miss rates: a missed
    region takes the label of the nearest pixel outside it (what the segmenter sees there).

    Regions are visited in a fixed order (class, then component index), one draw each.
    """
    erase = np.zeros(labels.shape, bool)
    for label, rate in sorted((int(c), float(r)) for c, r in misses):
        mask = labels == label
        if not mask.any():
            continue
        count, components = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        missed = np.flatnonzero(rng.random(count - 1) < rate) + 1
        erase |= np.isin(components, missed)
    if not erase.any() or erase.all():
        return labels.copy()
    # Index of the nearest kept pixel of every pixel (cv2 labels each zero pixel).
    _, nearest = cv2.distanceTransformWithLabels(
        erase.astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL
    )
    kept = labels[~erase]
    # DIST_LABEL_PIXEL numbers the zero pixels 1.. in row-major order, as labels[~erase] is.
    out = labels.copy()
    out[erase] = kept[nearest[erase] - 1]
    return out


def apply_label_noise(
    labels: np.ndarray, rng: np.random.Generator, model: LabelNoiseModel = None
) -> np.ndarray:
    """What the segmenter would have predicted for a scene whose true labels are ``labels``.

    Args:
      labels: uint8 [H, W] Cityscapes label ids (the renderer's truth).
      rng: the example's generator (the noise is a deterministic function of its state).
      model: noise parameters (default `ESPNETV2_LABEL_NOISE`).

    Returns:
      uint8 [H, W] noisy label ids.
    """
    model = ESPNETV2_LABEL_NOISE if model is None else model
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise InputError(f"labels must be uint8 [H, W], got {labels.dtype} {labels.shape}")
    # Misses are drawn on the true objects (a truck read as a bus is not then missed as a
    # bus), confusions on what is left, and then every boundary moves: a segmenter's confused
    # region has blurred boundaries like any other.
    found = miss_regions(labels, model.misses, rng)
    confused = confuse_regions(found, model.confusions, rng)
    return displace_labels(confused, model.boundary_sigma * labels.shape[1], rng)


# --- fitting -------------------------------------------------------------------------------


def class_boundaries(labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Pixels next to another class (4-neighbourhood) and the number of differing pixel edges.

    Returns:
      (bool [H, W] boundary pixels, number of horizontal + vertical edges between classes).
    """
    labels = np.asarray(labels)
    horizontal = labels[:, 1:] != labels[:, :-1]
    vertical = labels[1:, :] != labels[:-1, :]
    boundary = np.zeros(labels.shape, bool)
    boundary[:, 1:] |= horizontal
    boundary[:, :-1] |= horizontal
    boundary[1:, :] |= vertical
    boundary[:-1, :] |= vertical
    return boundary, int(horizontal.sum() + vertical.sum())


def boundary_distance(labels: np.ndarray) -> np.ndarray:
    """float32 [H, W] pixel distance to the nearest class boundary pixel."""
    boundary, _ = class_boundaries(labels)
    return cv2.distanceTransform((~boundary).astype(np.uint8), cv2.DIST_L2, 5)


@dataclasses.dataclass(frozen=True)
class LabelErrorStatistics:
    """Errors of predicted labels against true ones, pooled over images.

    Attributes:
      band_error_per_edge: wrong pixels within the boundary band per differing pixel edge of
        the truth, divided by the image width (resolution-free: a displacement of a fixed
        fraction of the width gives the same value at any size).
      confusion: {(true, predicted): pixels} beyond the band (region errors).
      class_pixels: {true: pixels} beyond the band.
      error_fraction: fraction of scored pixels that are wrong.
    """

    band_error_per_edge: float
    confusion: dict
    class_pixels: dict
    error_fraction: float

    def confusion_rates(
        self, *, min_rate: float = MIN_CONFUSION_RATE, min_pixels: int = MIN_CLASS_PIXELS
    ) -> tuple:
        """(true, predicted, rate) of every confusion at least ``min_rate``, sorted, of the
        true classes with at least ``min_pixels`` pixels beyond the band."""
        rates = []
        for (true, predicted), count in sorted(self.confusion.items()):
            pixels = self.class_pixels.get(true, 0)
            rate = count / max(pixels, 1)
            if true != predicted and rate >= min_rate and pixels >= min_pixels:
                rates.append((int(true), int(predicted), round(float(rate), 3)))
        return tuple(rates)


def label_error_statistics(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    scored_labels: Sequence[int] = EVALUATED_LABELS,
) -> LabelErrorStatistics:
    """`LabelErrorStatistics` of (truth, prediction) label-map pairs of one shape each.

    Pixels whose true label is not in ``scored_labels`` are not scored (Cityscapes' void).
    """
    scored_set = np.zeros(256, bool)
    scored_set[list(scored_labels)] = True
    band_errors = edges = wrong = scored_total = 0.0
    confusion: dict = {}
    class_pixels: dict = {}
    for truth, predicted in pairs:
        truth, predicted = np.asarray(truth), np.asarray(predicted)
        if truth.shape != predicted.shape:
            raise InputError(
                f"truth and prediction shapes differ: {truth.shape} vs {predicted.shape}"
            )
        width = truth.shape[1]
        scored = scored_set[truth]
        error = scored & (truth != predicted)
        near = boundary_distance(truth) <= BAND_FRACTION * width
        _, edge_count = class_boundaries(truth)
        band_errors += (error & near).sum() / width
        edges += edge_count
        wrong += error.sum()
        scored_total += scored.sum()
        far = scored & ~near
        pairs_far = truth[far].astype(np.int64) * 256 + predicted[far]
        for code, count in zip(*np.unique(pairs_far, return_counts=True), strict=True):
            key = (int(code // 256), int(code % 256))
            confusion[key] = confusion.get(key, 0) + int(count)
            class_pixels[key[0]] = class_pixels.get(key[0], 0) + int(count)
    return LabelErrorStatistics(
        band_error_per_edge=float(band_errors / max(edges, 1)),
        confusion=confusion,
        class_pixels=class_pixels,
        error_fraction=float(wrong / max(scored_total, 1)),
    )


def missed_object_rates(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    labels: Sequence[int],
    *,
    min_pixels: int = 20,
    min_recall: float = 0.5,
) -> tuple[tuple[int, float], ...]:
    """Per class, the share of its true connected regions' area lying in regions that the
    prediction misses (fewer than ``min_recall`` of their pixels predicted as the class).

    Area-weighted, so one large object found counts for many distant specks missed: the rate
    is what the misses cost the class's IoU. Regions under ``min_pixels`` are not counted
    (annotation speckle).

    Returns:
      ((label, rate), ...) for the classes of ``labels`` present in the truth.
    """
    rates = []
    for label in labels:
        missed_area = area = 0
        for truth, predicted in pairs:
            mask = np.asarray(truth) == label
            if not mask.any():
                continue
            count, components = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
            sizes = np.bincount(components.ravel(), minlength=count)
            hits = np.bincount(components[mask & (np.asarray(predicted) == label)], minlength=count)
            for k in range(1, count):
                if sizes[k] >= min_pixels:
                    area += sizes[k]
                    missed_area += sizes[k] if hits[k] < min_recall * sizes[k] else 0
        if area:
            rates.append((int(label), round(float(missed_area / area), 3)))
    return tuple(rates)


def fit_boundary_sigma(
    target: float,
    truths: Sequence[np.ndarray],
    *,
    confusions: Sequence[tuple[int, int, float]] = (),
    misses: Sequence[tuple[int, float]] = (),
    seed: int = 0,
    low: float = 0.0,
    high: float = 0.03,
    iterations: int = 14,
) -> float:
    """The displacement sigma (fraction of the width) whose band error per edge on ``truths``
    equals ``target`` (bisection; the band error grows with sigma).

    The whole model (``confusions`` and ``misses`` too: a confused or missed region next to a
    boundary adds band errors, as on real frames) is applied, with the same random draws for
    every sigma.

    Args:
      target: `LabelErrorStatistics.band_error_per_edge` of the real segmenter.
      truths: uint8 [H, W] true label maps (e.g. synthetic renders).
      confusions, misses: the region confusions and misses of the model being fitted.
      seed: the noise of every sigma is drawn from this seed.
    """
    if not truths:
        raise InputError("truths must hold at least one label map, got none")
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        model = LabelNoiseModel(
            boundary_sigma=middle, confusions=tuple(confusions), misses=tuple(misses)
        )
        rng = np.random.default_rng(seed)
        pairs = [(t, apply_label_noise(t, rng, model)) for t in truths]
        if label_error_statistics(pairs).band_error_per_edge < target:
            low = middle
        else:
            high = middle
    return round(0.5 * (low + high), 5)


def per_class_iou(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]], labels: Sequence[int]
) -> dict[int, float | None]:
    """Pooled IoU of each label id over (truth, prediction) pairs; None where the class is in
    neither (pixels whose true label is not in `EVALUATED_LABELS` are not scored)."""
    scored_set = np.zeros(256, bool)
    scored_set[list(EVALUATED_LABELS)] = True
    inter = {c: 0 for c in labels}
    union = {c: 0 for c in labels}
    for truth, predicted in pairs:
        truth, predicted = np.asarray(truth), np.asarray(predicted)
        scored = scored_set[truth]
        for c in labels:
            t, p = (truth == c) & scored, (predicted == c) & scored
            inter[c] += int((t & p).sum())
            union[c] += int((t | p).sum())
    return {c: (inter[c] / union[c] if union[c] else None) for c in labels}
