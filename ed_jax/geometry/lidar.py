"""Velodyne scans → sparse depth maps (the standard KITTI depth export)."""

from __future__ import annotations

import pathlib

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.rays import scatter_nearest
from ed_jax.geometry.validation import check_finite, check_image_size, check_positive


def read_velodyne_bin(path) -> np.ndarray:
    """A KITTI Velodyne scan: float32 (x, y, z, reflectance) records → [N, 4]."""
    path = pathlib.Path(path)
    data = np.fromfile(path, dtype=np.float32)
    if data.size % 4:
        raise InputError(f"velodyne file {path} has {data.size} floats, not a multiple of 4")
    return data.reshape(-1, 4)


def project_velodyne(
    points_velo,
    velo_to_image,
    height: int,
    width: int,
    min_depth: float = 0.5,
    max_depth: float | None = None,
) -> np.ndarray:
    """Projects a scan into an image; the nearest point wins each pixel.

    Points are mapped with the 3×4 matrix `velo_to_image` (KITTI: P2·R_rect·Tr_velo_to_cam,
    `KittiCalibration.velo_to_image`), so the depth is the third homogeneous coordinate
    (the z-depth in the camera of P2). Points with depth ≤ min_depth are dropped, then
    the rest are rounded to the nearest pixel (integer pixel centres).

    Args:
      points_velo: [N, ≥3] metres in the Velodyne frame (extra columns ignored).
      velo_to_image: [3, 4].
      height, width: image size.
      min_depth: metres; KITTI's export keeps points in front of the camera.
      max_depth: optional metres; farther points are dropped.

    Returns:
      depth: [H, W] float32 metres, 0 where no point lands.
    """
    check_image_size(height, width)
    check_positive("min_depth", min_depth)
    M = np.asarray(velo_to_image, np.float64)
    if M.shape != (3, 4):
        raise InputError(f"velo_to_image must have shape [3, 4], got {M.shape}")
    check_finite("velo_to_image", M)
    pts = np.asarray(points_velo, np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise InputError(f"points_velo must have shape [N, >=3], got {pts.shape}")
    p = pts[:, :3] @ M[:, :3].T + M[:, 3]
    z = p[:, 2]
    keep = z > min_depth
    if max_depth is not None:
        keep &= z <= max_depth
    p, z = p[keep], z[keep]
    u = np.round(p[:, 0] / z).astype(np.int64)
    v = np.round(p[:, 1] / z).astype(np.int64)
    return scatter_nearest(u, v, z, height, width)
