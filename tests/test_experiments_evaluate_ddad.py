"""``experiments.evaluate --dataset ddad``: a tiny trained run on DDAD scene_02 CAMERA_01.

The run is trained for two steps, evaluated with the ESPNetv2 labels, and the JSON is
checked against the DDAD protocol applied directly to the saved predictions; one
prediction is recomputed from the building blocks (resized image and K, labels, embodied
depth, the trainer's text path) to check what the model was given.
"""

import json
import pathlib

import numpy as np
import pytest

from ed_jax import cli
from ed_jax.experiment.trained import load_trained
from experiments import evaluate


@pytest.fixture(scope="module")
def shared_inputs():
    from tests.helpers import require_shared

    samples = require_shared("data", "ddad_samples")
    onnx = require_shared("models", "espnetv2_cityscapes", "espnetv2_cityscapes.onnx")
    return samples, onnx


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    from data_pipelines.sources import open_source
    from ed_jax.experiment.run import run_experiment
    from experiments.configs import get_config

    # p_text 0: only the image step is compiled (the test budget); the text VAE still
    # conditions the image branch, so the text path is exercised at evaluation.
    config = get_config("tiny", {"total_steps": 2, "p_text": 0.0})
    path = tmp_path_factory.mktemp("tiny_run")
    run_experiment(
        config,
        path,
        open_source(config),
        eval_splits=(),
        figures=False,
        progress=False,
        log=lambda _: 0,
    )
    return path


@pytest.fixture(scope="module")
def evaluated(workdir, shared_inputs, tmp_path_factory):
    samples, onnx = shared_inputs
    out_dir = tmp_path_factory.mktemp("ddad_eval")
    argv = [
        "--workdir", str(workdir), "--dataset", "ddad",
        "--ddad-root", str(samples / "dgp_test_scene"), "--cameras", "CAMERA_01",
        "--scenes", "scene_02", "--masks", str(samples / "masks"),
        "--segmenter", f"onnx:{onnx}", "--batch-size", "2",
        "--save-predictions", str(out_dir / "predictions"), "--out", str(out_dir / "m.json"),
    ]  # fmt: skip
    assert evaluate.main(argv) == 0
    return json.loads((out_dir / "m.json").read_text()), out_dir / "predictions"


def _frames(samples):
    from data_pipelines.ddad.frames import iter_ddad_frames

    return list(
        iter_ddad_frames(
            samples / "dgp_test_scene",
            "val",
            ["CAMERA_01"],
            masks_dir=samples / "masks",
            scenes=["scene_02"],
        )
    )


def test_json_structure(evaluated):
    from ed_jax.eval.metrics import METRIC_NAMES
    from ed_jax.eval.protocols import DDAD

    result, predictions = evaluated
    assert result["dataset"] == "ddad"
    assert result["protocol"] == DDAD.describe()
    assert result["protocol"]["max_depth"] == 200.0 and result["protocol"]["crop"] == "none"
    assert result["num_frames"] == 3 and result["skipped"] == 0
    assert list(result["per_camera"]) == ["CAMERA_01"]
    assert result["per_camera"]["CAMERA_01"]["count"] == 3
    assert result["pooled"]["count"] == 3
    assert set(METRIC_NAMES) <= set(result["pooled"])
    keys = [f"scene_02/{i:05d}/CAMERA_01" for i in range(3)]
    assert sorted(result["frames"]) == keys
    assert sorted(result["texts"]) == keys and all(result["texts"].values())
    assert result["split"] == "val" and result["cameras"] == ["CAMERA_01"]
    assert result["step"] == 2
    assert result["input"]["image_size"] == [32, 64]
    for key in keys:
        assert np.load(predictions / f"{key}.npy").shape == (32, 64)


def test_metrics_equal_the_protocol_on_the_saved_predictions(evaluated, shared_inputs):
    from ed_jax.eval.ddad_protocol import evaluate_ddad

    result, predictions = evaluated
    frames = _frames(shared_inputs[0])
    items = [(f.camera, np.load(predictions / f"{f.key}.npy"), f.ground_truth()) for f in frames]
    direct = evaluate_ddad(items)
    for name, value in direct["pooled"].items():
        assert result["pooled"][name] == pytest.approx(value, rel=1e-12), name
        assert result["per_camera"]["CAMERA_01"][name] == pytest.approx(
            direct["per_camera"]["CAMERA_01"][name], rel=1e-12
        )
    # Per image, then averaged: the pooled value is the mean of the three frames'.
    per_frame = [result["frames"][f.key]["abs_rel"] for f in frames]
    assert result["pooled"]["abs_rel"] == pytest.approx(np.mean(per_frame), rel=1e-12)
    # A tiny model after two steps is poor but real: errors are finite and not constant.
    assert 0.0 < result["pooled"]["abs_rel"] < 10.0
    assert len({round(v, 9) for v in per_frame}) == 3


def test_prediction_is_the_model_on_the_documented_inputs(evaluated, shared_inputs, tmp_path):
    from data_pipelines.ddad.embodied import make_ddad_segmenter, resize_labels
    from data_pipelines.synthetic.derived_fields import compute_text_fields
    from ed_jax.embodied import embodied_depth_stages
    from ed_jax.eval.inference import Predictor
    from ed_jax.geometry import resize_intrinsics
    from ed_jax.text.featurizer import combined_texts, make_featurizer

    result, predictions = evaluated
    samples, onnx = shared_inputs
    frame = _frames(samples)[1]
    run, state, config = load_trained(pathlib.Path(result["workdir"]))
    size = (32, 64)
    assert config.model.max_depth == 80.0 and config.model.use_td and config.model.use_dd
    labels = resize_labels(make_ddad_segmenter(onnx).segment(frame.load_image()), size)
    K = np.asarray(resize_intrinsics(frame.K, frame.image_size, size), np.float32)
    embodied = embodied_depth_stages(
        K, frame.plane_normal, np.float32(frame.plane_offset), labels, max_depth=80.0
    ).scene
    fields = compute_text_fields({"labels": labels}, embodied)
    featurizer = make_featurizer(config)
    texts = combined_texts(
        {k: [v] for k, v in fields.items()},
        use_caption=True,
        use_depth=True,
        tokenizer=featurizer.tokenizer,
    )
    assert texts[0] == result["texts"][frame.key]
    arrays = {
        "image": frame.load_image(size)[None],
        "embodied_depth": np.asarray(embodied, np.float32)[None],
        "text_feature": featurizer.features(["k"], texts, tmp_path / "text.npz"),
    }
    expected = Predictor(run.graphdef, batch_size=1).image_depth(state, arrays)[0]
    saved = np.load(predictions / f"{frame.key}.npy")
    np.testing.assert_allclose(saved, expected, rtol=1e-4, atol=1e-4)
    # The embodied depth input matters: without it the prediction moves.
    arrays["embodied_depth"] = np.zeros_like(arrays["embodied_depth"])
    moved = Predictor(run.graphdef, batch_size=1).image_depth(state, arrays)[0]
    assert np.abs(moved - expected).max() > 1e-3


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--dataset", "ddad"], "--ddad-root is required with --dataset ddad"),
        (["--cameras", "CAMERA_01"], "--cameras only apply to --dataset ddad"),
        (["--dataset", "ddad", "--ddad-root", "DGP", "--segmenter", "bogus"],
         "neither 'espnetv2', 'onnx:PATH' nor a label folder"),
        (["--dataset", "ddad", "--ddad-root", "DGP", "--segmenter", "SEG", "--split", "tset"],
         "split must be one of"),
        (["--dataset", "ddad", "--ddad-root", "DGP", "--segmenter", "SEG", "--cameras", "CAM_9"],
         "no frames for cameras ['CAM_9']"),
        (["--dataset", "ddad", "--ddad-root", "DGP", "--segmenter", "SEG", "--batch-size", "0"],
         "batch_size must be an int >= 1, got 0"),
        (["--dataset", "ddad", "--ddad-root", "DGP", "--segmenter", "nowhere:x"],
         "segmenter spec 'nowhere:x' is neither"),
    ],
)  # fmt: skip
def test_bad_flags_end_in_one_line(workdir, shared_inputs, extra, message, capsys, monkeypatch):
    samples, onnx = shared_inputs
    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)
    extra = [
        str(samples / "dgp_test_scene") if a == "DGP" else f"onnx:{onnx}" if a == "SEG" else a
        for a in extra
    ]
    with pytest.raises(SystemExit) as exit_info:
        cli.run(evaluate.main, ["--workdir", str(workdir), "--out", "unused.json", *extra])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
