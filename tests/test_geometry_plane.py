"""Ground planes, ray–plane depth, horizon, plane fitting."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ed_jax import geometry as g

K = g.make_intrinsics(720.0, 720.0, 620.0, 180.0)


def test_level_camera_plane_depth_by_hand():
    n, h = g.plane_from_height_pitch_roll(1.65)
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-7)
    depth, valid = g.plane_depth(K, n, h, 375, 1242, max_depth=80.0)
    # Row v sees the ground at z = h·fy / (v − cy).
    for v in (200, 250, 374):
        np.testing.assert_allclose(depth[v, 37], 1.65 * 720.0 / (v - 180.0), rtol=1e-6)
    assert not bool(valid[180].any())  # the horizon row itself never meets the ground
    assert not bool(valid[:180].any())
    # 1.65·720 / (v − 180) ≤ 80 ⇔ v ≥ 194.85: rows 181..194 are beyond max depth.
    assert not bool(valid[194].any()) and bool(valid[195].all())
    assert float(depth[190, 0]) == 0.0


def test_plane_range_is_euclidean():
    n, h = g.plane_from_height_pitch_roll(1.5)
    depth, valid = g.plane_depth(K, n, h, 375, 1242)
    distance, valid2 = g.plane_range(K, n, h, 375, 1242)
    np.testing.assert_array_equal(valid, valid2)
    u, v = 900, 300
    x = (u - 620.0) / 720.0 * depth[v, u]
    y = (v - 180.0) / 720.0 * depth[v, u]
    np.testing.assert_allclose(distance[v, u], math.sqrt(x**2 + y**2 + depth[v, u] ** 2), rtol=1e-6)
    np.testing.assert_allclose(y, 1.5, rtol=1e-5)  # the hit point lies on the ground


def test_pitch_moves_horizon_and_points_lie_on_plane():
    pitch = math.radians(2.0)
    n, h = g.plane_from_height_pitch_roll(1.7, pitch, 0.0)
    horizon = g.horizon_row(K, n, 1242)
    # Looking down by θ lifts the horizon to cy − fy·tan θ.
    np.testing.assert_allclose(horizon, 180.0 - 720.0 * math.tan(pitch), rtol=1e-5)
    depth, valid = g.plane_depth(K, n, h, 375, 1242)
    points = g.depth_to_points(K, depth)
    on_plane = jnp.einsum("hwi,i->hw", points, n)
    np.testing.assert_allclose(on_plane[valid], 1.7, rtol=1e-5)


def test_roll_tilts_horizon():
    roll = math.radians(3.0)
    n, _ = g.plane_from_height_pitch_roll(1.6, 0.0, roll)
    horizon = g.horizon_row(K, n, 1242)
    slope = (horizon[-1] - horizon[0]) / 1241.0
    np.testing.assert_allclose(slope, math.tan(roll), rtol=1e-4)
    height, pitch, roll_back = g.plane_to_height_pitch_roll(n, 1.6)
    np.testing.assert_allclose([height, pitch, roll_back], [1.6, 0.0, roll], atol=1e-6)


def test_height_pitch_roll_round_trip():
    n, h = g.plane_from_height_pitch_roll(1.55, 0.03, -0.02)
    np.testing.assert_allclose(jnp.linalg.norm(n), 1.0, rtol=1e-6)
    np.testing.assert_allclose(g.plane_to_height_pitch_roll(n, h), [1.55, 0.03, -0.02], atol=1e-6)


def test_camera_to_road_transform():
    # A camera 1.6 m above the road, pitched: road frame y down, road at y = 0.
    n_true, _ = g.plane_from_height_pitch_roll(1.6, 0.02, 0.01)
    # Build a rotation whose second row is n (Gram–Schmidt) and translation t_y = −1.6.
    x = np.cross(n_true, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    z = np.cross(x, n_true)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.asarray(n_true), z])
    T[1, 3] = -1.6
    n, h = g.plane_from_camera_to_road(T)
    np.testing.assert_allclose(n, n_true, atol=1e-6)
    np.testing.assert_allclose(h, 1.6, rtol=1e-6)


def test_extrinsics_paper_formulation():
    # World y down with the ground at y_w = h; camera at the world origin, pitched down.
    pitch = 0.05
    c, s = math.cos(pitch), math.sin(pitch)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # world → camera (rows: camera axes)
    n, h = g.plane_from_extrinsics(R, np.zeros(3), (0, 1, 0), 1.65)
    n_ref, h_ref = g.plane_from_height_pitch_roll(1.65, pitch, 0.0)
    np.testing.assert_allclose(n, n_ref, atol=1e-6)
    np.testing.assert_allclose(h, h_ref, rtol=1e-6)
    # DDAD-style vehicle frame: z up, ground z = 0, camera 1.55 m above it looking along x.
    R_cam_from_vehicle = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    T = -R_cam_from_vehicle @ np.array([1.2, 0.0, 1.55])
    n, h = g.plane_from_extrinsics(R_cam_from_vehicle, T, (0, 0, -1), 0.0)
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(h, 1.55, rtol=1e-6)


def test_translate_plane():
    n, h = g.translate_plane([0, 1, 0], 1.65, [0.06, -0.0004, 0.003])
    np.testing.assert_allclose(h, 1.65 - 0.0004, rtol=1e-6)


def test_plane_from_hpr_equals_fitted_plane():
    n_true, h_true = g.plane_from_height_pitch_roll(1.72, -0.025, 0.04)
    depth, valid = g.plane_depth(K, n_true, h_true, 96, 320)
    K_small = g.resize_intrinsics(K, (375, 1242), (96, 320))
    depth, valid = g.plane_depth(K_small, n_true, h_true, 96, 320)
    points = g.depth_to_points(K_small, depth)[valid]
    n, h = g.fit_plane_least_squares(points)
    np.testing.assert_allclose(n, n_true, atol=1e-5)
    np.testing.assert_allclose(h, h_true, rtol=1e-5)


def test_ransac_recovers_plane_with_30_percent_outliers():
    rng = np.random.default_rng(1)
    n_true, h_true = g.plane_from_height_pitch_roll(1.6, 0.03, -0.02)
    n_true = np.asarray(n_true)
    inlier_count, outlier_count = 700, 300
    xz = rng.uniform([-10, 3], [10, 40], size=(inlier_count, 2))
    # Solve n·(x, y, z) = h for y, then add 1 cm noise.
    y = (h_true - n_true[0] * xz[:, 0] - n_true[2] * xz[:, 1]) / n_true[1]
    inliers = np.stack([xz[:, 0], y, xz[:, 1]], 1) + rng.normal(0, 0.01, (inlier_count, 3))
    outliers = rng.uniform([-10, -3, 3], [10, 1.4, 40], size=(outlier_count, 3))
    points = np.concatenate([inliers, outliers])[rng.permutation(1000)]
    n, h, mask = g.fit_plane_ransac(points, 0, threshold=0.05, iterations=200)
    np.testing.assert_allclose(n, n_true, atol=2e-3)
    np.testing.assert_allclose(h, h_true, atol=5e-3)
    assert 680 <= int(mask.sum()) <= 720
    # Deterministic for a given seed / key; plain least squares is pulled off by outliers.
    n2, h2, _ = g.fit_plane_ransac(points, jax.random.key(0), threshold=0.05, iterations=200)
    np.testing.assert_array_equal(n, n2)
    np.testing.assert_array_equal(h, h2)
    _, h_ls = g.fit_plane_least_squares(points)
    assert abs(float(h_ls) - float(h_true)) > 0.05


def test_ransac_respects_validity_mask_under_jit():
    rng = np.random.default_rng(2)
    xz = rng.uniform([-5, 3], [5, 30], size=(200, 2))
    good = np.stack([xz[:, 0], np.full(200, 1.5), xz[:, 1]], 1)
    junk = rng.uniform(-100, 100, size=(200, 3))
    points = np.concatenate([good, junk])
    valid = np.arange(400) < 200
    fit = jax.jit(lambda p, v, k: g.fit_plane_ransac(p, k, valid=v, iterations=64))
    n, h, inliers = fit(points, valid, jax.random.key(3))
    np.testing.assert_allclose(n, [0, 1, 0], atol=1e-5)
    np.testing.assert_allclose(h, 1.5, rtol=1e-5)
    assert not bool(inliers[200:].any())


def test_plane_depth_jit_vmap_grad_agree_with_eager():
    heights = jnp.array([1.5, 1.8])
    normals = jnp.stack([g.plane_from_height_pitch_roll(1.0, p, 0.0)[0] for p in (0.0, 0.02)])
    f = lambda n, h: g.plane_depth(K, n, h, 24, 40)
    eager = [f(normals[i], heights[i]) for i in range(2)]
    jitted = jax.jit(f)(normals[1], heights[1])
    np.testing.assert_allclose(jitted[0], eager[1][0], rtol=1e-6)
    batched_depth, batched_valid = jax.vmap(f)(normals, heights)
    for i in range(2):
        np.testing.assert_allclose(batched_depth[i], eager[i][0], rtol=1e-6)
        np.testing.assert_array_equal(batched_valid[i], eager[i][1])
    # z = h / (n·r) is linear in h: dz/dh = z / h at every valid pixel.
    K_small = g.make_intrinsics(20.0, 20.0, 20.0, 2.0)
    grad = jax.grad(
        lambda h: g.plane_depth(K_small, jnp.array([0.0, 1.0, 0.0]), h, 24, 40)[0].sum()
    )
    depth, _ = g.plane_depth(K_small, jnp.array([0.0, 1.0, 0.0]), 1.5, 24, 40)
    np.testing.assert_allclose(grad(1.5), float(depth.sum()) / 1.5, rtol=1e-5)


def test_plane_validation_errors():
    with pytest.raises(ValueError, match=r"camera height must be > 0, got -1.6"):
        g.plane_from_height_pitch_roll(-1.6)
    with pytest.raises(ValueError, match="plane normal must be non-zero"):
        g.plane_depth(K, [0.0, 0.0, 0.0], 1.6, 4, 4)
    with pytest.raises(ValueError, match="camera height must be > 0"):
        g.plane_depth(K, [0.0, 1.0, 0.0], 0.0, 4, 4)
    with pytest.raises(ValueError, match="max_depth must be > 0"):
        g.plane_depth(K, [0.0, 1.0, 0.0], 1.6, 4, 4, max_depth=-1)
    with pytest.raises(ValueError, match="camera_to_road must have shape"):
        g.plane_from_camera_to_road(np.eye(3))
    with pytest.raises(ValueError, match="at least 3 points"):
        g.fit_plane_least_squares(np.zeros((2, 3)))
