"""The road plane of a DDAD camera from its extrinsics.

DDAD's vehicle frame (x forward, y left, z up) has its origin on the road (the LiDAR's
ground returns sit at z ≈ 0.05 m), so the road is the plane z = 0 of the vehicle frame:
unit normal (0, 0, −1) pointing down at it and offset 0. The calibration's extrinsics
map camera → vehicle, X_v = R·X_c + t; their inverse is the world → camera transform
that :func:`ed_jax.geometry.ground_plane.plane_from_extrinsics` takes, which returns the
plane n·X_c = h in the camera frame with n = −R[2, :] and h = t_z, the camera's height.
"""

from __future__ import annotations

import numpy as np

from data_pipelines.ddad.poses import invert_pose
from ed_jax.errors import InputError
from ed_jax.geometry.ground_plane import plane_from_extrinsics

#: Road in the DDAD vehicle frame: n_w·X_v = h_w with n_w pointing down (z up).
VEHICLE_GROUND_NORMAL = (0.0, 0.0, -1.0)
VEHICLE_GROUND_OFFSET = 0.0


def camera_ground_plane(camera_to_vehicle) -> tuple[np.ndarray, float]:
    """Road plane in a camera's optical frame.

    Args:
      camera_to_vehicle: [4, 4] extrinsics (sensor → vehicle) of the camera.

    Returns:
      normal: [3] float32 unit vector from the camera towards the road (≈ (0, 1, 0)
        for a level forward camera).
      offset: camera height above the road, metres (> 0).

    Raises:
      ValueError: if the transform is malformed or the camera is not above the road.
    """
    transform = np.asarray(camera_to_vehicle, np.float64)
    if transform.shape != (4, 4) or not np.all(np.isfinite(transform)):
        raise InputError(f"camera_to_vehicle must be a finite [4, 4] matrix, got {transform.shape}")
    if transform[2, 3] <= 0:
        raise InputError(
            f"camera height (extrinsic z) must be > 0 above the road, got {transform[2, 3]}"
        )
    vehicle_to_camera = invert_pose(transform)
    normal, offset = plane_from_extrinsics(
        vehicle_to_camera[:3, :3],
        vehicle_to_camera[:3, 3],
        world_normal=VEHICLE_GROUND_NORMAL,
        world_offset=VEHICLE_GROUND_OFFSET,
    )
    return np.asarray(normal, np.float32), float(offset)
