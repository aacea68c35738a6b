"""TFDS builder `ddad` on the sample scenes laid out as a miniature manual directory."""

import cv2
import numpy as np
import pytest
import tensorflow_datasets as tfds

from data_pipelines.ddad import builder as ddad_builder
from data_pipelines.ddad.frames import iter_ddad_frames
from ed_jax.geometry import plane_depth

ROAD, CAR, BUILDING = 7, 26, 11


class BandSegmenter:
    """A deterministic stand-in for a segmentation network: road below 60 % of the height,
    building above, and one car block standing on the road."""

    def segment(self, image, *, image_path=None):
        height, width = image.shape[:2]
        labels = np.full((height, width), BUILDING, np.uint8)
        labels[int(0.6 * height) :] = ROAD
        labels[int(0.5 * height) : int(0.7 * height), int(0.4 * width) : int(0.5 * width)] = CAR
        return labels


@pytest.fixture
def manual_dir(ddad_samples, tmp_path):
    """The official layout: ddad_train_val/ddad.json + scene folders, and masks/."""
    root = tmp_path / "manual" / "ddad_train_val"
    root.mkdir(parents=True)
    (root / "ddad.json").symlink_to(ddad_samples / "dgp_test_scene/scene_dataset_v1.0.json")
    for scene in ("scene_01", "scene_02"):
        (root / scene).symlink_to(ddad_samples / "dgp_test_scene" / scene)
    (tmp_path / "manual" / "masks").symlink_to(ddad_samples / "masks")
    return tmp_path / "manual"


def _prepare(manual_dir, data_dir, **kwargs):
    builder = ddad_builder.Ddad(data_dir=str(data_dir), **kwargs)
    config = tfds.download.DownloadConfig(manual_dir=str(manual_dir))
    builder.download_and_prepare(download_config=config)
    return builder


def test_builder_reads_sample_scenes(manual_dir, ddad_samples, tmp_path):
    config = ddad_builder.DdadConfig(name="camera_01", cameras=("CAMERA_01",))
    builder = _prepare(manual_dir, tmp_path / "data", config=config, segmenter=BandSegmenter())
    source = builder.as_data_source(split="validation")
    # Both scenes are in the val split of the test dataset: 3 samples each.
    assert len(source) == 6 and len(builder.as_data_source(split="train")) == 6
    examples = {
        (e["scene"].decode(), int(e["sample_index"])): e for e in (source[i] for i in range(6))
    }
    example = examples[("scene_02", 1)]
    assert example["camera"] == b"CAMERA_01"
    assert example["image"].shape == (384, 640, 3) and example["image"].dtype == np.uint8

    frames = iter_ddad_frames(
        manual_dir / "ddad_train_val", "val", ["CAMERA_01"], masks_dir=ddad_samples / "masks"
    )
    (frame,) = [f for f in frames if f.key == "scene_02/00001/CAMERA_01"]
    expected_image = cv2.resize(frame.load_image(), (640, 384), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(example["image"], expected_image)
    np.testing.assert_allclose(example["K"], frame.intrinsics((384, 640)), rtol=1e-6)
    np.testing.assert_allclose(example["K_full"], frame.K, rtol=1e-6)
    assert example["plane_offset"] == pytest.approx(1.5617, abs=1e-4)

    # Ground truth at both resolutions, stored exactly.
    assert example["depth_full"].dtype == np.float32
    np.testing.assert_array_equal(example["depth_full"], frame.ground_truth())
    np.testing.assert_array_equal(example["depth"], frame.ground_truth((384, 640)))

    # Embodied depth on the stand-in's road equals the plane depth of the stored camera.
    labels, embodied = example["labels"], example["embodied_depth"]
    assert labels.shape == embodied.shape == (384, 640)
    plane, valid = plane_depth(
        example["K"], example["plane_normal"], example["plane_offset"], 384, 640, max_depth=200.0
    )
    road = (labels == ROAD) & np.asarray(valid)
    assert road.mean() > 0.3
    np.testing.assert_allclose(embodied[road], np.asarray(plane)[road], rtol=1e-5)
    assert np.all(embodied > 0)  # the scene stage is dense
    assert b"road" in example["caption"].lower() and b"car" in example["caption"].lower()
    assert example["depth_text"].startswith(b"This object seems to be")


def test_no_embodied_config_and_instructions(manual_dir, tmp_path):
    builder = _prepare(
        manual_dir,
        tmp_path / "data",
        config=ddad_builder.DdadConfig(
            name="plain", cameras=("CAMERA_09",), embodied=False, captions=False
        ),
    )
    source = builder.as_data_source(split="train")
    assert len(source) == 3  # only scene_02 has CAMERA_09
    example = source[0]
    assert example["caption"] == b"" and not example["embodied_depth"].any()
    depth = example["depth"]
    # The self-occlusion mask (18 % of CAMERA_09 is the car) is applied.
    mask = cv2.imread(str(manual_dir / "masks/09.png"), cv2.IMREAD_GRAYSCALE)
    mask = cv2.resize(mask, (640, 384), interpolation=cv2.INTER_NEAREST)
    assert depth.max() > 20 and not depth[mask == 0].any()

    (tmp_path / "empty").mkdir()
    with pytest.raises(AssertionError, match="ddad_train_val"):
        _prepare(tmp_path / "empty", tmp_path / "data2", config="no_embodied")
    with pytest.raises(ValueError, match="segmenter"):  # the bundled ESPNetv2 is the default
        _prepare(manual_dir, tmp_path / "data3", config="default", segmenter=None)
    with pytest.raises(ValueError, match="captions"):
        ddad_builder.DdadConfig(name="bad", embodied=False, captions=True)
