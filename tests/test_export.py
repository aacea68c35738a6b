"""Exported inference (StableHLO, ONNX) computes what the JAX predictor computes.

A tiny run is trained for two steps; its inference function is exported through
``python -m experiments.export`` (its ``main``) to StableHLO and to ONNX, and both are run
on the model inputs of a real KITTI frame (embodied depth and text feature built as in
training) and compared with `ed_jax.eval.inference.Predictor.image_depth`.
"""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.export import INSTALL_JAX2ONNX, load_stablehlo, read_sidecar
from experiments import export as export_script
from tests.helpers import REPO_ROOT, require_shared

FRAME = "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data/0000000000.png"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(workdir, run, state, config) of a two-step tiny run, with small's prior trust."""
    from data_pipelines.sources import open_source
    from ed_jax.experiment.run import run_experiment
    from ed_jax.experiment.trained import load_trained
    from experiments.configs import get_config

    workdir = tmp_path_factory.mktemp("export_run")
    config = get_config("tiny", {"total_steps": 2, "p_text": 0.0, "model.prior_trust": True})
    run_experiment(
        config, workdir, open_source(config), eval_splits=(), figures=False, progress=False,
        log=lambda _: 0,
    )  # fmt: skip
    run, state, config = load_trained(workdir)
    return workdir, run, state, config


@pytest.fixture(scope="module")
def kitti_arrays(trained):
    """Batch-1 model inputs of a real KITTI frame for the tiny run, and the JAX prediction."""
    from ed_jax.eval.inference import Predictor
    from ed_jax.predict import frame_inputs, read_frame
    from ed_jax.text.featurizer import make_featurizer
    from ed_jax.text.text_features import encode_texts

    samples = require_shared("data", "kitti_samples")
    _, run, state, config = trained
    frame = read_frame(
        samples / FRAME, samples / "raw/2011_09_26", labels=samples / "labels_espnetv2" / FRAME
    )
    featurizer = make_featurizer(config)
    inputs = frame_inputs(frame, config, tokenizer=featurizer.tokenizer)
    assert inputs["text"], "the tiny preset uses text: T_combined must not be empty"
    arrays = {
        "image": inputs["image"][None],
        "embodied_depth": inputs["embodied_depth"][None],
        "text_feature": encode_texts(
            featurizer.encoder, featurizer.tokenizer, [inputs["text"]], batch_size=1
        ),
    }
    reference = Predictor(run.graphdef, batch_size=1).image_depth(state, arrays)
    return arrays, reference


def _export(workdir, fmt, out, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.run(export_script.main, ["--checkpoint", str(workdir), "--format", fmt, "--out", out])
    assert exit_info.value.code == 0, capsys.readouterr().err
    return capsys.readouterr().out


def _check_sidecar(path, fmt, config, state):
    meta = read_sidecar(path)
    h, w = config.model.image_size
    assert meta["format"] == fmt
    assert [(i["name"], i["shape"], i["dtype"]) for i in meta["inputs"]] == [
        ("image", ["batch", h, w, 3], "uint8"),
        ("embodied_depth", ["batch", h, w], "float32"),
        ("text_feature", ["batch", config.model.text_feature_dim], "float32"),
    ]
    assert meta["image_size"] == [h, w] and meta["max_depth"] == config.model.max_depth
    assert meta["uses_text"] is True and meta["step"] == int(state.step) == 2
    assert meta["config"]["model"]["image_size"] == [h, w]
    return meta


def test_stablehlo_export_matches_the_jax_predictor(trained, kitti_arrays, tmp_path, capsys):
    workdir, _, state, config = trained
    arrays, reference = kitti_arrays
    out = tmp_path / "model.stablehlo"
    printed = _export(workdir, "stablehlo", str(out), capsys)
    assert "step 2" in printed and str(out) in printed
    _check_sidecar(out, "stablehlo", config, state)
    predict = load_stablehlo(out)
    assert predict.input_names == ("image", "embodied_depth", "text_feature")
    depth = predict(arrays["image"], arrays["embodied_depth"], arrays["text_feature"])
    assert depth.shape == reference.shape == (1, *config.model.image_size)
    assert depth.dtype == np.float32
    assert np.abs(depth - reference).max() <= 1e-5
    # The batch dimension is symbolic: two frames in one call, each as alone.
    flipped = {k: np.concatenate([v, v[:, ::-1] if v.ndim > 2 else v]) for k, v in arrays.items()}
    batch = predict(flipped["image"], flipped["embodied_depth"], flipped["text_feature"])
    assert batch.shape == (2, *config.model.image_size)
    assert np.abs(batch[0] - reference[0]).max() <= 1e-5
    assert np.abs(batch[1] - batch[0]).max() > 1e-3  # the flipped frame is a different input
    with pytest.raises(InputError, match="text_feature must be float32"):
        predict(arrays["image"], arrays["embodied_depth"], arrays["text_feature"].astype(int))


@pytest.fixture(scope="module")
def onnx_model(trained, tmp_path_factory):
    """An ONNX export of the tiny run through the script (skipped without jax2onnx)."""
    pytest.importorskip("jax2onnx", reason=f"--format onnx needs jax2onnx: {INSTALL_JAX2ONNX}")
    out = tmp_path_factory.mktemp("onnx") / "model.onnx"
    argv = ["--checkpoint", str(trained[0]), "--format", "onnx", "--out", str(out)]
    assert export_script.main(argv) == 0
    return out


def test_onnx_export_matches_the_jax_predictor(trained, kitti_arrays, onnx_model):
    import onnxruntime as ort

    _, _, state, config = trained
    arrays, reference = kitti_arrays
    meta = _check_sidecar(onnx_model, "onnx", config, state)
    assert meta["converter"].startswith("jax2onnx ")
    session = ort.InferenceSession(str(onnx_model), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == [i["name"] for i in meta["inputs"]]
    assert session.get_inputs()[0].type == "tensor(uint8)"
    depth = session.run(["depth"], arrays)[0]
    assert depth.shape == reference.shape and depth.dtype == np.float32
    assert np.abs(depth - reference).max() <= 1e-3
    two = {k: np.concatenate([v, v]) for k, v in arrays.items()}  # the batch is symbolic
    assert np.abs(session.run(["depth"], two)[0] - reference[0]).max() <= 1e-3


def _load_example(name):
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_example_runs_the_onnx_model_on_a_kitti_frame(
    kitti_arrays, onnx_model, tmp_path, capsys, monkeypatch
):
    import cv2

    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)
    _, reference = kitti_arrays
    samples = require_shared("data", "kitti_samples")
    out = tmp_path / "depth.png"
    argv = ["--model", str(onnx_model), "--image", str(samples / FRAME), "--camera",
            str(samples / "raw/2011_09_26"), "--labels", str(samples / "labels_espnetv2" / FRAME),
            "--out", str(out)]  # fmt: skip
    with pytest.raises(SystemExit) as exit_info:
        cli.run(_load_example("onnx_predict").main, argv)
    assert exit_info.value.code == 0, capsys.readouterr().err
    png = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (375, 1242)
    # The tiny run trained on synthetic roads (no crop): its depth is resized to the image.
    expected = cv2.resize(reference[0], (1242, 375), interpolation=cv2.INTER_LINEAR)
    assert np.abs(png / 256.0 - expected).max() <= 1e-3 + 0.5 / 256


def test_the_example_agrees_with_experiments_predict_end_to_end(
    trained, onnx_model, tmp_path, capsys, monkeypatch
):
    """The same frame and camera, no other file: both segment it with the bundled ESPNetv2,
    build the inputs and resize the depth back; only the network differs (onnxruntime vs JAX)."""
    from experiments import predict as predict_script

    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)
    samples = require_shared("data", "kitti_samples")
    image, camera = samples / FRAME, samples / "raw/2011_09_26"
    onnx_png, jax_png = tmp_path / "onnx.png", tmp_path / "jax.png"
    argv = ["--model", str(onnx_model), "--image", str(image), "--camera", str(camera),
            "--out", str(onnx_png)]  # fmt: skip
    with pytest.raises(SystemExit) as exit_info:
        cli.run(_load_example("onnx_predict").main, argv)
    assert exit_info.value.code == 0, capsys.readouterr().err
    argv = ["--image", str(image), "--camera", str(camera), "--checkpoint", str(trained[0]),
            "--out", str(jax_png), "--npy", "--no-progress"]  # fmt: skip
    with pytest.raises(SystemExit) as exit_info:
        cli.run(predict_script.main, argv)
    assert exit_info.value.code == 0, capsys.readouterr().err
    onnx_depth = _load_example("onnx_predict").predict(onnx_model, image, camera)["depth"]
    jax_depth = np.load(jax_png.with_suffix(".npy"), allow_pickle=False)
    assert onnx_depth.shape == jax_depth.shape == (375, 1242)
    assert np.abs(onnx_depth - jax_depth).max() <= 1e-3
    import cv2

    pngs = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(int) for p in (onnx_png, jax_png)]
    assert np.abs(pngs[0] - pngs[1]).max() <= 1  # one 1/256 m step where rounding differs


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--format", "tflite"], "--format must be one of stablehlo, onnx, got 'tflite'"),
        (["--checkpoint", "{empty}"], "has no config.json"),
        (["--out", "{tmp}"], "is a folder"),
    ],
)
def test_bad_input_ends_in_one_line_naming_the_flag(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(json.dumps({"name": "tiny"}))
    (tmp_path / "empty").mkdir()
    flags = {"--checkpoint": str(tmp_path / "run"), "--format": "stablehlo",
             "--out": str(tmp_path / "m.stablehlo")}  # fmt: skip
    for flag, value in zip(argv[::2], argv[1::2], strict=True):
        flags[flag] = value.format(empty=tmp_path / "empty", tmp=tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.run(export_script.main, [x for kv in flags.items() for x in kv])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and "Traceback" not in err
    assert len(err.splitlines()) == 1 and message in err, err
    if "--checkpoint" in argv:
        assert str(tmp_path / "empty") in err


def test_load_stablehlo_names_a_file_that_is_not_an_export(tmp_path):
    bad = tmp_path / "model.stablehlo"
    bad.write_bytes(b"\x00\x01 not a flatbuffer")
    with pytest.raises(InputError, match="is not a serialised jax.export model"):
        load_stablehlo(bad)
    with pytest.raises(InputError, match="does not exist"):
        load_stablehlo(tmp_path / "missing")


def test_onnx_without_the_converter_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    from ed_jax.export import export_onnx

    monkeypatch.setitem(sys.modules, "jax2onnx", None)  # import jax2onnx -> ImportError
    with pytest.raises(InputError, match="--no-deps jax2onnx==0.17.1"):
        export_onnx(tmp_path / "no_run", tmp_path / "m.onnx")
