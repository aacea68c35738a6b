"""Per-class abs_rel and the embodied prior's row, on hand-made batches with known errors."""

import numpy as np
import pytest

from ed_jax.eval import KITTI_GARG_KB, SYNTHETIC, compute_depth_metrics
from ed_jax.eval.crops import KB_CROP_HW, kb_crop
from ed_jax.eval.per_class import (
    EVAL_CLASS_IDS,
    EVAL_CLASS_NAMES,
    prior_and_class_scores,
    score_per_class,
)

ROAD, CAR, BUILDING = EVAL_CLASS_IDS["road"], EVAL_CLASS_IDS["car"], EVAL_CLASS_IDS["building"]


def test_class_ids_are_the_cityscapes_ids():
    assert EVAL_CLASS_IDS == {
        "road": 7,
        "sidewalk": 8,
        "building": 11,
        "vegetation": 21,
        "pole": 17,
        "person": 24,
        "car": 26,
        "truck": 27,
    }
    assert tuple(EVAL_CLASS_IDS) == EVAL_CLASS_NAMES  # table order


def _batch():
    """Two 4×6 images, ground truth 10 m; errors chosen per class."""
    gt = np.full((2, 4, 6), 10.0, np.float32)
    labels = np.zeros((2, 4, 6), np.uint8)
    pred = np.full((2, 4, 6), 10.0, np.float32)
    # Image 0: road on the left (+1 m: 0.1), car on the right (-2 m: 0.2).
    labels[0, :, :3], pred[0, :, :3] = ROAD, 11.0
    labels[0, :, 3:], pred[0, :, 3:] = CAR, 8.0
    # Image 1: road on the top row (+3 m: 0.3), building elsewhere (+5 m: 0.5), one building
    # pixel without ground truth (ignored: its error would be huge).
    labels[1, :1], pred[1, :1] = ROAD, 13.0
    labels[1, 1:], pred[1, 1:] = BUILDING, 15.0
    gt[1, 3, 5], pred[1, 3, 5] = 0.0, 80.0
    return pred, gt, labels


def test_per_class_abs_rel_is_a_per_image_mean_over_images_with_the_class():
    pred, gt, labels = _batch()
    scores = score_per_class(SYNTHETIC, pred, gt, labels)
    result = scores.result()
    assert list(result) == list(EVAL_CLASS_IDS)
    # Road: 0.1 in image 0, 0.3 in image 1 -> 0.2 (pooled over pixels it would be 0.15).
    assert result["road"] == pytest.approx(0.2)
    assert result["car"] == pytest.approx(0.2)
    assert result["building"] == pytest.approx(0.5)
    for name in ("sidewalk", "vegetation", "pole", "person", "truck"):
        assert result[name] is None  # absent from the batch
    assert scores.counts["road"] == 2 and scores.counts["car"] == scores.counts["building"] == 1


def test_the_prior_row_is_the_prior_scored_like_a_prediction():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 90.0, (3, 8, 10)).astype(np.float32)
    gt[0, :2] = 0.0  # no ground truth there
    prior = gt * rng.uniform(0.7, 1.4, gt.shape).astype(np.float32)
    prior[1, 0, 0] = 0.0  # the prior's holes are clipped to min_depth, as a prediction's
    labels = rng.choice([ROAD, CAR, 0], size=gt.shape).astype(np.uint8)
    out = prior_and_class_scores(SYNTHETIC, prior * 1.01, prior, gt, labels)

    direct = []
    for p, g in zip(prior, gt, strict=True):
        valid = (g > 1e-3) & (g < 80.0)
        direct.append(compute_depth_metrics(np.clip(p, 1e-3, 80.0)[valid], g[valid]))
    for name in direct[0]:
        assert out["embodied_prior"][name] == pytest.approx(np.mean([d[name] for d in direct]))
    # Per class, prior and model are scored on the same pixels.
    road = [
        np.mean(
            (np.abs(g - np.clip(p, 1e-3, 80)) / np.maximum(g, 1e-3))[
                (lab == ROAD) & (g > 1e-3) & (g < 80)
            ]
        )
        for p, g, lab in zip(prior, gt, labels, strict=True)
    ]
    assert out["embodied_prior_per_class"]["road"] == pytest.approx(np.mean(road))
    assert out["per_class"]["road"] != out["embodied_prior_per_class"]["road"]
    assert out["per_class_images"]["road"] == 3 and out["per_class"]["person"] is None
    assert set(prior_and_class_scores(SYNTHETIC, prior, prior, gt)) == {"embodied_prior"}


def test_labels_follow_the_kb_crop_of_the_ground_truth():
    gt = np.full((375, 1242), 10.0, np.float32)
    labels = np.full(gt.shape, CAR, np.uint8)
    labels[-KB_CROP_HW[0] :] = ROAD  # the crop sees road only
    pred = np.full(KB_CROP_HW, 12.0, np.float32)  # covers the KB crop
    result = score_per_class(KITTI_GARG_KB, [pred], [gt], [labels]).result()
    assert result["road"] == pytest.approx(0.2) and result["car"] is None
    assert kb_crop(labels).shape == KB_CROP_HW
