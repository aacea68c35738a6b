"""Which ground plane the embodied depth uses: nominal, calibrated, or fitted to LiDAR.

All planes are returned in the frame of the camera whose image is labelled (KITTI image_02):
KITTI states heights and road planes in the rectified camera-0 frame, and image_02's frame is
shifted by ``cam2_offset`` (≈ 6 cm sideways), so a plane n·X₀ = h becomes
n·X₂ = h + n·cam2_offset.
"""

from __future__ import annotations

import functools
import math

import jax
import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry import (
    fit_plane_least_squares,
    fit_plane_ransac,
    plane_from_camera_to_road,
    plane_from_height_pitch_roll,
    translate_plane,
    unproject_pixels,
)

PLANE_CHOICES = ("nominal", "calib", "lidar")
KITTI_CAMERA_HEIGHT = 1.65  # metres above the road, rectified camera-0 frame (KITTI setup)


def _as_numpy(normal, offset) -> tuple[np.ndarray, float]:
    return np.asarray(normal, np.float64), float(offset)


def nominal_plane(
    cam2_offset=(0.0, 0.0, 0.0),
    *,
    height: float = KITTI_CAMERA_HEIGHT,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
) -> tuple[np.ndarray, float]:
    """Plane from a mounting height, pitch and roll given in the reference camera frame.

    Args:
        cam2_offset: [3] X_image = X_reference + cam2_offset (KITTI: ``cam2_offset``), metres.
        height: camera height above the ground, metres.
        pitch_deg, roll_deg: degrees (see ``geometry.plane_from_height_pitch_roll``).

    Returns:
        (normal [3], offset metres) in the image's camera frame.
    """
    normal, offset = plane_from_height_pitch_roll(
        height, math.radians(pitch_deg), math.radians(roll_deg)
    )
    return _as_numpy(*translate_plane(normal, offset, np.asarray(cam2_offset, np.float64)))


def calib_plane(camera_to_road, cam2_offset=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, float]:
    """Plane from a camera-0 -> road transform (KITTI road ``Tr_cam_to_road``), image frame."""
    normal, offset = plane_from_camera_to_road(np.asarray(camera_to_road, np.float64))
    return _as_numpy(*translate_plane(normal, offset, np.asarray(cam2_offset, np.float64)))


@functools.partial(jax.jit, static_argnames=("threshold", "iterations"))
def _ransac(points, valid, key, *, threshold, iterations):
    return fit_plane_ransac(points, key, threshold=threshold, iterations=iterations, valid=valid)


# RANSAC runs on a fixed number of points (subsampled or padded) so it compiles once.
_RANSAC_POINTS = 4096


def lidar_plane(
    K,
    sparse_depth: np.ndarray,
    road_mask: np.ndarray,
    *,
    seed: int = 0,
    threshold: float = 0.05,
    iterations: int = 256,
    min_points: int = 100,
    max_depth: float = 80.0,
) -> tuple[np.ndarray, float] | None:
    """RANSAC plane through the LiDAR points that land on road pixels of one frame.

    Args:
        K: [3, 3] intrinsics of the image.
        sparse_depth: [H, W] z-depth metres, 0 = no point.
        road_mask: [H, W] bool road pixels (from the segmentation).
        seed: RANSAC seed (results are deterministic).
        threshold: inlier distance, metres.
        iterations: RANSAC hypotheses.
        min_points: fewer road points than this -> None.
        max_depth: points farther than this are not used, metres.

    Returns:
        (normal [3], offset metres) in the image's camera frame, or None when there are too
        few road points or the fit is not a plausible ground (normal more than 30° from the
        image's down direction or camera height outside (0.2, 5) m).
    """
    sparse_depth = np.asarray(sparse_depth, np.float32)
    road_mask = np.asarray(road_mask, bool)
    if sparse_depth.shape != road_mask.shape or sparse_depth.ndim != 2:
        raise InputError(
            f"sparse_depth and road_mask must be [H, W] of one shape, got {sparse_depth.shape} "
            f"and {road_mask.shape}"
        )
    rows, cols = np.nonzero(road_mask & (sparse_depth > 0) & (sparse_depth <= max_depth))
    if rows.size < min_points:
        return None
    uv = np.stack([cols, rows], -1).astype(np.float32)  # pixel (u, v) = (column, row)
    points = np.asarray(unproject_pixels(np.asarray(K, np.float32), uv, sparse_depth[rows, cols]))
    # Hypotheses are scored on a fixed-size random subset (one compiled RANSAC for any N) ...
    rng = np.random.default_rng(seed)
    subset = points
    if len(points) > _RANSAC_POINTS:
        subset = points[np.sort(rng.choice(len(points), _RANSAC_POINTS, replace=False))]
    padded = np.zeros((_RANSAC_POINTS, 3), np.float32)
    padded[: len(subset)] = subset
    valid = np.zeros(_RANSAC_POINTS, bool)
    valid[: len(subset)] = True
    normal, offset, _ = _ransac(
        padded, valid, jax.random.key(seed), threshold=float(threshold), iterations=iterations
    )
    # ... and the winner is refined by least squares on its inliers among *all* road points
    # (twice: the refined plane re-selects its inliers), so the result no longer depends on
    # which subset was drawn.
    for _ in range(2):
        inliers = np.abs(points @ np.asarray(normal) - float(offset)) < threshold
        if inliers.sum() < min_points:
            break
        normal, offset = fit_plane_least_squares(points[inliers])
    normal, offset = _as_numpy(normal, offset)
    if not (np.isfinite(offset) and 0.2 < offset < 5.0 and normal[1] > math.cos(math.radians(30))):
        return None
    return normal, offset


def plane_description(normal, offset) -> dict:
    """JSON-ready summary: normal, height (offset), pitch and roll in degrees."""
    normal = np.asarray(normal, np.float64)
    normal = normal / np.linalg.norm(normal)
    return {
        "normal": [round(float(x), 6) for x in normal],
        "height": round(float(offset), 4),
        "pitch_deg": round(math.degrees(math.asin(max(-1.0, min(1.0, normal[2])))), 3),
        "roll_deg": round(math.degrees(math.atan2(-normal[0], normal[1])), 3),
    }
