"""experiments.predict reads cameras from JSON files and KITTI calibrations alike."""

import numpy as np
import pytest

from ed_jax import geometry
from ed_jax.predict import read_camera
from tests.helpers import REPO_ROOT


def test_json_camera_file():
    K, normal, offset, size = read_camera(REPO_ROOT / "examples/camera.json", 1.65)
    np.testing.assert_allclose(K[0, 0], 721.5377, rtol=1e-6)
    np.testing.assert_allclose(normal, [0, 1, 0], atol=1e-7)
    assert offset == pytest.approx(1.65) and size == (375, 1242)


def test_kitti_calibrations_move_the_nominal_plane_into_image_02(kitti_samples):
    raw = kitti_samples / "raw/2011_09_26"
    K, normal, offset, size = read_camera(raw, 1.65)
    calib = geometry.read_kitti_raw_calibration(raw)
    np.testing.assert_allclose(K, calib.K)
    # n = (0, 1, 0) in camera 0; image_02's origin sits cam2_offset away: h' = h + t_y.
    assert offset == pytest.approx(1.65 + calib.cam2_offset[1], abs=1e-6)
    assert size == (375, 1242)
    obj = kitti_samples / "object/training/calib/000000.txt"
    _, _, offset, size = read_camera(obj, 1.60)
    t = geometry.read_kitti_object_calibration(obj).cam2_offset
    assert offset == pytest.approx(1.60 + t[1], abs=1e-6) and size is None


def test_an_estimated_plane_on_a_real_kitti_frame_falls_back_to_the_cameras(kitti_samples):
    """``--plane estimated`` on a real frame: its road edges are parked cars and kerbs, so the
    estimate is not confident and the frame keeps the calibration's plane, saying why."""
    import cv2

    from ed_jax.embodied.segmenter import read_label_png
    from ed_jax.predict import make_frame

    name = "raw/2011_09_26/2011_09_26_drive_0023_sync/image_02/data/0000000000.png"
    rgb = cv2.cvtColor(cv2.imread(str(kitti_samples / name)), cv2.COLOR_BGR2RGB)
    labels = read_label_png(kitti_samples / "labels_espnetv2" / name)
    camera = read_camera(kitti_samples / "raw/2011_09_26", 1.65)
    plain = make_frame(rgb, camera, labels=labels)
    estimated = make_frame(rgb, camera, labels=labels, plane="estimated")
    assert plain["plane"] == {"plane": "camera", "pitch_deg": 0.0, "roll_deg": 0.0,
                              "height_m": pytest.approx(camera.plane_offset, abs=1e-4)}  # fmt: skip
    description = estimated["plane"]
    assert description["plane"] == "estimated" and description["fallback"] is True
    assert description["reason"] == "fewer than 20 edge rows on a side"
    assert description["height_m"] == pytest.approx(camera.plane_offset, abs=1e-4)
    np.testing.assert_allclose(estimated["plane_normal"], camera.plane_normal)
    assert estimated["plane_offset"] == pytest.approx(camera.plane_offset)
    with pytest.raises(ValueError, match="plane must be one of"):
        make_frame(rgb, camera, labels=labels, plane="lidar")
