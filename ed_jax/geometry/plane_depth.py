"""Ray–plane depth for every pixel (paper §3.1, "Embodied Surface Depth").

For pixel (u, v) with ray r = K⁻¹[u, v, 1] (z = 1) and ground n·X = h, the ray meets
the ground at X = (h / n·r)·r, so its z-depth is h / (n·r) and its Euclidean range is
‖X‖. Rays with n·r ≤ 0 point at or above the horizon and never meet the ground.
"""

from __future__ import annotations

import jax.numpy as jnp

from ed_jax.geometry.ground_plane import validate_plane
from ed_jax.geometry.intrinsics import invert_intrinsics
from ed_jax.geometry.validation import check_image_size, check_positive

# Rays this close to parallel with the plane meet it beyond any useful max depth;
# treating them as invalid avoids dividing by ~0.
_MIN_COSINE = 1e-6


def plane_depth(
    K, normal, offset, height: int, width: int, max_depth: float = 80.0
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Z-depth of the ground plane at every pixel.

    Args:
      K: [3, 3] intrinsics.
      normal, offset: the plane n·X = h in the camera frame (n [3], h scalar, metres).
      height, width: image size (static ints).
      max_depth: depths beyond this are invalid, metres.

    Returns:
      depth: [H, W] float32 metres, 0 where invalid.
      valid: [H, W] bool, the ray meets the ground in front of the camera within max_depth.
    """
    depth, _, valid = _intersect(K, normal, offset, height, width, max_depth)
    return depth, valid


def plane_range(
    K, normal, offset, height: int, width: int, max_depth: float = 80.0
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Euclidean camera-to-ground distance at every pixel; validity as in `plane_depth`.

    `max_depth` still bounds the z-depth, so both functions share one validity mask.
    """
    _, distance, valid = _intersect(K, normal, offset, height, width, max_depth)
    return distance, valid


def horizon_row(K, normal, width: int) -> jnp.ndarray:
    """Row coordinate v of the horizon (n·K⁻¹[u, v, 1] = 0) for every column u.

    Returns:
      [W] float32; rows below it (larger v) see the ground when n points down.
      ±inf when the horizon is vertical in the image (a 90° roll).
    """
    normal, _ = validate_plane(normal, 1.0)
    coeffs = normal @ invert_intrinsics(K)  # a·u + b·v + c = 0
    a, b, c = coeffs[0], coeffs[1], coeffs[2]
    u = jnp.arange(width, dtype=jnp.float32)
    return -(a * u + c) / b


def _intersect(K, normal, offset, height, width, max_depth):
    check_positive("max_depth", max_depth)
    check_image_size(height, width)
    normal, offset = validate_plane(normal, offset)
    check_positive("camera height", offset)
    K_inv = invert_intrinsics(K)
    u = jnp.arange(width, dtype=K_inv.dtype)[None, :]  # [1, W]
    v = jnp.arange(height, dtype=K_inv.dtype)[:, None]  # [H, 1]
    # n·K⁻¹[u, v, 1] is affine in (u, v): evaluating a·u + b·v + c by broadcasting
    # avoids materialising the [H, W, 3] ray grid (≈ 4× less memory traffic).
    a, b, c = normal @ K_inv
    cosine = a * u + b * v + c  # [H, W]
    hits = cosine > _MIN_COSINE
    z = offset / jnp.where(hits, cosine, 1.0)
    valid = hits & (z <= max_depth)
    depth = jnp.where(valid, z, 0.0)
    # Ray lengths for the range: K⁻¹ is upper triangular, so r = (x(u, v), y(v), 1).
    ray_x = K_inv[0, 0] * u + K_inv[0, 1] * v + K_inv[0, 2]
    ray_y = K_inv[1, 1] * v + K_inv[1, 2]
    distance = depth * jnp.sqrt(ray_x**2 + ray_y**2 + 1.0)
    return depth, distance, valid
