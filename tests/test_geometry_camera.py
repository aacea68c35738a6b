"""Intrinsics, rays, projection: hand-computed values, round trips, jit/vmap/grad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ed_jax import geometry as g

K_KITTI = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])


def test_make_and_invert_intrinsics_by_hand():
    K = g.make_intrinsics(500.0, 400.0, 320.0, 240.0)
    np.testing.assert_allclose(K, [[500, 0, 320], [0, 400, 240], [0, 0, 1]])
    K_inv = g.invert_intrinsics(K)
    np.testing.assert_allclose(
        K_inv, [[1 / 500, 0, -320 / 500], [0, 1 / 400, -240 / 400], [0, 0, 1]]
    )
    np.testing.assert_allclose(K_inv @ K, np.eye(3), atol=1e-6)


def test_invert_intrinsics_with_skew_matches_numpy():
    K = np.array([[500.0, 2.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(g.invert_intrinsics(K), np.linalg.inv(K), rtol=1e-5, atol=1e-8)


def test_resize_intrinsics_maps_pixel_centres():
    # Halving a 4-pixel row: centres 0.5 and 2.5 of the old grid become 0 and 1.
    K = g.make_intrinsics(100.0, 100.0, 1.5, 1.5)
    K2 = g.resize_intrinsics(K, (4, 4), (2, 2))
    np.testing.assert_allclose(K2, [[50, 0, 0.5], [0, 50, 0.5], [0, 0, 1]])
    # The same 3-D point lands on corresponding pixel coordinates.
    point = jnp.array([0.3, -0.2, 5.0])
    uv, _ = g.project_points(K, point)
    uv2, _ = g.project_points(K2, point)
    np.testing.assert_allclose(uv2, (uv + 0.5) * 0.5 - 0.5, atol=1e-5)


def test_kb_crop_offsets_and_crop_intrinsics():
    assert g.kb_crop_offsets(375, 1242) == (23, 13)
    assert g.kb_crop_offsets(370, 1224) == (18, 4)
    K = g.crop_intrinsics(K_KITTI, 23, 13)
    np.testing.assert_allclose(K[0, 2], 609.5593 - 13, rtol=1e-6)
    np.testing.assert_allclose(K[1, 2], 172.854 - 23, rtol=1e-6)
    point = jnp.array([2.0, 1.0, 10.0])
    uv, _ = g.project_points(K_KITTI, point)
    uv_crop, _ = g.project_points(K, point)
    np.testing.assert_allclose(uv_crop, uv - jnp.array([13.0, 23.0]), atol=1e-3)
    with pytest.raises(ValueError, match="at least 352x1216"):
        g.kb_crop_offsets(300, 1242)


def test_pixel_rays_by_hand():
    K = g.make_intrinsics(2.0, 4.0, 1.0, 0.0)
    rays = g.pixel_rays(K, 2, 3)
    assert rays.shape == (2, 3, 3)
    # pixel (u=2, v=1): ((2-1)/2, (1-0)/4, 1)
    np.testing.assert_allclose(rays[1, 2], [0.5, 0.25, 1.0])
    np.testing.assert_allclose(rays[0, 1], [0.0, 0.0, 1.0])


def test_project_unproject_round_trip():
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [1242, 375], size=(1000, 2))
    depth = rng.uniform(1.0, 80.0, size=1000)
    # float32 (the default): bounded by float32's spacing at u ≈ 1242 (1.2e-4 px).
    points = g.unproject_pixels(K_KITTI, uv, depth)
    uv_back, z = g.project_points(K_KITTI, points)
    assert float(jnp.max(jnp.abs(uv_back - uv.astype(np.float32)))) <= 4e-4
    np.testing.assert_allclose(z, depth, rtol=1e-6)
    # float64 inputs under x64 stay float64 end to end: ≤ 1e-5 px.
    with jax.enable_x64(True):
        points = g.unproject_pixels(K_KITTI, uv, depth)
        uv_back, z = g.project_points(K_KITTI, points)
        assert uv_back.dtype == jnp.float64
        assert float(jnp.max(jnp.abs(uv_back - uv))) <= 1e-5


def test_depth_to_points_and_back():
    depth = np.zeros((6, 8), np.float32)
    depth[2, 3], depth[5, 7] = 4.0, 9.5
    K = g.make_intrinsics(10.0, 10.0, 3.5, 2.5)
    points = g.depth_to_points(K, depth)
    np.testing.assert_allclose(
        points[2, 3], [(3 - 3.5) / 10 * 4, (2 - 2.5) / 10 * 4, 4.0], atol=1e-6
    )
    sparse = points.reshape(-1, 3)[depth.reshape(-1) > 0]
    np.testing.assert_allclose(g.points_to_depth(K, sparse, 6, 8), depth, atol=1e-5)


def test_points_to_depth_nearest_wins():
    K = g.make_intrinsics(10.0, 10.0, 2.0, 2.0)
    points = np.array([[0, 0, 5.0], [0, 0, 3.0], [0, 0, 7.0], [0, 0, -1.0]])
    depth = g.points_to_depth(K, points, 5, 5)
    assert depth[2, 2] == pytest.approx(3.0)
    assert np.count_nonzero(depth) == 1


def test_jit_vmap_grad_agree_with_eager():
    uv = jnp.array([[100.0, 200.0], [640.0, 300.0]])
    depth = jnp.array([5.0, 12.0])
    eager = g.unproject_pixels(K_KITTI, uv, depth)
    jitted = jax.jit(g.unproject_pixels)(K_KITTI, uv, depth)
    np.testing.assert_allclose(jitted, eager, rtol=1e-6)
    Ks = jnp.stack([K_KITTI, K_KITTI * jnp.array([[2, 1, 1], [1, 2, 1], [1, 1, 1]])])
    batched = jax.vmap(g.unproject_pixels, in_axes=(0, None, None))(Ks, uv, depth)
    np.testing.assert_allclose(batched[0], eager, rtol=1e-6)
    np.testing.assert_allclose(batched[1], g.unproject_pixels(Ks[1], uv, depth), rtol=1e-6)
    # d u / d x = fx / z for a point on the optical axis.
    grad_u = jax.grad(lambda p: g.project_points(K_KITTI, p)[0][0])(jnp.array([0.0, 0.0, 10.0]))
    np.testing.assert_allclose(grad_u, [721.5377 / 10, 0.0, -609.5593 * 0 - 0.0], atol=1e-3)


@pytest.mark.parametrize(
    "K, message",
    [
        (np.array([[-5.0, 0, 1], [0, 5.0, 1], [0, 0, 1]]), "fx"),
        (np.array([[5.0, 0, 1], [0, 0.0, 1], [0, 0, 1]]), "fy"),
        (np.array([[5.0, 0, np.nan], [0, 5.0, 1], [0, 0, 1]]), "finite"),
        (np.eye(4), r"shape \[\.\.\., 3, 3\]"),
    ],
)
def test_bad_intrinsics_raise_clear_errors(K, message):
    with pytest.raises(ValueError, match=message):
        g.pixel_rays(K, 4, 4)


def test_bad_inputs_name_argument_and_value():
    with pytest.raises(ValueError, match=r"fx must be > 0, got -1.0"):
        g.make_intrinsics(-1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"height must be a positive int, got 0"):
        g.pixel_rays(K_KITTI, 0, 5)
    with pytest.raises(ValueError, match=r"points must have shape \[\.\.\., 3\], got \(4, 2\)"):
        g.project_points(K_KITTI, np.zeros((4, 2)))
