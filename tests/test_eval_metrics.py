"""Metric formulas, crops and protocols against hand-computed numbers."""

import math

import numpy as np
import pytest

from ed_jax.eval import crops, metrics, protocols


def test_identical_depth_has_zero_error_and_full_deltas():
    gt = np.array([1.0, 5.0, 20.0, 70.0])
    m = metrics.compute_depth_metrics(gt, gt)
    for name in ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog"):
        assert m[name] == pytest.approx(0.0, abs=1e-12)
    assert (m["d1"], m["d2"], m["d3"]) == (1.0, 1.0, 1.0)
    assert tuple(m) == metrics.METRIC_NAMES


def test_metrics_match_hand_computed_values():
    gt = np.array([2.0, 4.0, 10.0, 10.0])
    pred = np.array([2.2, 3.0, 10.0, 25.0])
    m = metrics.compute_depth_metrics(pred, gt)
    assert m["abs_rel"] == pytest.approx((0.1 + 0.25 + 0 + 1.5) / 4)
    assert m["sq_rel"] == pytest.approx((0.04 / 2 + 1 / 4 + 0 + 225 / 10) / 4)
    assert m["rmse"] == pytest.approx(math.sqrt((0.04 + 1 + 0 + 225) / 4))
    d = np.log(pred) - np.log(gt)
    assert m["rmse_log"] == pytest.approx(math.sqrt(np.mean(d**2)))
    assert m["log10"] == pytest.approx(np.mean(np.abs(d)) / math.log(10))
    assert m["silog"] == pytest.approx(100 * math.sqrt(np.mean(d**2) - np.mean(d) ** 2))
    # ratios 1.1, 1.333, 1, 2.5: below 1.25 -> 2, below 1.5625 -> 3, below 1.953 -> 3
    assert (m["d1"], m["d2"], m["d3"]) == (0.5, 0.75, 0.75)


def test_silog_metric_is_scale_invariant_but_abs_rel_is_not():
    gt = np.array([3.0, 7.0, 11.0])
    pred = gt * np.array([1.1, 0.9, 1.3])
    a = metrics.compute_depth_metrics(pred, gt)
    b = metrics.compute_depth_metrics(2.0 * pred, gt)
    assert a["silog"] == pytest.approx(b["silog"])
    assert b["abs_rel"] > a["abs_rel"] + 0.5


@pytest.mark.parametrize(
    "pred,gt", [([1.0], [1.0, 2.0]), ([], []), ([0.0], [1.0]), ([1.0], [np.nan])]
)
def test_bad_metric_inputs_raise(pred, gt):
    with pytest.raises(ValueError):
        metrics.compute_depth_metrics(np.array(pred), np.array(gt))


def test_averaging_is_per_image_not_per_pixel():
    avg = metrics.MetricAverager()
    avg.add(metrics.compute_depth_metrics(np.full(100, 2.0), np.full(100, 1.0)))  # abs_rel 1
    avg.add(metrics.compute_depth_metrics(np.full(1, 1.0), np.full(1, 1.0)))  # abs_rel 0
    assert avg.result()["abs_rel"] == pytest.approx(0.5)  # pooled pixels would give ~0.99
    assert avg.count == 2
    with pytest.raises(ValueError):
        metrics.MetricAverager().result()


def test_garg_and_eigen_crop_bounds_on_kitti_resolution():
    garg = crops.garg_crop_mask(375, 1242)
    rows, cols = np.nonzero(garg)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    eigen = crops.eigen_crop_mask(375, 1242)
    rows, cols = np.nonzero(eigen)
    assert (rows.min(), rows.max() + 1) == (124, 342)
    kb = crops.garg_crop_mask(352, 1216)
    rows, cols = np.nonzero(kb)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (143, 349, 43, 1172)
    with pytest.raises(ValueError, match="crop"):
        crops.crop_mask("nyu", 10, 10)


def test_kb_crop_and_uncrop_round_trip():
    full = np.arange(375 * 1242, dtype=np.float32).reshape(375, 1242)
    cut = crops.kb_crop(full)
    assert cut.shape == (352, 1216)
    assert cut[0, 0] == full[23, 13]
    back = crops.uncrop_kb(cut, (375, 1242))
    assert np.array_equal(back[23:, 13:1229], cut) and back[:23].sum() == 0


def test_protocol_pastes_kb_prediction_and_records_variant():
    rng = np.random.default_rng(0)
    gt = np.where(rng.random((375, 1242)) < 0.1, rng.uniform(1, 90, (375, 1242)), 0.0)
    pred_full = np.full((375, 1242), 10.0, dtype=np.float32)
    pred_kb = crops.kb_crop(pred_full)
    full = protocols.evaluate_image(protocols.KITTI_GARG_FULL, pred_kb, gt)
    # Garg (full) lies inside the KB crop, so pasting back equals predicting the full frame.
    assert full == protocols.evaluate_image(protocols.KITTI_GARG_FULL, pred_full, gt)
    _, _, valid_full = protocols.prepare_pair(protocols.KITTI_GARG_FULL, pred_kb, gt)
    _, gt_kb, valid_kb = protocols.prepare_pair(protocols.KITTI_GARG_KB, pred_kb, gt)
    assert gt_kb.shape == (352, 1216)
    assert valid_kb.sum() < valid_full.sum()  # the two variants really differ
    assert valid_full.sum() == np.sum((gt > 1e-3) & (gt < 80) & crops.garg_crop_mask(375, 1242))
    assert protocols.KITTI_GARG_KB.describe()["garg_variant"] == "kb"


def test_protocol_resizes_prediction_and_clips_range():
    gt = np.full((8, 12), 150.0)
    gt[0, 0] = 0.0
    pred = np.full((4, 6), 300.0)
    pred[0, 0] = np.nan
    pred_out, _, valid = protocols.prepare_pair(protocols.DDAD, pred, gt)
    assert pred_out.shape == (8, 12) and pred_out.max() == 200.0
    assert valid.sum() == 8 * 12 - 1
    kitti = protocols.prepare_pair(protocols.SYNTHETIC, pred, gt)[2]
    assert kitti.sum() == 0  # 150 m is outside KITTI's (1e-3, 80)
    m = protocols.evaluate_image(protocols.DDAD, np.full((4, 6), 165.0), gt)
    assert m["abs_rel"] == pytest.approx(0.1, rel=1e-6)


def test_evaluate_batch_skips_images_without_ground_truth():
    gts = np.stack([np.full((4, 4), 10.0), np.zeros((4, 4))])
    preds = np.full((2, 4, 4), 11.0)
    avg = protocols.evaluate_batch(protocols.SYNTHETIC, preds, gts)
    assert avg.count == 1 and avg.result()["abs_rel"] == pytest.approx(0.1, rel=1e-6)


def test_protocol_validates_arguments():
    with pytest.raises(ValueError, match="max_depth"):
        protocols.EvalProtocol(name="x", min_depth=5, max_depth=1)
    with pytest.raises(ValueError, match="garg_variant"):
        protocols.EvalProtocol(name="x", min_depth=0, max_depth=1, garg_variant="half")
    with pytest.raises(ValueError, match="protocol"):
        protocols.get_protocol("nyu")
