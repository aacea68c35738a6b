"""``experiments.evaluate`` on a tiny trained run: the embodied prior's row and per-class
abs_rel on the synthetic roads, and the model against its prior on real KITTI frames."""

from __future__ import annotations

import json

import numpy as np
import pytest

from data_pipelines.sources import open_source
from data_pipelines.synthetic.source import synthetic_split
from ed_jax import DepthEstimator
from ed_jax.embodied.segmenter import read_label_png
from ed_jax.eval import SYNTHETIC, compute_depth_metrics, evaluate_batch
from ed_jax.eval.crops import garg_crop_mask
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.eval.per_class import EVAL_CLASS_NAMES
from ed_jax.experiment.run import run_experiment
from experiments import evaluate
from experiments.configs import get_config
from tests.helpers import require_shared


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run (row 5) trained for 2 steps on the synthetic roads (its work directory)."""
    config = get_config("tiny", {"total_steps": 2, "num_devices": 1})
    workdir = tmp_path_factory.mktemp("tiny_run")
    run_experiment(
        config, workdir, open_source(config), eval_splits=(), figures=False, progress=False,
        log=lambda _: None,
    )  # fmt: skip
    return workdir, config


@pytest.mark.slow
def test_synthetic_evaluation_has_the_prior_row_and_per_class(trained, tmp_path):
    workdir, config = trained
    out = tmp_path / "m.json"
    assert evaluate.main(["--workdir", str(workdir), "--split", "test", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["metrics"]) == set(METRIC_NAMES)  # today's fields stay
    assert result["num_images"] == config.data.num_eval and result["step"] == 2
    # The prior row is the embodied depth scored directly with the same protocol.
    arrays = synthetic_split(
        "test",
        config.data.num_eval,
        image_size=config.model.image_size,
        seed=config.data.seed,
        cache_dir=config.data.cache_dir or None,
    )
    direct = evaluate_batch(SYNTHETIC, arrays["embodied_depth"], arrays["depth"]).result()
    assert result["embodied_prior"] == pytest.approx(direct, rel=1e-9)
    assert result["embodied_prior"] != pytest.approx(result["metrics"])
    # Per class: the eight classes, each a number or null (absent from the split).
    for key in ("per_class", "embodied_prior_per_class"):
        assert list(result[key]) == list(EVAL_CLASS_NAMES)
    counts = result["per_class_images"]
    for name in EVAL_CLASS_NAMES:
        present = counts[name] > 0
        assert (result["per_class"][name] is not None) == present
        assert (result["embodied_prior_per_class"][name] is not None) == present
    road = arrays["labels"] == 7
    assert counts["road"] == int(road.any(axis=(1, 2)).sum()) > 0
    # The uncertainty's sparsification scores, and the text branch decoded from mu alone.
    for metric in ("abs_rel", "rmse"):
        scores = result["uncertainty"][metric]
        assert np.isfinite(scores["aurg"]) and scores["ause"] >= 0.0
    assert result["uncertainty"]["num_images"] == config.data.num_eval
    assert set(result["text_branch"]) == set(METRIC_NAMES)
    assert result["text_branch"]["abs_rel"] != pytest.approx(result["metrics"]["abs_rel"])
    # The image branch given each example the next one's text: the same images, other
    # sentences, so the scores move (the sampler reads the text's mu and sigma).
    assert set(result["text_swapped"]) == set(METRIC_NAMES)
    assert result["text_swapped"] != pytest.approx(result["metrics"], rel=1e-9)
    # The text branch from the next example's sentences: same images, other latents.
    assert set(result["text_branch_swapped"]) == set(METRIC_NAMES)
    assert result["text_branch_swapped"] != pytest.approx(result["text_branch"], rel=1e-9)


@pytest.mark.slow
def test_kitti_frames_score_the_model_and_its_prior_against_the_lidar(trained, tmp_path):
    samples = require_shared("data", "kitti_samples")
    workdir, config = trained
    out = tmp_path / "frames.json"
    args = ["--workdir", str(workdir), "--dataset", "kitti_frames", "--kitti-root", str(samples)]
    args += ["--labels-root", str(samples / "labels_espnetv2"), "--out", str(out)]
    assert evaluate.main(args) == 0
    result = json.loads(out.read_text())
    assert result["protocol"]["crop"] == "garg" and result["protocol"]["max_depth"] == 80.0
    assert result["num_frames"] == len(result["frames"]) == 9  # raw and object layouts
    groups = {f["group"] for f in result["frames"]}
    assert "object" in groups and "2011_09_26_drive_0023_sync" in groups
    for name in ("model", "embodied_prior"):
        assert set(result[name]) == set(METRIC_NAMES)
        # Per-image means of the frames' own metrics.
        for metric in METRIC_NAMES:
            mean = np.mean([f[name][metric] for f in result["frames"]])
            assert result[name][metric] == pytest.approx(mean)
    assert result["model"] != pytest.approx(result["embodied_prior"])
    assert result["uncertainty"]["num_images"] == 9
    assert result["uncertainty"]["abs_rel"]["ause"] >= 0.0

    # One frame's prior scored by hand (Garg crop, 1e-3 < gt < 80, clipped prediction) from
    # the embodied depth the estimator feeds the network, with the nominal 1.65 m plane.
    from data_pipelines.kitti.embodied_eval import load_kitti_frames
    from data_pipelines.kitti.frames import load_ground_truth, read_rgb

    frame = next(f for f in load_kitti_frames(samples) if f.group != "object")
    record = next(f for f in result["frames"] if f["id"] == frame.frame_id)
    rgb = read_rgb(frame.image_path)
    labels = read_label_png(samples / "labels_espnetv2" / (frame.frame_id + ".png"))
    prediction = DepthEstimator.from_checkpoint(workdir, log=None).predict(
        rgb, frame.calibration, labels=labels
    )
    gt = load_ground_truth(frame, rgb.shape[:2])
    valid = (gt > 1e-3) & (gt < 80.0) & garg_crop_mask(*gt.shape)
    prior = np.clip(prediction.embodied_depth, 1e-3, 80.0)[valid]
    expected = compute_depth_metrics(prior, gt[valid])
    assert record["embodied_prior"] == pytest.approx(expected, rel=1e-6)
    model = compute_depth_metrics(np.clip(prediction.depth, 1e-3, 80.0)[valid], gt[valid])
    assert record["model"] == pytest.approx(model, rel=1e-6)

    # Per class on the labels the inputs were built from: the frame's road by hand, and the
    # pooled value the mean over the frames that hold the class.
    road = valid & (labels == 7)
    road_rel = np.abs(np.clip(prediction.depth, 1e-3, 80.0) - gt)[road] / gt[road]
    assert record["per_class"]["road"] == pytest.approx(float(np.mean(road_rel)), rel=1e-5)
    prior_rel = np.abs(np.clip(prediction.embodied_depth, 1e-3, 80.0) - gt)[road] / gt[road]
    assert record["embodied_prior_per_class"]["road"] == pytest.approx(
        float(np.mean(prior_rel)), rel=1e-5
    )
    for key in ("per_class", "embodied_prior_per_class"):
        assert list(result[key]) == list(EVAL_CLASS_NAMES)
        for name in EVAL_CLASS_NAMES:
            values = [f[key][name] for f in result["frames"] if f[key][name] is not None]
            assert result["per_class_images"][name] == len(values)
            if values:
                assert result[key][name] == pytest.approx(np.mean(values))
            else:
                assert result[key][name] is None
    assert result["per_class_images"]["road"] == 9 and result["per_class_images"]["person"] > 0


def test_kitti_frames_options_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="--kitti-root is required"):
        evaluate.main(["--workdir", str(tmp_path), "--dataset", "kitti_frames"])
    with pytest.raises(ValueError, match="--labels-root only apply to --dataset kitti_frames"):
        evaluate.main(["--workdir", str(tmp_path), "--labels-root", str(tmp_path)])
    with pytest.raises(ValueError, match="--split does not apply"):
        evaluate.main(
            ["--workdir", str(tmp_path), "--dataset", "kitti_frames", "--kitti-root", "x"]
            + ["--split", "test"]
        )
