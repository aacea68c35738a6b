"""DDAD protocol: resizing to GT resolution, (1e-3, 200) range, per camera and pooled means."""

import numpy as np
import pytest

from ed_jax.eval.ddad_protocol import DDAD_CAMERAS, DdadEvaluator, evaluate_ddad


def _gt(rng, value_range=(5.0, 150.0)):
    gt = np.zeros((24, 40), np.float32)
    rows, cols = rng.integers(0, 24, 200), rng.integers(0, 40, 200)
    gt[rows, cols] = rng.uniform(*value_range, 200)
    return gt


def test_per_camera_and_pooled_means():
    rng = np.random.default_rng(0)
    evaluator = DdadEvaluator()
    gts = [_gt(rng) for _ in range(3)]
    # A constant-scale error gives abs_rel = |s - 1| on every image.
    scale = {"CAMERA_01": 1.1, "CAMERA_05": 0.8}
    for camera, s in scale.items():
        for gt in gts:
            pred = np.where(gt > 0, gt * s, 0.0)
            metrics = evaluator.add(camera, pred, gt)
            assert metrics["abs_rel"] == pytest.approx(abs(s - 1), rel=1e-5)
    result = evaluator.result()
    assert result["per_camera"]["CAMERA_01"]["abs_rel"] == pytest.approx(0.1, rel=1e-5)
    assert result["per_camera"]["CAMERA_05"]["abs_rel"] == pytest.approx(0.2, rel=1e-5)
    assert result["per_camera"]["CAMERA_05"]["count"] == 3
    assert result["pooled"]["abs_rel"] == pytest.approx(0.15, rel=1e-5)
    assert result["pooled"]["count"] == 6
    assert result["protocol"]["max_depth"] == 200.0 and result["protocol"]["crop"] == "none"
    assert DDAD_CAMERAS == ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09")


def test_prediction_resized_to_gt_and_range_applied():
    gt = np.zeros((24, 40), np.float32)
    gt[3, 5], gt[10, 20], gt[20, 30] = 10.0, 250.0, 1e-4  # 250 m and 0.1 mm are out of range
    pred = np.full((12, 20), 12.0, np.float32)  # lower resolution, constant: resize keeps 12
    result = evaluate_ddad([("CAMERA_06", pred, gt)])
    assert result["pooled"]["rmse"] == pytest.approx(2.0)
    assert result["pooled"]["abs_rel"] == pytest.approx(0.2)
    # The self-occlusion mask removes pixels; an image left without GT is skipped.
    mask = np.ones_like(gt, bool)
    mask[3, 5] = False
    evaluator = DdadEvaluator()
    assert evaluator.add("CAMERA_06", pred, gt, valid_mask=mask) is None
    assert evaluator.skipped == 1
    with pytest.raises(ValueError, match="no images"):
        evaluator.result()


def test_custom_metrics_fn_and_bad_input():
    gt = np.full((4, 4), 20.0, np.float32)
    result = evaluate_ddad(
        [("CAMERA_09", np.full((4, 4), 30.0), gt, np.ones((4, 4), bool))],
        metrics_fn=lambda p, g: {"mean_error": float(np.mean(p - g))},
    )
    assert result["per_camera"]["CAMERA_09"] == {"mean_error": 10.0, "count": 1}
    with pytest.raises(ValueError, match="valid_mask"):
        DdadEvaluator().add("CAMERA_01", gt, gt, valid_mask=np.ones((2, 2), bool))
    with pytest.raises(ValueError, match="camera"):
        DdadEvaluator().add("", gt, gt)


def test_evaluate_predictions_on_sample_frames(ddad_samples):
    from data_pipelines.ddad.evaluation import evaluate_predictions
    from data_pipelines.ddad.frames import iter_ddad_frames

    frames = list(
        iter_ddad_frames(
            ddad_samples / "dgp_test_scene",
            "val",
            ["CAMERA_01", "CAMERA_09"],
            masks_dir=ddad_samples / "masks",
            scenes=["scene_02"],
        )
    )[:4]
    seen = []

    def predict(image, K, frame):
        seen.append((image.shape, K[0, 0] / frame.K[0, 0]))
        return np.full((96, 160), 20.0, np.float32)  # any resolution: resized to the GT

    result = evaluate_predictions(frames, predict)
    assert seen[0] == ((384, 640, 3), pytest.approx(640 / 1936))
    expected = {}
    for frame in frames:
        gt = frame.ground_truth()
        gt = gt[(gt > 1e-3) & (gt < 200.0)]
        expected.setdefault(frame.camera, []).append(np.mean(np.abs(gt - 20.0) / gt))
    for camera, values in expected.items():
        assert result["per_camera"][camera]["abs_rel"] == pytest.approx(np.mean(values), rel=1e-6)
        assert result["per_camera"][camera]["count"] == 2
    pooled = np.mean([v for values in expected.values() for v in values])
    assert result["pooled"]["abs_rel"] == pytest.approx(pooled, rel=1e-6)
    assert set(result["frames"]) == {f.key for f in frames}
