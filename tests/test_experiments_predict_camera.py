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
