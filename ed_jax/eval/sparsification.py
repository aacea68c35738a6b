"""Sparsification curves, AUSE and AURG: does an uncertainty map rank pixels by their error?

The standard evaluation of depth uncertainty (Poggi et al., "On the uncertainty of
self-supervised monocular depth estimation", CVPR 2020; their ``evaluate.py``
``compute_aucs``). For one image with n valid pixels and a metric m:

- sparsification curve s(f): m of the pixels left after removing the k = floor(f·n) most
  uncertain ones, for each fraction f of :data:`FRACTIONS` (0, 0.02, …, 0.98: Poggi's 2 %
  steps, 50 points);
- oracle curve o(f): the same, removing pixels by their own true error term of m (the
  best any ranking can do, so s ≥ o);
- random curve r(f) = m of the whole image, a constant (the expected curve of removing
  pixels at random; exact in expectation for the mean metrics, and for rmse up to the
  Jensen gap of the square root, which shrinks as 1/n);
- AUSE = A(s) − A(o) ≥ 0 (0: the uncertainty orders pixels exactly as the error does);
- AURG = A(r) − A(s) (> 0: better than random removal, < 0: worse);

where A is the trapezoid rule over the fraction grid, from f = 0 to its last point (0.98).
Poggi also appends a point (f = 1, value 0) to s and o but not to r; that adds
0.01·(s − o)(0.98) to AUSE and 0.02·r − 0.01·s(0.98) to AURG, so that removing pixels at
random scores AURG ≈ +0.01·r instead of 0. We leave it out so that AURG > 0 means "better
than random"; numbers differ from his by those terms.

Metrics (lower is better for all, so the curves fall for a good uncertainty): ``abs_rel``,
``sq_rel``, ``rmse`` (of the remaining pixels, metres) and ``one_minus_d1`` (the fraction
of remaining pixels with max(gt/pred, pred/gt) ≥ 1.25; Poggi's "a1" row is this quantity).

AUSE and AURG are computed per image and averaged over images, as Poggi does; the
returned curves are the per-image curves averaged over images (so the areas of the mean
curves equal the mean areas). Ties in the uncertainty are broken by pixel order
(row-major, stable sort): among equally uncertain pixels the first one is removed first.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ed_jax.errors import InputError
from ed_jax.eval import crops
from ed_jax.eval.protocols import EvalProtocol, prepare_pair, resize_depth

#: Removed fractions f: 0, 0.02, …, 0.98 (Poggi et al.'s 2 % steps).
FRACTIONS: np.ndarray = np.arange(50) / 50.0

#: Metrics a sparsification curve can follow (all lower-is-better).
SPARSIFICATION_METRICS: tuple[str, ...] = ("abs_rel", "sq_rel", "rmse", "one_minus_d1")

#: Metrics reported by default (those of the issue's target; Poggi also reports a1).
DEFAULT_METRICS: tuple[str, ...] = ("abs_rel", "rmse")


def _pixel_terms(metric: str, pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """[n] per-pixel terms whose mean (then :func:`_finish`) is ``metric``."""
    diff = gt - pred
    if metric == "abs_rel":
        return np.abs(diff) / gt
    if metric == "sq_rel":
        return diff**2 / gt
    if metric == "rmse":
        return diff**2
    if metric == "one_minus_d1":
        return (np.maximum(gt / pred, pred / gt) >= 1.25).astype(np.float64)
    raise InputError(f"metric must be one of {', '.join(SPARSIFICATION_METRICS)}, got {metric!r}")


def _finish(metric: str, mean_terms: np.ndarray) -> np.ndarray:
    return np.sqrt(mean_terms) if metric == "rmse" else mean_terms


def _check_fractions(fractions) -> np.ndarray:
    fractions = np.asarray(fractions, dtype=np.float64)
    if (
        fractions.ndim != 1
        or fractions.size < 2
        or fractions[0] != 0.0
        or not np.all(np.diff(fractions) > 0)
        or fractions[-1] >= 1.0
    ):
        raise InputError(
            "fractions must be a 1-D increasing grid starting at 0 and ending below 1, "
            f"got {fractions.tolist()}"
        )
    return fractions


def _trapezoid(curve: np.ndarray, fractions: np.ndarray) -> float:
    return float(np.sum(0.5 * (curve[1:] + curve[:-1]) * np.diff(fractions)))


def _removed_counts(fractions: np.ndarray, n: int) -> np.ndarray:
    # floor(f·n); the small offset keeps products like 0.6·5 = 2.9999… at 3. f < 1 keeps
    # at least one pixel.
    return np.minimum(np.floor(fractions * n + 1e-6).astype(np.int64), n - 1)


def _curve_after_removal(terms_in_removal_order: np.ndarray, removed: np.ndarray) -> np.ndarray:
    """Mean of the terms left after removing the first k, for each k in ``removed``."""
    # suffix[k] = sum(terms[k:]): one cumulative sum serves every fraction.
    suffix = np.cumsum(terms_in_removal_order[::-1])[::-1]
    return suffix[removed] / (terms_in_removal_order.size - removed)


def image_sparsification(
    pred: np.ndarray,
    uncertainty: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray,
    metrics: Sequence[str] = DEFAULT_METRICS,
    fractions=FRACTIONS,
) -> dict[str, dict]:
    """Sparsification, oracle and random curves, AUSE and AURG of one image.

    Args:
      pred: [H, W] predicted depth, metres (> 0 and finite on valid pixels; clip first).
      uncertainty: [H, W] any score where larger means less certain (e.g. the std over
        latent samples, metres); finite on valid pixels. Only its order matters.
      gt: [H, W] ground-truth depth, metres (> 0 on valid pixels).
      valid: [H, W] bool, the pixels to score; the others are never read.
      metrics: names from :data:`SPARSIFICATION_METRICS`.
      fractions: [F] removed fractions, increasing from 0, below 1 (default
        :data:`FRACTIONS`).

    Returns:
      metric → {"ause", "aurg": float, "sparsification", "oracle", "random": [F] arrays}.

    Raises:
      InputError: on mismatched shapes, no valid pixel, bad values on valid pixels or an
        unknown metric.
    """
    pred, uncertainty, gt, valid = (np.asarray(a) for a in (pred, uncertainty, gt, valid))
    if not (pred.shape == uncertainty.shape == gt.shape == valid.shape) or pred.ndim != 2:
        raise InputError(
            "pred, uncertainty, gt and valid must be [H, W] of one shape, got "
            f"{pred.shape}, {uncertainty.shape}, {gt.shape} and {valid.shape}"
        )
    if valid.dtype != np.bool_:
        raise InputError(f"valid must be a bool mask, got dtype {valid.dtype}")
    fractions = _check_fractions(fractions)
    for metric in metrics:
        if metric not in SPARSIFICATION_METRICS:
            raise InputError(
                f"metric must be one of {', '.join(SPARSIFICATION_METRICS)}, got {metric!r}"
            )
    # Row-major compaction keeps pixel order, which the stable sort uses to break ties.
    pred = pred[valid].astype(np.float64)
    gt = gt[valid].astype(np.float64)
    uncertainty = uncertainty[valid].astype(np.float64)
    if pred.size == 0:
        raise InputError("valid has no pixel (0 of them); skip images without ground truth")
    if not (np.all(np.isfinite(pred)) and np.all(pred > 0)):
        raise InputError(f"pred must be finite and > 0 on valid pixels, got min {pred.min()}")
    if not (np.all(np.isfinite(gt)) and np.all(gt > 0)):
        raise InputError(f"gt must be finite and > 0 on valid pixels, got min {gt.min()}")
    if not np.all(np.isfinite(uncertainty)):
        raise InputError("uncertainty must be finite on valid pixels, got NaN or inf")

    removed = _removed_counts(fractions, pred.size)
    by_uncertainty = np.argsort(-uncertainty, kind="stable")  # most uncertain first
    out = {}
    for metric in metrics:
        terms = _pixel_terms(metric, pred, gt)
        sparse = _finish(metric, _curve_after_removal(terms[by_uncertainty], removed))
        by_error = np.argsort(-terms, kind="stable")
        oracle = _finish(metric, _curve_after_removal(terms[by_error], removed))
        # The oracle is optimal, so s >= o; rounding in the sums must not make AUSE < 0
        # when the uncertainty orders the terms exactly as their values do.
        oracle = np.minimum(oracle, sparse)
        random = np.full_like(sparse, _finish(metric, np.mean(terms)))
        area_sparse = _trapezoid(sparse, fractions)
        out[metric] = {
            "ause": area_sparse - _trapezoid(oracle, fractions),
            "aurg": _trapezoid(random, fractions) - area_sparse,
            "sparsification": sparse,
            "oracle": oracle,
            "random": random,
        }
    return out


def batch_sparsification(
    preds: np.ndarray,
    uncertainties: np.ndarray,
    gts: np.ndarray,
    valid: np.ndarray,
    metrics: Sequence[str] = DEFAULT_METRICS,
    fractions=FRACTIONS,
    *,
    with_curves: bool = True,
) -> dict:
    """AUSE and AURG per image, averaged over the images with a valid pixel (Poggi's way).

    Args:
      preds: [N, H, W] predicted depth, metres (or a sequence of [H, W]).
      uncertainties: [N, H, W] uncertainty maps (e.g. the std of ``sample_depths``).
      gts: [N, H, W] ground truth, metres.
      valid: [N, H, W] bool masks; images without a valid pixel are skipped.
      metrics, fractions: as :func:`image_sparsification`.
      with_curves: add the mean curves (lists, JSON-ready) under "curves".

    Returns:
      {metric: {"ause": float, "aurg": float}, ..., "num_images": int, "fractions": list,
      and with_curves "curves": {metric: {"sparsification", "oracle", "random": lists}}}.

    Raises:
      InputError: on different lengths or when no image has a valid pixel.
    """
    if not len(preds) == len(uncertainties) == len(gts) == len(valid):
        raise InputError(
            "preds, uncertainties, gts and valid must have one length, got "
            f"{len(preds)}, {len(uncertainties)}, {len(gts)} and {len(valid)}"
        )
    fractions = _check_fractions(fractions)
    sums: dict[str, dict[str, np.ndarray]] = {}
    count = 0
    for pred, uncertainty, gt, mask in zip(preds, uncertainties, gts, valid, strict=True):
        if not np.any(mask):
            continue
        image = image_sparsification(pred, uncertainty, gt, mask, metrics, fractions)
        for metric, values in image.items():
            total = sums.setdefault(metric, {})
            for name, value in values.items():
                total[name] = total.get(name, 0.0) + np.asarray(value, dtype=np.float64)
        count += 1
    if count == 0:
        raise InputError(f"no image has a valid pixel (of {len(preds)} images)")
    result: dict = {
        metric: {"ause": float(t["ause"]) / count, "aurg": float(t["aurg"]) / count}
        for metric, t in sums.items()
    }
    result["num_images"] = count
    result["fractions"] = fractions.tolist()
    if with_curves:
        result["curves"] = {
            metric: {
                name: (t[name] / count).tolist() for name in ("sparsification", "oracle", "random")
            }
            for metric, t in sums.items()
        }
    return result


def align_uncertainty(protocol: EvalProtocol, uncertainty: np.ndarray, gt: np.ndarray):
    """[H', W'] uncertainty on the pixels ``prepare_pair`` gives its prediction.

    The same resize / KB crop / paste as :func:`ed_jax.eval.protocols.prepare_pair`
    applies to a prediction of the uncertainty's size, without the depth clipping (which
    would tie small stds). Keep the two in step.
    """
    uncertainty = np.asarray(uncertainty, dtype=np.float32)
    gt = np.asarray(gt)
    if uncertainty.ndim != 2 or gt.ndim != 2:
        raise InputError(
            f"uncertainty and gt must be [H, W], got {uncertainty.shape} and {gt.shape}"
        )
    use_kb = protocol.crop != "none" and protocol.garg_variant == "kb"
    if use_kb and gt.shape != crops.KB_CROP_HW:
        if uncertainty.shape != crops.KB_CROP_HW:
            uncertainty = crops.kb_crop(resize_depth(uncertainty, *gt.shape))
        return uncertainty
    if uncertainty.shape == crops.KB_CROP_HW and gt.shape != crops.KB_CROP_HW:
        return crops.uncrop_kb(uncertainty, gt.shape)
    return resize_depth(uncertainty, *gt.shape)


def protocol_sparsification(
    protocol: EvalProtocol,
    preds,
    uncertainties,
    gts,
    metrics: Sequence[str] = DEFAULT_METRICS,
    *,
    with_curves: bool = True,
) -> dict:
    """:func:`batch_sparsification` on the pixels and predictions an evaluation protocol scores.

    Args:
      protocol: e.g. ``get_protocol(config.data.eval_protocol)``.
      preds: [N, h, w] (or a sequence) predicted depth, metres, at any resolution.
      uncertainties: matching [N, h, w] uncertainty maps.
      gts: [N, H, W] (or a sequence) ground truth, metres, 0 = invalid.
      metrics, with_curves: as :func:`batch_sparsification`.

    Returns:
      As :func:`batch_sparsification`.
    """
    if not len(preds) == len(uncertainties) == len(gts):
        raise InputError(
            "preds, uncertainties and gts must have one length, got "
            f"{len(preds)}, {len(uncertainties)} and {len(gts)}"
        )
    aligned_preds, aligned_uncertainties, aligned_gts, masks = [], [], [], []
    for pred, uncertainty, gt in zip(preds, uncertainties, gts, strict=True):
        if np.shape(pred) != np.shape(uncertainty):
            raise InputError(
                f"each pred and its uncertainty must have one shape, got {np.shape(pred)} "
                f"and {np.shape(uncertainty)}"
            )
        pred, gt_aligned, mask = prepare_pair(protocol, pred, gt)
        aligned_preds.append(pred)
        aligned_uncertainties.append(align_uncertainty(protocol, uncertainty, gt))
        aligned_gts.append(gt_aligned)
        masks.append(mask)
    return batch_sparsification(
        aligned_preds, aligned_uncertainties, aligned_gts, masks, metrics, with_curves=with_curves
    )
