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


def noisy_plane_points(normal, offset, *, n=3000, noise=0.03, outlier_fraction=0.25, seed=0):
    """Points of the plane n·X = h over 3-40 m ahead, Gaussian noise along the normal
    (metres), and a fraction of outliers 0.3-1.5 m above it (cars, kerbs labelled road)."""
    rng = np.random.default_rng(seed)
    normal = np.asarray(normal, np.float64)
    # Two in-plane directions; points = h·n + a·e1 + b·e2 + noise·n.
    e1 = np.cross(normal, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    a = rng.uniform(-6, 6, n)
    b = rng.uniform(3, 40, n) * np.sign(e2[2])
    along = offset + rng.normal(0, noise, n)
    outliers = rng.random(n) < outlier_fraction
    along = np.where(outliers, offset - rng.uniform(0.3, 1.5, n), along)  # towards the camera
    points = along[:, None] * normal + a[:, None] * e1 + b[:, None] * e2
    return points.astype(np.float32), outliers


TILTED = np.array([-math.sin(-0.03), math.cos(-0.03) * math.cos(0.02), math.sin(0.02)])


@pytest.mark.parametrize("noise", [0.005, 0.03, 0.06])
def test_fit_plane_robust_recovers_a_known_plane_through_noise_and_outliers(noise):
    from ed_jax.geometry import fit_plane_robust

    normal = TILTED / np.linalg.norm(TILTED)
    points, outliers = noisy_plane_points(normal, 1.6, noise=noise)
    fitted, offset, inliers, sigma = fit_plane_robust(points, 0)
    angle = np.degrees(np.arccos(np.clip(float(np.asarray(fitted) @ normal), -1, 1)))
    # A 3000-point fit: bounds a few times the standard error of the noise.
    assert angle < 0.05 + 2.0 * noise
    assert float(offset) == pytest.approx(1.6, abs=0.1 * noise + 0.003)
    assert float(sigma) == pytest.approx(max(noise, 0.02), rel=0.15)  # the floor: 2 cm
    assert not np.any(np.asarray(inliers) & outliers)  # outliers ≥ 0.3 m off are never used
    assert np.mean(np.asarray(inliers)[~outliers]) > 0.98  # 3σ keeps the Gaussian inliers


def test_fit_plane_robust_does_not_depend_on_the_seed_where_a_fixed_band_does():
    from ed_jax.geometry import fit_plane_ransac, fit_plane_robust

    normal = TILTED / np.linalg.norm(TILTED)
    points, _ = noisy_plane_points(normal, 1.6, noise=0.04, seed=3)
    robust = [np.asarray(fit_plane_robust(points, s)[0]) for s in range(4)]
    fixed = [np.asarray(fit_plane_ransac(points, s, threshold=0.05)[0]) for s in range(4)]
    spread = lambda normals: max(  # noqa: E731  (largest angle to the first fit, degrees)
        np.degrees(np.arccos(np.clip(n @ normals[0], -1, 1))) for n in normals
    )
    assert spread(robust) < 0.01
    assert spread(fixed) > spread(robust)


def test_fit_plane_robust_under_jit_with_padding_matches_eager():
    import jax

    from ed_jax.geometry import fit_plane_robust

    normal = TILTED / np.linalg.norm(TILTED)
    points, _ = noisy_plane_points(normal, 1.6, n=1000)
    padded = np.concatenate([points, np.full((24, 3), 50.0, np.float32)])  # junk, marked invalid
    valid = np.arange(len(padded)) < len(points)
    jitted = jax.jit(lambda p, v: fit_plane_robust(p, jax.random.key(0), valid=v))
    n_jit, h_jit, inliers_jit, _ = jitted(padded, valid)
    n_eager, h_eager, _, _ = fit_plane_robust(points, jax.random.key(0))
    np.testing.assert_allclose(n_jit, n_eager, atol=1e-5)
    assert float(h_jit) == pytest.approx(float(h_eager), abs=1e-5)
    assert not np.any(np.asarray(inliers_jit)[len(points) :])
    with pytest.raises(ValueError, match="sigma_multiple"):
        fit_plane_robust(points, 0, sigma_multiple=0.0)
