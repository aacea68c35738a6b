"""The Python API for your own images: ``DepthEstimator``, on a tiny trained run and a real
KITTI frame; the command-line ``predict`` gives the same depth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from data_pipelines.sources import open_source
from ed_jax import DepthEstimator, geometry
from ed_jax.embodied.segmenter import read_label_png
from ed_jax.experiment.run import run_experiment
from ed_jax.predict import predict_depth
from experiments.configs import get_config
from tests.helpers import REPO_ROOT, require_shared

FRAME = "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data/0000000000.png"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny run trained for 2 steps on the synthetic roads (its work directory)."""
    config = get_config("tiny", {"total_steps": 2})
    workdir = tmp_path_factory.mktemp("tiny_run")
    run_experiment(
        config, workdir, open_source(config), eval_splits=(), figures=False, progress=False,
        log=lambda _: None,
    )  # fmt: skip
    return workdir


@pytest.fixture(scope="module")
def frame():
    samples = require_shared("data", "kitti_samples")
    bgr = cv2.imread(str(samples / FRAME))
    labels = read_label_png(samples / "labels_espnetv2" / FRAME)
    return samples, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), labels


def test_estimator_predicts_depth_at_the_image_size_and_batches(trained, frame):
    samples, rgb, labels = frame
    lines = []
    est = DepthEstimator.from_checkpoint(trained, log=lines.append)
    camera = geometry.read_camera_file(REPO_ROOT / "examples" / "camera.json")  # a CameraSpec
    out = est.predict(rgb, camera, labels=labels)
    assert out.depth.shape == out.std.shape == out.embodied_depth.shape == rgb.shape[:2]
    assert out.depth.dtype == np.float32 and np.isfinite(out.depth).all()
    assert (out.depth > 0).all() and (out.std >= 0).all() and (out.embodied_depth > 0).all()
    assert out.inputs["image"].shape == (*est.config.model.image_size, 3)
    assert out.inputs["text"]  # the tiny row-5 model reads T_combined
    assert len(lines) == 2 and "compiling" in lines[0] and "compiled" in lines[1]  # once
    # A batch gives each image's own prediction, the same as one at a time.
    both = est.predict(
        np.stack([rgb, rgb[:, ::-1].copy()]), camera, labels=[labels, labels[:, ::-1]]
    )
    assert len(both) == 2 and len(lines) == 2
    np.testing.assert_allclose(both[0].depth, out.depth, rtol=1e-5, atol=1e-5)
    assert not np.allclose(both[1].depth, out.depth)
    # The KITTI calibration of the frame's date serves as well (camera 1.65 m above the road),
    # and without labels the bundled ESPNetv2 segments the image.
    calibration = geometry.read_kitti_raw_calibration(samples / "raw" / "2011_09_26")
    segmented = est.predict(rgb, calibration)
    assert segmented.depth.shape == rgb.shape[:2]
    np.testing.assert_allclose(segmented.embodied_depth, out.embodied_depth, rtol=0.05)


def test_the_command_line_predict_is_the_estimator(trained, frame):
    samples, rgb, labels = frame
    via_file = predict_depth(
        samples / FRAME,
        REPO_ROOT / "examples" / "camera.json",
        trained,
        labels=samples / "labels_espnetv2" / FRAME,
    )
    camera = geometry.read_camera_file(REPO_ROOT / "examples" / "camera.json")
    direct = DepthEstimator.from_checkpoint(trained, log=None).predict(rgb, camera, labels=labels)
    np.testing.assert_array_equal(via_file["depth"], direct.depth)
    np.testing.assert_array_equal(via_file["embodied_depth"], direct.embodied_depth)


def test_bad_estimator_inputs_are_named(trained, frame):
    _, rgb, labels = frame
    est = DepthEstimator.from_checkpoint(trained, log=None)
    camera = geometry.read_camera_file(REPO_ROOT / "examples" / "camera.json")
    with pytest.raises(ValueError, match="rgb must be uint8"):
        est.predict(rgb.astype(np.float32), camera, labels=labels)
    with pytest.raises(ValueError, match="labels shape"):
        est.predict(rgb, camera, labels=labels[:10])
    with pytest.raises(ValueError, match="camera must be"):
        est.predict(rgb, 1.65, labels=labels)
    with pytest.raises(ValueError, match="camera height must be > 0, got -1.6"):
        est.predict(rgb, "does-not-matter.txt", labels=labels, camera_height=-1.6)
    with pytest.raises(ValueError, match="batch_size"):
        DepthEstimator.from_checkpoint(trained, batch_size=0)


def _predict_cli(argv, capsys):
    from ed_jax import cli
    from experiments import predict

    with pytest.raises(SystemExit) as exit_info:
        cli.run(predict.main, argv)
    captured = capsys.readouterr()
    return exit_info.value.code, captured.out.strip().splitlines(), captured.err


@pytest.mark.slow
def test_a_folder_a_glob_and_a_video_in_one_command(trained, frame, tmp_path, capsys):
    samples, rgb, _ = frame
    drive = samples / "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data"
    images = sorted(drive.glob("*.png"))[:3]
    folder = tmp_path / "frames"
    folder.mkdir()
    for image in images:
        (folder / image.name).write_bytes(image.read_bytes())
    (folder / "broken.png").write_bytes(b"not a png")  # reported by name and skipped
    camera = str(REPO_ROOT / "examples" / "camera.json")
    out = tmp_path / "depth"
    code, lines, err = _predict_cli(
        ["--image", str(folder), "--camera", camera, "--checkpoint", str(trained),
         "--out", str(out), "--batch-size", "2", "--npy", "--preview", str(tmp_path / "p.mp4"),
         "--no-progress"],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    assert lines[-1].startswith("3 frames, 1 skipped, ") and lines[-1].endswith(" frames/s")
    assert "skipped broken" in err and "compiling" in err
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([f"{i.stem}.png" for i in images] + [f"{i.stem}.npy" for i in images])
    # The folder's depth is the API's depth of the same frame (uint16 = metres × 256).
    png = cv2.imread(str(out / f"{images[0].stem}.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == rgb.shape[:2]
    metres = np.load(out / f"{images[0].stem}.npy")
    np.testing.assert_allclose(png / 256.0, metres, atol=1 / 512 + 1e-6)
    est = DepthEstimator.from_checkpoint(trained, log=None)
    direct = est.predict(rgb, geometry.read_camera_file(camera))  # espnetv2 labels, as above
    np.testing.assert_allclose(metres, direct.depth, rtol=1e-4, atol=1e-4)
    preview = cv2.VideoCapture(str(tmp_path / "p.mp4"))
    assert int(preview.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    ok, first = preview.read()
    assert ok and first.shape[1] > 2 * first.shape[0]  # frame | depth | uncertainty side by side
    preview.release()

    # A quoted glob, and each KITTI frame's own calibration (no --camera).
    code, lines, err = _predict_cli(
        ["--image", str(drive / "000000000[01].png"), "--checkpoint", str(trained),
         "--out", str(tmp_path / "glob"), "--no-progress"],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    assert lines[-1].startswith("2 frames, 0 skipped")
    assert sorted(p.name for p in (tmp_path / "glob").iterdir()) == [
        "0000000000.png",
        "0000000001.png",
    ]

    # A video made from the frames: 000000.png, ... in stream order.
    video = tmp_path / "drive.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (1242, 375))
    for image in images:
        writer.write(cv2.resize(cv2.imread(str(image)), (1242, 375)))
    writer.release()
    code, lines, err = _predict_cli(
        ["--image", str(video), "--camera", camera, "--checkpoint", str(trained),
         "--out", str(tmp_path / "video"), "--batch-size", "2", "--no-progress"],
        capsys,
    )  # fmt: skip
    assert code == 0, err
    assert lines[-1].startswith("3 frames, 0 skipped")
    assert sorted(p.name for p in (tmp_path / "video").iterdir()) == [
        "000000.png",
        "000001.png",
        "000002.png",
    ]
    # A video needs a camera: its frames carry no calibration.
    code, _, err = _predict_cli(
        ["--image", str(video), "--checkpoint", str(trained), "--out", str(tmp_path / "v2")],
        capsys,
    )
    assert code == 2 and "--camera is required for a video" in err
