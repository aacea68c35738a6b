"""Every command-line entry point: a bad input ends in one line naming it, and exit status 2.

Each case runs the script's ``main`` in this process through ``ed_jax.cli.run`` (what
``python -m experiments.X`` does) with a missing, empty, corrupt, truncated, wrong-typed
or out-of-range input, and checks the exit status, that stderr is one line (argparse's own
errors: a usage line, then the error line), and that the line names the offending thing.
"""

from __future__ import annotations

import importlib
import json
import pathlib

import numpy as np
import pytest

from ed_jax import cli
from ed_jax.errors import InputError, output_directory, read_json_file

MODULES = {
    "train": "experiments.train",
    "evaluate": "experiments.evaluate",
    "ablation": "experiments.ablation",
    "sweep": "experiments.sweep",
    "predict": "experiments.predict",
    "embodied_eval": "experiments.embodied_eval",
    "ddad_embodied": "experiments.ddad_embodied",
    "demo": "experiments.demo",
    "figures_data": "experiments.figures_data",
    "kitti_validate": "data_pipelines.kitti.validate",
    "bench.convolutions": "experiments.bench.convolutions",
    "bench.data": "experiments.bench.data",
    "bench.embodied_depth": "experiments.bench.embodied_depth",
    "bench.model": "experiments.bench.model",
    "bench.plane_depth": "experiments.bench.plane_depth",
    "bench.text": "experiments.bench.text",
    "bench.train": "experiments.bench.train",
    "export": "experiments.export",
}


@pytest.fixture
def files(tmp_path) -> dict[str, pathlib.Path]:
    """Bad input files of every kind, and a run folder with a truncated config.json."""
    out = {}
    out["text"] = tmp_path / "notes.txt"
    out["text"].write_text("not an image, not a model\n")
    out["empty"] = tmp_path / "empty.json"
    out["empty"].write_text("")
    out["truncated_camera"] = tmp_path / "camera.json"
    out["truncated_camera"].write_text('{"fx": 721.5, "fy": 721.5,\n')
    out["nan_calib"] = tmp_path / "000000.txt"
    row = " ".join(["nan"] + ["0.0"] * 11)
    out["nan_calib"].write_text(
        f"P2: {row}\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: {' '.join(['0.0'] * 12)}\n"
    )
    out["bad_onnx"] = tmp_path / "model.onnx"
    out["bad_onnx"].write_bytes(b"\x00\x01 this is not a protobuf")
    out["image"] = tmp_path / "image.png"
    import cv2

    cv2.imwrite(str(out["image"]), np.zeros((32, 64, 3), np.uint8))
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text('{"name": "tiny",\n  "seed"')
    out["truncated_run"] = run
    out["regular_file"] = tmp_path / "a_file"
    out["regular_file"].write_text("x")
    out["missing"] = tmp_path / "missing"
    return out


def run_main(module: str, argv: list[str], capsys, monkeypatch) -> tuple[int, str]:
    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)
    main = importlib.import_module(MODULES[module]).main
    with pytest.raises(SystemExit) as exit_info:
        cli.run(main, argv)
    return exit_info.value.code, capsys.readouterr().err.strip()


CASES = [
    # (module, argv, message); {name} is replaced by files[name]
    ("train", ["--config", "nope", "--workdir", "{missing}"], "'nope'"),
    ("train", ["--config", "tiny", "--workdir", "{regular_file}"], "is an existing file"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "no.such_key=1"],
     "'no.such_key'"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "model.latent_dim=x"],
     "model.latent_dim must be int"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "total_steps=-5"],
     "total_steps"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "p_text=1.5"], "p_text"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "batch_size=0"],
     "batch_size"),
    ("train", ["--config", "tiny", "--workdir", "{missing}", "--set", "novalue"], "key=value"),
    ("train", ["--config", "tiny", "--workdir", "{truncated_run}"], "config.json"),
    ("evaluate", ["--workdir", "{missing}", "--out", "m.json"], "config.json not found"),
    ("evaluate", ["--workdir", "{truncated_run}", "--out", "m.json"], "config.json"),
    ("ablation", ["--config", "tiny", "--workdir", "{missing}", "--rows", "1,9"], "9"),
    ("ablation", ["--config", "tiny", "--workdir", "{missing}", "--rows", "one"], "one"),
    ("sweep", ["--config", "tiny", "--sweep", "nosuch", "--workdir", "{missing}"], "nosuch"),
    ("demo", ["--steps", "0", "--workdir", "{missing}"], "--steps"),
    ("demo", ["--workdir", "{regular_file}"], "is an existing file"),
    ("predict", ["--image", "{missing}", "--camera", "{truncated_camera}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "missing"),
    ("predict", ["--image", "{text}", "--camera", "{truncated_camera}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "notes.txt"),
    ("predict", ["--image", "{image}", "--camera", "{truncated_camera}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "camera.json"),
    ("predict", ["--image", "{image}", "--camera", "{empty}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "empty.json"),
    ("predict", ["--image", "{image}", "--camera", "{nan_calib}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "000000.txt: P2"),
    ("predict", ["--image", "{image}", "--camera", "{missing}", "--labels",
                 "{image}", "--checkpoint", "{missing}", "--out", "o.png"], "missing"),
    ("predict", ["--image", "{image}", "--camera", "{nan_calib}", "--segmenter",
                 "onnx:{bad_onnx}", "--checkpoint", "{missing}", "--out", "o.png"],
     "000000.txt"),
    ("predict", ["--image", "{image}", "--camera", "{nan_calib}", "--labels", "{text}",
                 "--checkpoint", "{missing}", "--out", "o.png", "--camera-height", "-1.6"],
     "-1.6"),
    ("embodied_eval", ["--kitti-root", "{missing}", "--labels-root", "{missing}", "--out",
                       "r.json"], "missing"),
    ("embodied_eval", ["--kitti-root", "{regular_file}", "--segmenter", "onnx:{bad_onnx}",
                       "--out", "r.json"], "a_file"),
    ("ddad_embodied", ["--ddad-root", "{missing}", "--segmenter", "onnx:{bad_onnx}"],
     "missing"),
    ("kitti_validate", ["--root", "{missing}"], "missing"),
    ("kitti_validate", ["--root", "{truncated_run}", "--split-file", "{missing}"], "missing"),
    ("kitti_validate", ["--root", "{truncated_run}", "--list", "-2"], "--list"),
    ("figures_data", ["--height", "0"], "--height"),
    ("bench.data", ["--repeats", "0"], "--repeats"),
    ("bench.embodied_depth", ["--runs", "-1"], "--runs"),
    ("bench.model", ["--presets", "huge"], "huge"),
    ("bench.model", ["--batch", "0"], "--batch"),
    ("bench.plane_depth", ["--runs", "0"], "--runs"),
    ("bench.text", ["--repeats", "0"], "--repeats"),
    ("bench.convolutions", ["--batch-size", "0"], "--batch-size"),
    ("bench.train", ["--config", "huge"], "huge"),
    ("bench.train", ["--batch-size", "0"], "--batch-size"),
    ("export", ["--checkpoint", "{missing}", "--format", "stablehlo", "--out", "m.shlo"],
     "config.json"),
    ("export", ["--checkpoint", "{truncated_run}", "--format", "tflite", "--out", "m"], "tflite"),
    ("predict", ["--image", "{empty}", "--checkpoint", "{missing}", "--out", "o.png"],
     "empty.json"),
]  # fmt: skip


@pytest.mark.parametrize("module, argv, message", CASES, ids=[f"{c[0]}-{i}" for i, c in
                                                              enumerate(CASES)])  # fmt: skip
def test_bad_input_ends_in_one_line_naming_it(module, argv, message, files, capsys, monkeypatch):
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    code, err = run_main(module, argv, capsys, monkeypatch)
    lines = err.splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    # argparse's own errors print the usage first; ours are a single line.
    assert len(lines) == 1 or (lines[0].startswith("usage:") and "error:" in lines[-1]), err
    assert message in lines[-1], err


def test_an_internal_value_error_keeps_its_traceback(monkeypatch):
    """Only InputError (and OS errors about a named path) are the user's; a bug is not hidden."""
    monkeypatch.delenv("ED_JAX_TRACEBACK", raising=False)

    def buggy(argv):
        return np.reshape(np.zeros(3), (2, 2))  # NumPy's ValueError: a bug, not bad input

    with pytest.raises(ValueError, match="cannot reshape"):
        cli.run(buggy, [])


def test_read_json_file_names_the_file_and_the_problem(files):
    with pytest.raises(InputError, match=r"camera\.json.*not valid JSON"):
        read_json_file(files["truncated_camera"], what="camera file")
    with pytest.raises(InputError, match=r"empty\.json.*is empty"):
        read_json_file(files["empty"])
    with pytest.raises(InputError, match="does not exist"):
        read_json_file(files["missing"])
    with pytest.raises(InputError, match="is a directory"):
        read_json_file(files["truncated_run"])
    assert read_json_file(_write(files["missing"], {"a": [1]})) == {"a": [1]}


def test_output_directory_refuses_a_file_and_creates_a_folder(files):
    with pytest.raises(InputError, match="a_file.*is an existing file"):
        output_directory(files["regular_file"], what="--workdir")
    with pytest.raises(InputError, match="a part of the path is a file"):
        output_directory(files["regular_file"] / "sub", what="--workdir")
    made = output_directory(files["missing"] / "a" / "b")
    assert made.is_dir()


def _write(path: pathlib.Path, value) -> pathlib.Path:
    path.write_text(json.dumps(value))
    return path


def test_predict_names_an_onnx_file_that_is_not_a_model(files, tmp_path, capsys, monkeypatch):
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps({"image_height": 32, "image_width": 64, "fx": 50.0, "fy": 50.0, "cx": 32.0,
                    "cy": 16.0, "height": 1.65})
    )  # fmt: skip
    argv = ["--image", str(files["image"]), "--camera", str(camera),
            "--segmenter", f"onnx:{files['bad_onnx']}",
            "--checkpoint", str(files["missing"]), "--out", "o.png"]  # fmt: skip
    code, err = run_main("predict", argv, capsys, monkeypatch)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"{str(files['bad_onnx'])!r} is not an ONNX model" in err


@pytest.mark.parametrize("bad_name", ["../../../../etc/passwd", "/etc/passwd", "rgb/../../x"])
def test_a_dgp_scene_naming_files_outside_its_folder_is_refused(ddad_samples, tmp_path, bad_name):
    from data_pipelines.ddad.dgp_reader import read_scene

    source = next((ddad_samples / "dgp_test_scene" / "scene_01").glob("scene_*.json"))
    scene_dir = tmp_path / "scene_01"
    scene_dir.mkdir()
    (scene_dir / "calibration").symlink_to(source.parent / "calibration")
    content = json.loads(source.read_text())
    (kind, body), *_ = content["data"][0]["datum"].items()
    body["filename"] = bad_name
    scene_json = scene_dir / source.name
    scene_json.write_text(json.dumps(content))
    with pytest.raises(InputError, match=r"points outside the data folder") as error:
        read_scene(scene_json)
    assert bad_name in str(error.value) and source.name in str(error.value)
    # The unmodified scene reads, from the same place.
    scene_json.write_text(source.read_text())
    assert read_scene(scene_json).samples
