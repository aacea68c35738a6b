"""Which plane: nominal, calibrated (KITTI road), LiDAR RANSAC."""

import math

import numpy as np
import pytest

from ed_jax.embodied import calib_plane, lidar_plane, nominal_plane, plane_description
from ed_jax.geometry import read_kitti_road_calibration


def test_nominal_plane_moves_into_the_image_camera_frame():
    normal, offset = nominal_plane((0.06, -0.02, 0.003), height=1.65)
    np.testing.assert_allclose(normal, [0, 1, 0], atol=1e-7)
    assert offset == pytest.approx(1.65 - 0.02, abs=1e-6)
    normal, offset = nominal_plane(height=1.5, pitch_deg=2.0)
    assert plane_description(normal, offset)["pitch_deg"] == pytest.approx(2.0, abs=1e-3)
    with pytest.raises(ValueError, match="height"):
        nominal_plane(height=-1.0)


def test_calib_plane_from_kitti_road_transform(kitti_samples):
    calibration, camera_to_road = read_kitti_road_calibration(
        kitti_samples / "road/training/calib/um_000000.txt"
    )
    normal, offset = calib_plane(camera_to_road, calibration.cam2_offset)
    assert offset == pytest.approx(1.60, abs=0.05)  # README: height ≈ 1.60 m
    assert normal[1] > math.cos(math.radians(5))


def synthetic_lidar(normal, offset, K, height=60, width=80, seed=0):
    """Sparse depth of the plane at ~20 % of the pixels, 1 cm noise, plus 10 % outliers."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:height, 0:width]
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    cosine = rays @ normal
    depth = np.where(cosine > 1e-3, offset / np.maximum(cosine, 1e-3), 0.0)
    depth[depth > 80] = 0
    depth *= 1 + rng.normal(0, 0.002, depth.shape)
    keep = rng.random(depth.shape) < 0.2
    outliers = rng.random(depth.shape) < 0.1
    depth = np.where(outliers, depth * rng.uniform(0.5, 0.9, depth.shape), depth)
    return np.where(keep, depth, 0).astype(np.float32)


def test_lidar_plane_recovers_a_tilted_ground_despite_outliers():
    K = np.array([[60.0, 0, 39.5], [0, 60.0, 20.0], [0, 0, 1]])
    pitch, roll = math.radians(1.5), math.radians(-2.0)
    normal = np.array(
        [-math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch), math.sin(pitch)]
    )
    sparse = synthetic_lidar(normal, 1.7, K)
    road = np.ones(sparse.shape, bool)
    fitted_normal, fitted_offset = lidar_plane(K, sparse, road, seed=0)
    assert fitted_offset == pytest.approx(1.7, abs=0.02)
    assert np.degrees(np.arccos(np.clip(fitted_normal @ normal, -1, 1))) < 0.5
    assert lidar_plane(K, sparse, np.zeros_like(road)) is None  # no road points
    with pytest.raises(ValueError, match="road_mask"):
        lidar_plane(K, sparse, road[:-1])
