"""Label sets and the plug-and-play segmenters (label files, ONNX)."""

import cv2
import numpy as np
import pytest

from data_pipelines.kitti.frames import read_rgb
from ed_jax.embodied import (
    CITYSCAPES_LABELS,
    TRAIN_ID_TO_LABEL_ID,
    LabelFileSegmenter,
    LabelGroups,
    OnnxSegmenter,
    OnnxSegmenterConfig,
    colorize_labels,
    label_mask,
    make_segmenter,
    train_ids_to_label_ids,
)
from ed_jax.embodied.segmenter import read_label_png


def test_cityscapes_table_and_train_id_order():
    assert len(CITYSCAPES_LABELS) == 34
    assert [label.label_id for label in CITYSCAPES_LABELS] == list(range(34))
    # The order stated by the ESPNetv2 model's README (and every 19-class Cityscapes model).
    assert TRAIN_ID_TO_LABEL_ID == (
        7,
        8,
        11,
        12,
        13,
        17,
        19,
        20,
        21,
        22,
        23,
        24,
        25,
        26,
        27,
        28,
        31,
        32,
        33,
    )
    road = CITYSCAPES_LABELS[7]
    assert (road.name, road.train_id, road.color) == ("road", 0, (128, 64, 128))
    np.testing.assert_array_equal(
        train_ids_to_label_ids(np.array([0, 10, 18, 19, 255])), [7, 23, 33, 0, 0]
    )
    np.testing.assert_array_equal(colorize_labels(np.array([[26]], np.uint8))[0, 0], [0, 0, 142])


def test_default_groups_are_the_papers():
    groups = LabelGroups()
    assert groups.road == {7}
    assert groups.flat_ground == {6, 7, 8, 9, 10, 22}
    assert groups.sky == {23}
    assert {26, 24, 11, 17, 21} <= groups.vertical
    assert not groups.vertical & (groups.flat_ground | groups.sky)
    labels = np.array([[7, 8, 23], [26, 0, 22]], np.uint8)
    np.testing.assert_array_equal(
        label_mask(labels, groups.flat_ground), [[True, True, False], [False, False, True]]
    )


def test_groups_reject_overlaps_and_bad_ids():
    with pytest.raises(ValueError, match="overlap"):
        LabelGroups(vertical=frozenset({7, 26}))
    with pytest.raises(ValueError, match="road"):
        LabelGroups(road=frozenset({300}))
    with pytest.raises(ValueError, match="labels"):
        label_mask(np.array([-1, 5]), frozenset({5}))


def test_label_file_segmenter_reads_the_map_at_the_same_relative_path(tmp_path):
    images, labels_root = tmp_path / "images", tmp_path / "labels"
    (images / "a" / "b").mkdir(parents=True)
    (labels_root / "a" / "b").mkdir(parents=True)
    image = np.zeros((4, 6, 3), np.uint8)
    labels = np.arange(24, dtype=np.uint8).reshape(4, 6)
    cv2.imwrite(str(images / "a" / "b" / "x.png"), image)
    cv2.imwrite(str(labels_root / "a" / "b" / "x.png"), labels)
    segmenter = make_segmenter(f"files:{labels_root}", image_root=images)
    assert isinstance(segmenter, LabelFileSegmenter)
    got = segmenter.segment(image, image_path=str(images / "a" / "b" / "x.png"))
    np.testing.assert_array_equal(got, labels)
    with pytest.raises(ValueError, match="no label map"):
        segmenter.segment(image, image_path=str(images / "a" / "y.png"))
    with pytest.raises(ValueError, match="image_root"):
        segmenter.segment(image, image_path=str(tmp_path / "elsewhere.png"))
    with pytest.raises(ValueError, match="shape"):
        segmenter.segment(
            np.zeros((5, 6, 3), np.uint8), image_path=str(images / "a" / "b" / "x.png")
        )


def test_bad_segmenter_specs_and_configs():
    with pytest.raises(ValueError, match="spec"):
        make_segmenter("nothing-here", image_root=".")
    with pytest.raises(ValueError, match="model_path"):
        OnnxSegmenter("missing.onnx")
    with pytest.raises(ValueError, match="input_size"):
        OnnxSegmenterConfig(input_size=(0, 384))
    with pytest.raises(ValueError, match="resize"):
        OnnxSegmenterConfig(resize="area")


def test_onnx_segmenter_reproduces_the_shipped_espnetv2_label_maps(kitti_samples, shared_models):
    segmenter = make_segmenter(
        f"onnx:{shared_models / 'espnetv2_cityscapes' / 'espnetv2_cityscapes.onnx'}"
    )
    assert segmenter.config.input_size == (1248, 384)
    agreement = []
    for relative in (
        "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data/0000000000.png",
        "object/training/image_2/000000.png",
    ):  # 1242x375 and 1224x370
        image = read_rgb(kitti_samples / relative)
        labels = segmenter.segment(image)
        shipped = read_label_png(kitti_samples / "labels_espnetv2" / relative)
        assert labels.shape == shipped.shape == image.shape[:2]
        assert labels.dtype == np.uint8
        agreement.append(np.mean(labels == shipped))
        assert (labels == 7).mean() > 0.1  # real road, not a constant map
    assert min(agreement) >= 0.999, agreement
    with pytest.raises(ValueError, match="image"):
        segmenter.segment(np.zeros((32, 32), np.uint8))


def test_the_bundled_espnetv2_is_the_shared_model_and_is_checked_on_load(
    kitti_samples, shared_models, tmp_path, monkeypatch
):
    from ed_jax.embodied import segmenter as segmenter_lib

    shared = shared_models / "espnetv2_cityscapes" / "espnetv2_cityscapes.onnx"
    assert segmenter_lib.BUNDLED_ESPNETV2.read_bytes() == shared.read_bytes()
    assert segmenter_lib.file_sha256(shared) == segmenter_lib.ESPNETV2_SHA256
    notice = segmenter_lib.BUNDLED_ESPNETV2.parent / "NOTICE.md"
    assert segmenter_lib.ESPNETV2_SHA256 in notice.read_text() and "MIT" in notice.read_text()
    # "espnetv2" needs no path: the shipped label maps come out of the bundled model.
    relative = "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data/0000000000.png"
    labels = make_segmenter("espnetv2").segment(read_rgb(kitti_samples / relative))
    shipped = read_label_png(kitti_samples / "labels_espnetv2" / relative)
    assert np.mean(labels == shipped) >= 0.999
    # A damaged install is refused with the sha256 it found, before onnxruntime reads it.
    damaged = tmp_path / "espnetv2_cityscapes.onnx"
    damaged.write_bytes(shared.read_bytes()[:-10])
    monkeypatch.setattr(segmenter_lib, "BUNDLED_ESPNETV2", damaged)
    segmenter_lib.bundled_espnetv2_path.cache_clear()
    try:
        with pytest.raises(ValueError, match="has sha256 .* expected 65ed95da"):
            make_segmenter("espnetv2")
    finally:
        segmenter_lib.bundled_espnetv2_path.cache_clear()
