"""The ground plane in the camera frame.

A plane is a unit normal n and an offset h with n·X = h for every ground point X in
the camera frame (x right, y down, z forward, metres). ed_jax orients n from the
camera towards the ground, so h > 0 is the camera's height above the ground and a
level camera has n = (0, 1, 0).

Three ways to get it (paper §3.1):
  (a) mounting height + pitch + roll,
  (b) a camera-to-road transform (KITTI road's `Tr_cam_to_road`),
  (c) extrinsics R, T (world → camera) and a known ground in the world frame: the
      paper's A = [K|0][R T; 0 1] with y_w = h.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.validation import (
    as_float,
    check_finite,
    check_positive,
    check_shape,
    is_concrete,
)


def plane_from_height_pitch_roll(height, pitch=0.0, roll=0.0) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Plane of a camera mounted `height` metres above flat ground.

    Args:
      height: camera height above the ground, metres, > 0.
      pitch: radians; > 0 when the camera looks down (the horizon moves up in the image).
      roll: radians; > 0 when the camera's x axis (image right) tilts upwards, i.e. the
        ground's "down" direction leans to the image's left.

    Returns:
      normal: [..., 3] unit vector (−sin r·cos p, cos r·cos p, sin p).
      offset: [...] = height.
    """
    check_positive("camera height", height)
    check_finite("pitch", pitch)
    check_finite("roll", roll)
    height, pitch, roll = jnp.broadcast_arrays(*(as_float(v) for v in (height, pitch, roll)))
    normal = jnp.stack(
        [-jnp.sin(roll) * jnp.cos(pitch), jnp.cos(roll) * jnp.cos(pitch), jnp.sin(pitch)], -1
    )
    return normal, height


def plane_to_height_pitch_roll(normal, offset) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """Inverse of `plane_from_height_pitch_roll`: (height m, pitch rad, roll rad)."""
    normal, offset = validate_plane(normal, offset)
    pitch = jnp.arcsin(jnp.clip(normal[..., 2], -1.0, 1.0))
    roll = jnp.arctan2(-normal[..., 0], normal[..., 1])
    return offset, pitch, roll


def validate_plane(normal, offset) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Checks (eagerly) and normalises a plane; returns float32 (unit normal, offset)."""
    check_shape("plane normal", normal, (3,))
    check_finite("plane normal", normal)
    check_finite("plane offset", offset)
    if is_concrete(normal):
        norms = np.linalg.norm(np.asarray(normal, np.float64), axis=-1)
        if np.any(norms < 1e-9):
            raise InputError(f"plane normal must be non-zero, got {np.asarray(normal).tolist()}")
    normal = as_float(normal)
    scale = jnp.linalg.norm(normal, axis=-1)
    return normal / scale[..., None], as_float(offset) / scale


def translate_plane(normal, offset, translation) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The same plane seen from a frame whose points are X' = X + translation.

    KITTI: planes are usually given in the rectified camera-0 frame; image_02's frame
    is X₂ = X₀ + t with t = K⁻¹·P2[:, 3] (`KittiCalibration.cam2_offset`), so its plane
    is n·X₂ = h + n·t.
    """
    normal, offset = validate_plane(normal, offset)
    check_shape("translation", translation, (3,))
    t = as_float(translation)
    return normal, offset + jnp.sum(normal * t, -1)


def plane_from_camera_to_road(camera_to_road) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Plane from a rigid camera → road transform (KITTI road's `Tr_cam_to_road`).

    The road frame has y pointing down with the road surface at y = 0 (the camera sits
    at y ≈ −1.6 m), so for X_road = R·X_cam + t the road is R[1]·X_cam = −t[1].

    Args:
      camera_to_road: [3, 4] or [4, 4].

    Returns:
      (normal [3], offset) in the camera frame the transform starts from.
    """
    T = as_float(camera_to_road)
    if T.shape not in ((3, 4), (4, 4)):
        raise InputError(f"camera_to_road must have shape [3, 4] or [4, 4], got {T.shape}")
    check_finite("camera_to_road", T)
    normal, offset = T[1, :3], -T[1, 3]
    return _orient(*validate_plane(normal, offset))


def plane_from_extrinsics(
    rotation, translation, world_normal=(0.0, 1.0, 0.0), world_offset=0.0
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Plane in the camera frame from world → camera extrinsics and a known world ground.

    The camera maps world points by X_c = R·X_w + T (the paper's [R T; 0 1]). The
    ground is n_w·X_w = h_w in the world frame; the paper's choice is a world y axis
    pointing to the ground with y_w = h, i.e. n_w = (0, 1, 0), h_w = h. For a vehicle
    frame with z up and the ground at z = 0 (DDAD) use n_w = (0, 0, −1), h_w = 0.
    Substituting X_w = Rᵀ(X_c − T): (R·n_w)·X_c = h_w + (R·n_w)·T.

    Args:
      rotation: [3, 3] world → camera rotation R.
      translation: [3] world → camera translation T, metres.
      world_normal: [3] ground normal in the world frame.
      world_offset: ground offset in the world frame, metres.

    Returns:
      (normal [3], offset): the camera-frame plane, oriented so that offset > 0.
    """
    check_shape("rotation", rotation, (3, 3))
    check_shape("translation", translation, (3,))
    check_finite("rotation", rotation)
    check_finite("translation", translation)
    R = as_float(rotation)
    T = as_float(translation)
    n_w, h_w = validate_plane(world_normal, world_offset)
    n_c = R @ n_w
    normal, offset = _orient(*validate_plane(n_c, h_w + jnp.dot(n_c, T)))
    if is_concrete(offset) and float(offset) <= 0:
        raise InputError(f"camera height must be > 0, got {float(offset)} (camera on the plane)")
    return normal, offset


def _orient(normal, offset):
    """Flips (n, h) → (−n, −h) where needed so that h ≥ 0 (n points at the ground)."""
    sign = jnp.where(offset < 0, -1.0, 1.0)
    return normal * sign[..., None], offset * sign
