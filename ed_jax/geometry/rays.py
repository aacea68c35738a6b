"""Per-pixel rays, projection and unprojection, depth map ↔ point cloud.

Conventions: camera frame x right, y down, z forward, metres; pixel (u, v) = (column,
row) with its centre at integer coordinates (see `intrinsics`); depth is z-depth.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.intrinsics import invert_intrinsics
from ed_jax.geometry.validation import as_float, check_image_size, check_intrinsics, check_shape


def pixel_grid(height: int, width: int) -> jnp.ndarray:
    """(u, v) coordinates of every pixel centre: [H, W, 2] float32, u = column, v = row."""
    check_image_size(height, width)
    v, u = jnp.meshgrid(
        jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32), indexing="ij"
    )
    return jnp.stack([u, v], -1)


def pixel_rays(K, height: int, width: int) -> jnp.ndarray:
    """Viewing ray K⁻¹[u, v, 1] of every pixel, scaled so that z = 1.

    Args:
      K: [3, 3] intrinsics.
      height, width: image size in pixels (static ints).

    Returns:
      rays: [H, W, 3] float32; a point at z-depth d on pixel (u, v) is d·rays[v, u].
    """
    check_intrinsics(K)
    K_inv = invert_intrinsics(K)
    uv = pixel_grid(height, width)
    homogeneous = jnp.concatenate([uv, jnp.ones_like(uv[..., :1])], -1)  # [H, W, 3]
    return jnp.einsum("ij,hwj->hwi", K_inv, homogeneous)


def project_points(K, points) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Projects camera-frame points to pixels.

    Args:
      K: [3, 3] intrinsics.
      points: [..., 3] metres, camera frame.

    Returns:
      uv: [..., 2] pixel coordinates (float; round for the pixel index).
      z: [...] z-depth in metres (points with z ≤ 0 are behind the camera; uv is then
        meaningless and callers must mask them).
    """
    check_intrinsics(K)
    check_shape("points", points, (3,))
    K = as_float(K)
    points = as_float(points)
    p = jnp.einsum("ij,...j->...i", K, points)
    z = points[..., 2]
    # Guard the division only where z = 0 so gradients stay finite elsewhere.
    safe_z = jnp.where(p[..., 2] == 0, 1.0, p[..., 2])
    return p[..., :2] / safe_z[..., None], z


def unproject_pixels(K, uv, depth) -> jnp.ndarray:
    """Camera-frame points at z-depth `depth` on pixels `uv`.

    Args:
      K: [3, 3] intrinsics.
      uv: [..., 2] pixel coordinates.
      depth: [...] z-depth, metres.

    Returns:
      points: [..., 3] metres.
    """
    check_intrinsics(K)
    check_shape("uv", uv, (2,))
    uv = as_float(uv)
    homogeneous = jnp.concatenate([uv, jnp.ones_like(uv[..., :1])], -1)
    rays = jnp.einsum("ij,...j->...i", invert_intrinsics(K), homogeneous)
    return rays * as_float(depth)[..., None]


def depth_to_points(K, depth) -> jnp.ndarray:
    """Point cloud of a depth map: [H, W] metres → [H, W, 3] (zeros where depth = 0)."""
    depth = as_float(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must have shape [H, W], got {depth.shape}")
    return pixel_rays(K, depth.shape[0], depth.shape[1]) * depth[..., None]


def points_to_depth(K, points, height: int, width: int) -> np.ndarray:
    """Sparse z-depth map from camera-frame points; the nearest point wins each pixel.

    Points are rounded to the nearest pixel centre; points behind the camera
    (z ≤ 0) or outside the image are dropped. NumPy (scatter with a data-dependent
    number of points).

    Args:
      K: [3, 3] intrinsics.
      points: [N, 3] metres, camera frame.
      height, width: image size.

    Returns:
      depth: [H, W] float32 metres, 0 where no point lands.
    """
    check_intrinsics(K)
    check_shape("points", points, (3,))
    check_image_size(height, width)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    z = points[:, 2]
    front = z > 0
    points, z = points[front], z[front]
    p = points @ np.asarray(K, np.float64).T
    u = np.round(p[:, 0] / p[:, 2]).astype(np.int64)
    v = np.round(p[:, 1] / p[:, 2]).astype(np.int64)
    return scatter_nearest(u, v, z, height, width)


def scatter_nearest(u, v, z, height: int, width: int) -> np.ndarray:
    """Writes z at integer pixels (u, v), keeping the smallest z per pixel. [H, W] float32."""
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, z = u[inside], v[inside], z[inside]
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, v * width + u, z)
    depth[np.isinf(depth)] = 0.0
    return depth.reshape(height, width).astype(np.float32)
