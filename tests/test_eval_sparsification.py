"""Sparsification curves, AUSE and AURG against hand-computed numbers and their invariants."""

import math

import numpy as np
import pytest

from ed_jax.errors import InputError
from ed_jax.eval import protocols
from ed_jax.eval.sparsification import (
    FRACTIONS,
    SPARSIFICATION_METRICS,
    batch_sparsification,
    image_sparsification,
    protocol_sparsification,
)

# Five pixels in one row, every gt 10 m: |d|/gt = 0.1, 0.2, 0, 0.4, 0.05; d² = 1, 4, 0, 16, 0.25.
GT5 = np.full((1, 5), 10.0)
PRED5 = np.array([[11.0, 8.0, 10.0, 14.0, 10.5]])
# Removal order by uncertainty: pixel 3, 0, 2, 1, 4.
UNC5 = np.array([[0.3, 0.1, 0.2, 0.9, 0.0]])
VALID5 = np.ones((1, 5), bool)
GRID5 = (0.0, 0.2, 0.4, 0.6, 0.8)  # removes k = 0, 1, 2, 3, 4 of the 5 pixels


def _scene(seed, n=4000):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(2.0, 60.0, (1, n))
    pred = gt * np.exp(rng.normal(0.0, 0.2, (1, n)))
    return pred, gt, np.ones((1, n), bool)


def test_hand_computed_abs_rel_curves_and_areas():
    out = image_sparsification(PRED5, UNC5, GT5, VALID5, ("abs_rel",), GRID5)["abs_rel"]
    # Terms in removal order 0.4, 0.1, 0, 0.2, 0.05; the mean of what is left after k.
    sparse = [0.75 / 5, 0.35 / 4, 0.25 / 3, 0.25 / 2, 0.05]
    # Oracle removes 0.4, 0.2, 0.1, 0.05, 0 in that order.
    oracle = [0.75 / 5, 0.35 / 4, 0.15 / 3, 0.05 / 2, 0.0]
    np.testing.assert_allclose(out["sparsification"], sparse, rtol=1e-12)
    np.testing.assert_allclose(out["oracle"], oracle, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out["random"], [0.15] * 5, rtol=1e-12)
    area_sparse = 0.2 * (sparse[0] / 2 + sum(sparse[1:4]) + sparse[4] / 2)
    area_oracle = 0.2 * (oracle[0] / 2 + sum(oracle[1:4]) + oracle[4] / 2)
    assert (area_sparse, area_oracle) == (pytest.approx(19 / 240), pytest.approx(19 / 400))
    assert out["ause"] == pytest.approx(19 / 240 - 19 / 400, rel=1e-12)  # 0.031666…
    assert out["aurg"] == pytest.approx(0.15 * 0.8 - 19 / 240, rel=1e-12)  # 0.040833…


def test_hand_computed_rmse_curve():
    out = image_sparsification(PRED5, UNC5, GT5, VALID5, ("rmse",), GRID5)["rmse"]
    # Squared errors in removal order 16, 1, 0, 4, 0.25; oracle order 16, 4, 1, 0.25, 0.
    sparse = np.sqrt([21.25 / 5, 5.25 / 4, 4.25 / 3, 4.25 / 2, 0.25])
    oracle = np.sqrt([21.25 / 5, 5.25 / 4, 1.25 / 3, 0.25 / 2, 0.0])
    np.testing.assert_allclose(out["sparsification"], sparse, rtol=1e-12)
    np.testing.assert_allclose(out["oracle"], oracle, rtol=1e-12)
    weights = np.array([0.1, 0.2, 0.2, 0.2, 0.1])  # trapezoid weights of the 0.2 grid
    assert out["ause"] == pytest.approx(float(weights @ (sparse - oracle)), rel=1e-12)
    assert out["aurg"] == pytest.approx(math.sqrt(4.25) * 0.8 - float(weights @ sparse), rel=1e-12)


def test_default_grid_is_poggis_two_percent_steps():
    np.testing.assert_allclose(FRACTIONS, np.arange(0.0, 0.99, 0.02))
    assert len(FRACTIONS) == 50 and FRACTIONS[0] == 0.0 and FRACTIONS[-1] == pytest.approx(0.98)


@pytest.mark.parametrize("metric", SPARSIFICATION_METRICS)
def test_uncertainty_equal_to_the_true_error_has_zero_ause(metric):
    pred, gt, valid = _scene(0)
    diff = gt - pred
    error = {
        "abs_rel": np.abs(diff) / gt,
        "sq_rel": diff**2 / gt,
        "rmse": np.abs(diff),  # same order as the squared error
        "one_minus_d1": np.maximum(gt / pred, pred / gt) >= 1.25,
    }[metric].astype(np.float64)
    out = image_sparsification(pred, error, gt, valid, (metric,))[metric]
    assert out["ause"] == 0.0
    assert out["aurg"] > 0.0


def test_random_uncertainty_has_aurg_near_zero_on_average():
    pred, gt, valid = _scene(1)
    aurg = {"abs_rel": [], "rmse": []}
    for seed in range(200):
        noise = np.random.default_rng(1000 + seed).random(pred.shape)
        out = image_sparsification(pred, noise, gt, valid)
        for metric in aurg:
            aurg[metric].append(out[metric]["aurg"])
    for metric, values in aurg.items():
        values = np.asarray(values)
        full = image_sparsification(pred, np.zeros_like(pred), gt, valid)[metric]["random"][0]
        # Unbiased for abs_rel; rmse's square root gives a small positive (Jensen) bias.
        assert abs(values.mean()) < 4 * values.std() / math.sqrt(len(values)) + 1e-3 * full
        assert abs(values.mean()) < 0.01 * full


def test_informative_uncertainty_beats_random_and_anti_correlated_loses():
    pred, gt, valid = _scene(2)
    error = np.abs(gt - pred) / gt
    noisy = error * np.exp(np.random.default_rng(3).normal(0, 0.5, error.shape))
    good = image_sparsification(pred, noisy, gt, valid)
    bad = image_sparsification(pred, -error, gt, valid)
    for metric in ("abs_rel", "rmse"):
        assert good[metric]["aurg"] > 0
        assert bad[metric]["aurg"] < 0
        assert 0 < good[metric]["ause"] < bad[metric]["ause"]
        # A good ranking's curve falls, a reversed one's rises.
        curve = good[metric]["sparsification"]
        assert curve[-1] < curve[0] < bad[metric]["sparsification"][-1]


def test_scaling_the_uncertainty_changes_nothing():
    pred, gt, valid = _scene(4)
    unc = np.random.default_rng(5).random(pred.shape)
    a = image_sparsification(pred, unc, gt, valid, SPARSIFICATION_METRICS)
    b = image_sparsification(pred, 7.3 * unc, gt, valid, SPARSIFICATION_METRICS)
    for metric in SPARSIFICATION_METRICS:
        assert a[metric]["ause"] == b[metric]["ause"]
        assert a[metric]["aurg"] == b[metric]["aurg"]
        np.testing.assert_array_equal(a[metric]["sparsification"], b[metric]["sparsification"])


def test_ause_is_never_negative():
    pred, gt, valid = _scene(6, n=500)
    for seed in range(20):
        unc = np.random.default_rng(seed).random(pred.shape)
        out = image_sparsification(pred, unc, gt, valid, SPARSIFICATION_METRICS)
        assert all(out[m]["ause"] >= 0 for m in SPARSIFICATION_METRICS)


def test_masked_pixels_never_count():
    pred, gt, valid = _scene(7, n=300)
    unc = np.random.default_rng(8).random(pred.shape)
    # The same pixels with garbage in between: NaN and 0 depth, huge uncertainty.
    wide = lambda a, fill: np.insert(a, np.arange(0, 300, 3), fill, axis=1)  # noqa: E731
    mask = wide(valid, False)
    a = image_sparsification(pred, unc, gt, valid)
    b = image_sparsification(wide(pred, np.nan), wide(unc, 1e9), wide(gt, 0.0), mask)
    for metric in a:
        assert a[metric]["ause"] == b[metric]["ause"]
        assert a[metric]["aurg"] == b[metric]["aurg"]


def test_ties_are_removed_in_pixel_order():
    # Constant uncertainty: pixels leave in row-major order, 0 then 1 …
    out = image_sparsification(PRED5, np.zeros((1, 5)), GT5, VALID5, ("abs_rel",), GRID5)
    terms = np.array([0.1, 0.2, 0.0, 0.4, 0.05])
    expected = [terms[k:].mean() for k in range(5)]
    np.testing.assert_allclose(out["abs_rel"]["sparsification"], expected, rtol=1e-12)


def test_batch_averages_per_image_and_skips_images_without_ground_truth():
    scenes = [_scene(s, n=400) for s in (10, 11)]
    preds = np.concatenate([s[0] for s in scenes])  # [2, 400] -> reshape to [N, 1, 400]
    gts = np.concatenate([s[1] for s in scenes])
    rng = np.random.default_rng(12)
    uncs = rng.random(preds.shape)
    preds, gts, uncs = (a[:, None, :] for a in (preds, gts, uncs))
    valid = np.ones(preds.shape, bool)
    # A third image with no valid pixel is skipped.
    preds3, gts3, uncs3 = (np.concatenate([a, a[:1]]) for a in (preds, gts, uncs))
    valid3 = np.concatenate([valid, np.zeros_like(valid[:1])])
    out = batch_sparsification(preds3, uncs3, gts3, valid3)
    assert out["num_images"] == 2
    per_image = [
        image_sparsification(p, u, g, v) for p, u, g, v in zip(preds, uncs, gts, valid, strict=True)
    ]
    for metric in ("abs_rel", "rmse"):
        for area in ("ause", "aurg"):
            expected = np.mean([img[metric][area] for img in per_image])
            assert out[metric][area] == pytest.approx(expected, rel=1e-12)
        mean_curve = np.mean([img[metric]["sparsification"] for img in per_image], axis=0)
        np.testing.assert_allclose(out["curves"][metric]["sparsification"], mean_curve)
    assert len(out["fractions"]) == 50
    assert "curves" not in batch_sparsification(preds, uncs, gts, valid, with_curves=False)


def test_protocol_version_uses_the_protocols_mask_and_clipping():
    pred, gt, _ = _scene(13, n=600)
    pred, gt = pred.reshape(1, 20, 30), gt.reshape(1, 20, 30)
    gt[0, :5] = 0.0  # no ground truth there
    gt[0, 5, :10] = 95.0  # beyond the synthetic protocol's 80 m
    pred[0, 6, 0] = 200.0  # clipped to 80 m
    unc = np.random.default_rng(14).random(pred.shape)
    out = protocol_sparsification(protocols.SYNTHETIC, pred, unc, gt)
    clipped, gt32, valid = protocols.prepare_pair(protocols.SYNTHETIC, pred[0], gt[0])
    assert valid.sum() == 600 - 150 - 10 and clipped.max() == 80.0
    unc32 = unc.astype(np.float32)  # the protocol's arrays are float32
    ref = batch_sparsification(clipped[None], unc32, gt32[None], valid[None], with_curves=False)
    for metric in ("abs_rel", "rmse"):
        assert out[metric] == ref[metric]


def test_bad_inputs_are_named():
    with pytest.raises(InputError, match="one shape"):
        image_sparsification(PRED5, UNC5[:, :4], GT5, VALID5)
    with pytest.raises(InputError, match="metric must be one of"):
        image_sparsification(PRED5, UNC5, GT5, VALID5, ("d1",))
    with pytest.raises(InputError, match="valid has no pixel"):
        image_sparsification(PRED5, UNC5, GT5, np.zeros_like(VALID5))
    with pytest.raises(InputError, match="uncertainty must be finite"):
        image_sparsification(PRED5, np.full((1, 5), np.nan), GT5, VALID5)
    with pytest.raises(InputError, match="fractions"):
        image_sparsification(PRED5, UNC5, GT5, VALID5, fractions=(0.1, 0.5))
    with pytest.raises(InputError, match="no image has a valid pixel"):
        batch_sparsification(PRED5[None], UNC5[None], GT5[None], np.zeros((1, 1, 5), bool))
