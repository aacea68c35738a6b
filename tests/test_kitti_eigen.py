"""KITTI Eigen builder and validator on the real sample frames, laid out as a miniature
manual-download folder (symlinks) with a miniature split file made here."""

import math
import pathlib

import cv2
import numpy as np
import pytest
import tensorflow_datasets as tfds

import data_pipelines  # noqa: F401  (registers the builders)
from data_pipelines.input_pipeline import make_input_pipeline, normalize_example
from data_pipelines.kitti.eigen import KittiEigenConfig, decode_depth_png
from data_pipelines.kitti.layout import packaged_split_file, read_split_file
from data_pipelines.kitti.validate import format_report, main, validate
from tests.helpers import D00, D23, DATE, make_manual_dir


@pytest.fixture
def manual_dir(kitti_samples, tmp_path):
    """raw/ with per-file links, one annotated map, label maps; the split lists 4 frames."""
    return make_manual_dir(kitti_samples, tmp_path)


def test_shipped_split_lists_have_the_benchmark_counts():
    train = read_split_file(packaged_split_file("train"))
    test = read_split_file(packaged_split_file("test"))
    assert len(train) == 23158
    assert len(test) == 697
    assert sum(e.groundtruth is not None for e in test) == 652
    assert test[0].date == "2011_09_26" and test[0].drive == "2011_09_26_drive_0002_sync"


def _build(manual_dir, tmp_path, **config):
    root, split_file = manual_dir
    config = KittiEigenConfig(name="mini", split_files={"test": str(split_file)}, **config)
    builder = tfds.builder("kitti_eigen", config=config, data_dir=tmp_path / "tfds")
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=str(root)))
    return builder.as_data_source(split="test")


def test_builder_reads_real_frames_with_annotated_or_projected_depth(
    manual_dir, kitti_samples, tmp_path
):
    from ed_jax.geometry import project_velodyne, read_kitti_raw_calibration, read_velodyne_bin

    source = _build(manual_dir, tmp_path)
    assert len(source) == 4
    examples = [normalize_example(source[i]) for i in range(4)]
    assert [e["depth_source"] for e in examples] == [
        "annotated",
        "velodyne_raw",
        "velodyne_projected",
        "velodyne_raw",
    ]
    raw = kitti_samples / "raw" / DATE
    first = examples[0]
    assert first["image"].shape == (375, 1242, 3) and first["image"].dtype == np.uint8
    expected = decode_depth_png(raw / D23 / "proj_depth/velodyne_raw/image_02/0000000000.png")
    np.testing.assert_array_equal(first["depth"], expected)
    assert 15_000 < (first["depth"] > 0).sum() < 25_000
    assert first["K"][0, 0] == pytest.approx(721.5377, rel=1e-6)
    assert first["plane_offset"] == pytest.approx(1.65, abs=0.01)
    np.testing.assert_allclose(first["plane_normal"], [0, 1, 0], atol=1e-6)

    projected = examples[2]
    calibration = read_kitti_raw_calibration(raw)
    scan = read_velodyne_bin(raw / D00 / "velodyne_points/data/0000000000.bin")
    reference = project_velodyne(scan, calibration.velo_to_image, 375, 1242)
    # Stored as uint16 / 256: exact to 1/512 m.
    np.testing.assert_allclose(projected["depth"], reference, atol=1 / 512 + 1e-6)
    valid = projected["depth"][projected["depth"] > 0]
    assert 15_000 < valid.size < 25_000 and 2.0 < valid.min() and valid.max() < 120.0
    # Decoded RGB equals the PNG read with OpenCV (BGR) reversed.
    import cv2

    bgr = cv2.imread(str(raw / D23 / "image_02/data/0000000000.png"))
    np.testing.assert_array_equal(first["image"], bgr[..., ::-1])

    batch = next(make_input_pipeline(source, batch_size=2, seed=0, train=True, crop="kb"))
    assert batch["image"].shape == (2, 352, 1216, 3) and batch["depth"].shape == (2, 352, 1216)


def test_builder_with_labels_captions_and_embodied_depth(manual_dir, tmp_path):
    source = _build(manual_dir, tmp_path, with_labels=True, captions="captioner", with_derived=True)
    example = normalize_example(source[0])
    assert example["labels"].shape == (375, 1242) and example["labels"].dtype == np.uint8
    assert (example["labels"] == 7).mean() > 0.1
    assert example["embodied_depth"].shape == (375, 1242)
    assert np.all(example["embodied_depth"] > 0)
    # Road pixels carry the nominal plane's depth: compare with the projected LiDAR there.
    road = (example["labels"] == 7) & (example["depth"] > 0) & (example["depth"] < 30)
    ratio = example["embodied_depth"][road] / example["depth"][road]
    assert abs(np.median(ratio) - 1) < 0.1
    assert example["caption"].startswith("A ")
    assert "m away" in example["depth_text"]


def test_builder_stores_the_plane_estimated_from_each_frames_labels(manual_dir, tmp_path):
    from ed_jax.embodied.plane_estimation import estimate_plane
    from ed_jax.geometry import (
        plane_depth,
        plane_from_height_pitch_roll,
        read_kitti_raw_calibration,
        translate_plane,
    )

    root, _ = manual_dir
    calibration = read_kitti_raw_calibration(root / "raw" / DATE)
    K = np.asarray(calibration.K, np.float64)
    # Frame 1's label map becomes a straight road 3 m either side of the camera on the plane
    # of a camera pitched 1.2° down (known geometry); the other frames keep ESPNetv2's labels.
    pitch = math.radians(1.2)
    true_normal, true_offset = translate_plane(
        *plane_from_height_pitch_roll(1.65, pitch), calibration.cam2_offset
    )
    true_normal = np.asarray(true_normal, np.float64)
    depth, valid = plane_depth(K.astype(np.float32), true_normal, float(true_offset), 375, 1242, 60)
    v, u = np.mgrid[0:375, 0:1242]
    points = (
        np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T * np.asarray(depth)[..., None]
    )
    road = np.asarray(valid) & (np.abs(points[..., 0]) < 3.0)
    labels = np.where(road, 7, 8).astype(np.uint8)
    label_file = root / "labels" / DATE / D23 / "image_02" / "data" / "0000000001.png"
    label_file.unlink()  # a link to the shared file
    cv2.imwrite(str(label_file), labels)

    source = _build(manual_dir, tmp_path, with_labels=True, with_derived=True, plane="estimated")
    examples = [normalize_example(source[i]) for i in range(4)]
    nominal = translate_plane(*plane_from_height_pitch_roll(1.65), calibration.cam2_offset)
    for example in examples:
        estimate = estimate_plane(example["labels"], example["K"], *nominal)
        np.testing.assert_allclose(example["plane_normal"], estimate.normal, atol=1e-6)
        assert example["plane_offset"] == pytest.approx(estimate.offset, abs=1e-6)
        assert bool(example["plane_estimated"]) == (not estimate.fallback)
    known = examples[1]
    assert known["plane_estimated"]
    assert float(known["plane_normal"] @ true_normal) > math.cos(math.radians(0.1))
    # Its embodied road depth is that plane's (stored as uint16 / 256 m).
    near = (labels == 7) & (np.asarray(depth) < 40)
    np.testing.assert_allclose(
        known["embodied_depth"][near], np.asarray(depth)[near], rtol=0.01, atol=1 / 256
    )
    # ESPNetv2's labels of the real frames give no confident estimate: the nominal plane.
    for example in (examples[0], examples[2], examples[3]):
        assert not example["plane_estimated"]
        np.testing.assert_allclose(example["plane_normal"], np.asarray(nominal[0]), atol=1e-6)


def test_validator_reports_a_deliberately_removed_file(manual_dir, capsys):
    root, split_file = manual_dir
    report = validate(root, {"mini": str(split_file)})
    assert report.splits[0].images_found == 4 and report.splits[0].images_missing == []
    assert report.splits[0].groundtruth_found == 1
    assert len(report.splits[0].groundtruth_missing) == 1  # frame 1 lists one, none exists
    removed = root / "raw" / DATE / D23 / "image_02" / "data" / "0000000001.png"
    removed.unlink()  # a link in tmp_path, not the shared file
    (root / "raw" / DATE / "2011_09_26_drive_0099_sync").mkdir()
    report = validate(root, {"mini": str(split_file)})
    assert report.splits[0].images_found == 3
    assert report.splits[0].images_missing == [str(removed)]
    assert not report.complete
    assert report.extra_drives == [f"{DATE}/2011_09_26_drive_0099_sync"]
    assert D23 in report.downloads and "data_depth_annotated" in report.downloads
    assert report.downloads[D23].endswith("2011_09_26_drive_0023_sync.zip")
    text = format_report(report)
    assert "1 missing" in text and str(removed) in text and "INCOMPLETE" in text
    status = main(["--root", str(root), "--split-file", str(split_file)])
    assert status == 1
    assert str(removed) in capsys.readouterr().out


def test_builder_fails_clearly_on_a_missing_image_and_can_skip_it(manual_dir, tmp_path):
    root, _ = manual_dir
    (root / "raw" / DATE / D23 / "image_02" / "data" / "0000000002.png").unlink()
    with pytest.raises(ValueError, match=r"kitti\.validate"):
        _build(manual_dir, tmp_path)
    source = _build(manual_dir, tmp_path / "skip", skip_missing=True)
    assert len(source) == 3


def test_bad_config_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match="depth_source"):
        tfds.builder(
            "kitti_eigen",
            config=KittiEigenConfig(name="bad", depth_source="lidar"),
            data_dir=tmp_path,
        )
    with pytest.raises(ValueError, match="with_labels"):
        tfds.builder(
            "kitti_eigen",
            config=KittiEigenConfig(name="bad2", with_derived=True),
            data_dir=tmp_path,
        )
    with pytest.raises(ValueError, match="plane must be one of .* got 'lidar'"):
        tfds.builder(
            "kitti_eigen", config=KittiEigenConfig(name="bad3", plane="lidar"), data_dir=tmp_path
        )
    with pytest.raises(ValueError, match="plane='estimated' needs with_labels"):
        tfds.builder(
            "kitti_eigen",
            config=KittiEigenConfig(name="bad4", plane="estimated"),
            data_dir=tmp_path,
        )


def test_split_file_errors_name_the_line(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/x/image_02/data/0.png None\n")
    with pytest.raises(ValueError, match="bad.txt:1: expected 3 fields"):
        read_split_file(bad)
    bad.write_text("0.png None 721.5\n")
    with pytest.raises(ValueError, match="image path must be"):
        read_split_file(bad)
    with pytest.raises(ValueError, match="does not exist"):
        read_split_file(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="split must be one of"):
        packaged_split_file("val")


def test_caption_files_and_segmenter_for_missing_label_maps(
    manual_dir, kitti_samples, shared_models, tmp_path
):
    root, split_file = manual_dir
    # ExpansionNet-style captions: one .txt per image in a mirrored tree.
    for line in split_file.read_text().splitlines():
        image = line.split()[0]
        caption = (root / "captions" / image).with_suffix(".txt")
        caption.parent.mkdir(parents=True, exist_ok=True)
        caption.write_text(f"a street scene ({pathlib.PurePosixPath(image).stem})\n")
    # Frame 2 of drive 0023 loses its label file: the ONNX segmenter makes it.
    (root / "labels" / DATE / D23 / "image_02" / "data" / "0000000002.png").unlink()
    model = shared_models / "espnetv2_cityscapes" / "espnetv2_cityscapes.onnx"
    source = _build(
        manual_dir, tmp_path, with_labels=True, captions="files", segmenter=f"onnx:{model}"
    )
    examples = [normalize_example(source[i]) for i in range(4)]
    assert examples[0]["caption"] == "a street scene (0000000000)"
    import cv2

    shipped = cv2.imread(
        str(kitti_samples / "labels_espnetv2" / "raw" / DATE / D23 / "image_02" / "data"
            / "0000000002.png"),
        cv2.IMREAD_UNCHANGED,
    )  # fmt: skip
    # The shipped maps were made with this model and recipe (its README).
    assert (examples[3]["labels"] == shipped).mean() > 0.99
