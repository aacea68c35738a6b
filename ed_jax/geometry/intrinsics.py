"""Pinhole intrinsics: build, invert, and keep consistent with resizing and cropping.

Pixel convention (used everywhere in ed_jax): pixel (u, v) is (column, row) index and
its centre lies at integer coordinates, so its viewing ray is K⁻¹[u, v, 1]. This is
KITTI's convention (P2 maps a point to the index of the pixel it falls in).

Under that convention a resize by factor s maps pixel centres u → (u + 0.5)·s − 0.5,
so cx' = (cx + 0.5)·s − 0.5 and fx' = fx·s. A crop by (top, left) shifts the principal
point by (−left, −top) and leaves the focal lengths unchanged.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ed_jax.geometry.kb_crop import KB_CROP_HEIGHT, KB_CROP_WIDTH, kb_crop_offsets  # noqa: F401
from ed_jax.geometry.validation import as_float, check_image_size, check_intrinsics, check_positive


def make_intrinsics(fx, fy, cx, cy) -> jnp.ndarray:
    """Builds K.

    Args:
      fx, fy: focal lengths in pixels, > 0 (scalars or arrays of one batch shape).
      cx, cy: principal point in pixels (integer-centre convention, see module doc).

    Returns:
      K: [..., 3, 3] float32.
    """
    check_positive("fx", fx)
    check_positive("fy", fy)
    fx, fy, cx, cy = (as_float(v) for v in (fx, fy, cx, cy))
    zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
    rows = [
        jnp.stack([fx, zero, cx + zero], -1),
        jnp.stack([zero, fy, cy + zero], -1),
        jnp.stack([zero, zero, one], -1),
    ]
    return jnp.stack(rows, -2)


def invert_intrinsics(K) -> jnp.ndarray:
    """Closed-form inverse of an upper-triangular pinhole K (skew allowed). [..., 3, 3]."""
    check_intrinsics(K)
    K = as_float(K)
    fx, s, cx = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2]
    fy, cy = K[..., 1, 1], K[..., 1, 2]
    zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
    rows = [
        jnp.stack([1.0 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy)], -1),
        jnp.stack([zero, 1.0 / fy, -cy / fy], -1),
        jnp.stack([zero, zero, one], -1),
    ]
    return jnp.stack(rows, -2)


def scale_intrinsics(K, scale_x, scale_y) -> jnp.ndarray:
    """K for the image resized by (scale_x, scale_y) (new_size / old_size per axis)."""
    check_intrinsics(K)
    check_positive("scale_x", scale_x)
    check_positive("scale_y", scale_y)
    K = as_float(K)
    sx, sy = as_float(scale_x), as_float(scale_y)
    row0 = K[..., 0, :] * sx
    row1 = K[..., 1, :] * sy
    # Principal point under the integer-centre convention: (c + 0.5)·s − 0.5.
    row0 = row0.at[..., 2].set((K[..., 0, 2] + 0.5) * sx - 0.5)
    row1 = row1.at[..., 2].set((K[..., 1, 2] + 0.5) * sy - 0.5)
    return jnp.stack([row0, row1, K[..., 2, :]], -2)


def resize_intrinsics(K, src_hw: tuple[int, int], dst_hw: tuple[int, int]):
    """K for an image resized from src_hw = (H, W) to dst_hw = (h, w).

    A NumPy ``K`` [..., 3, 3] gives a NumPy K of its dtype (computed in float64), so data
    threads stay off the JAX runtime (which would place every K on the accelerator); any
    other input (a JAX array, a tracer) goes through :func:`scale_intrinsics`.
    """
    check_image_size(*src_hw)
    check_image_size(*dst_hw)
    scale_y, scale_x = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    if isinstance(K, np.ndarray):
        check_intrinsics(K)
        dtype = K.dtype if np.issubdtype(K.dtype, np.floating) else np.float64
        out = np.array(K, np.float64)
        out[..., 0, :2] *= scale_x
        out[..., 1, :2] *= scale_y
        # Principal point under the integer-centre convention: (c + 0.5)·s − 0.5.
        out[..., 0, 2] = (out[..., 0, 2] + 0.5) * scale_x - 0.5
        out[..., 1, 2] = (out[..., 1, 2] + 0.5) * scale_y - 0.5
        return out.astype(dtype)
    return scale_intrinsics(K, scale_x, scale_y)


def crop_intrinsics(K, top, left) -> jnp.ndarray:
    """K for the crop whose top-left pixel is (row top, column left) of the original."""
    check_intrinsics(K)
    K = as_float(K)
    K = K.at[..., 0, 2].add(-as_float(left))
    return K.at[..., 1, 2].add(-as_float(top))
