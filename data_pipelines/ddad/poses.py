"""Rigid poses in DGP's JSON form (unit quaternion + translation) as 4×4 matrices.

DGP (TRI-ML/dgp, ``dgp/utils/pose.py``) stores a pose as ``rotation {qw, qx, qy, qz}``
(Hamilton convention, scalar first, as in pyquaternion) and ``translation {x, y, z}``.
A pose named "A → B" maps points from frame A to frame B:

    X_B = R · X_A + t,   T_A→B = [[R, t], [0, 1]].

So a datum's ``pose`` (sensor → world) gives X_world = T · X_sensor, and a calibration
``extrinsics`` entry (sensor → vehicle) gives X_vehicle = T · X_sensor.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ed_jax.errors import InputError


def quaternion_to_rotation(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """Rotation matrix of a Hamilton quaternion (scalar first); normalises the input.

    Args:
      qw, qx, qy, qz: quaternion components (any non-zero norm).

    Returns:
      R: [3, 3] float64, orthonormal with det +1.

    Raises:
      ValueError: if the quaternion is not finite or has zero norm.
    """
    q = np.array([qw, qx, qy, qz], np.float64)
    norm = float(np.linalg.norm(q))
    if not np.all(np.isfinite(q)) or norm < 1e-12:
        raise InputError(f"quaternion must be finite and non-zero, got (qw, qx, qy, qz) = {q}")
    w, x, y, z = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_from_json(pose: Mapping) -> np.ndarray:
    """4×4 matrix of a DGP pose dict ``{"rotation": {qw..qz}, "translation": {x, y, z}}``.

    Args:
      pose: the parsed JSON object.

    Returns:
      T: [4, 4] float64 with X_target = T @ [X_source, 1].

    Raises:
      ValueError: if a key is missing or a value is not finite.
    """
    try:
        rotation, translation = pose["rotation"], pose["translation"]
        quaternion = [float(rotation.get(k, 0.0)) for k in ("qw", "qx", "qy", "qz")]
        offset = [float(translation.get(k, 0.0)) for k in ("x", "y", "z")]
    except (KeyError, TypeError, AttributeError) as error:
        raise InputError(
            f"pose must hold 'rotation' and 'translation' objects, got {pose}"
        ) from error
    # protobuf's JSON printer omits fields equal to 0, hence the .get defaults above.
    if not np.all(np.isfinite(offset)):
        raise InputError(f"pose translation must be finite, got {translation}")
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_rotation(*quaternion)
    transform[:3, 3] = offset
    return transform


def invert_pose(transform) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (Rᵀ, −Rᵀt), exact for orthonormal R. [4, 4] float64."""
    transform = np.asarray(transform, np.float64)
    if transform.shape != (4, 4):
        raise InputError(f"transform must have shape (4, 4), got {transform.shape}")
    rotation, offset = transform[:3, :3], transform[:3, 3]
    inverse = np.eye(4)
    inverse[:3, :3] = rotation.T
    inverse[:3, 3] = -rotation.T @ offset
    return inverse


def transform_points(transform, points) -> np.ndarray:
    """Applies a 4×4 transform to points [N, 3] (extra columns such as intensity are ignored).

    Returns:
      [N, 3] float64.
    """
    transform = np.asarray(transform, np.float64)
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise InputError(f"points must have shape [N, >=3], got {points.shape}")
    return points[:, :3] @ transform[:3, :3].T + transform[:3, 3]
