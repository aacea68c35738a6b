"""Which ground plane the embodied depth uses: nominal, calibrated, fitted to LiDAR, or
estimated from the image (``ed_jax.embodied.plane_estimation``).

All planes are returned in the frame of the camera whose image is labelled (KITTI image_02):
KITTI states heights and road planes in the rectified camera-0 frame, and image_02's frame is
shifted by ``cam2_offset`` (≈ 6 cm sideways), so a plane n·X₀ = h becomes
n·X₂ = h + n·cam2_offset.
"""

from __future__ import annotations

import math

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry import (
    fit_plane_robust,
    plane_from_camera_to_road,
    plane_from_height_pitch_roll,
    translate_plane,
    unproject_pixels,
)

PLANE_CHOICES = ("nominal", "calib", "lidar", "estimated")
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


def lidar_plane(
    K,
    sparse_depth: np.ndarray,
    road_mask: np.ndarray,
    *,
    seed: int = 0,
    sigma_multiple: float = 3.0,
    min_sigma: float = 0.02,
    iterations: int = 256,
    min_points: int = 100,
    max_depth: float = 80.0,
) -> tuple[np.ndarray, float] | None:
    """Robust plane through *all* the LiDAR points that land on road pixels of one frame.

    ``geometry.fit_plane_robust``: RANSAC finds the dominant plane, then least squares
    refits it to the points within ``sigma_multiple`` × the points' own measured scatter
    σ. (A fixed 5 cm inlier band, about 1–3σ of KITTI road points, made the plane depend
    on which slab of the road RANSAC drew: road within 10 % moved by up to 0.03 per frame
    with the seed; docs/embodied_depth.md has the measurement.) The relative depth error of
    the plane at a road pixel is about the point's distance to the plane over the camera
    height at any range, so an unweighted orthogonal fit is the right one.

    Args:
        K: [3, 3] intrinsics of the image.
        sparse_depth: [H, W] z-depth metres, 0 = no point.
        road_mask: [H, W] bool road pixels (from the segmentation).
        seed: RANSAC seed (results are deterministic).
        sigma_multiple: inlier band in units of the measured scatter σ.
        min_sigma: floor of σ, metres (about the Velodyne HDL-64E's range noise).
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
    normal, offset, inliers, _ = fit_plane_robust(
        points,
        seed,
        sigma_multiple=float(sigma_multiple),
        min_sigma=float(min_sigma),
        iterations=iterations,
    )
    if int(np.sum(inliers)) < min_points:
        return None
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
