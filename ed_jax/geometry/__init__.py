"""Pure camera and ground-plane geometry (arrays in, arrays out).

Conventions, fixed once for the whole library:
  * camera frame x right, y down, z forward; metres; depth = z-depth unless a name
    says `range`; invalid depth is 0 (with a separate mask where it matters);
  * pixel (u, v) = (column, row) index, its centre at integer coordinates, its ray
    K⁻¹[u, v, 1];
  * ground plane n·X = h, n a unit normal pointing from the camera to the ground,
    h > 0 the camera height.

Every `jnp` function works under `jax.jit`, `jax.vmap` and `jax.grad` and accepts
NumPy arrays; user-facing inputs are validated eagerly with a `ValueError` that names
the argument and the value.
"""

from ed_jax.geometry.camera_file import CameraSpec, camera_from_dict, read_camera_file
from ed_jax.geometry.ground_plane import (
    plane_from_camera_to_road,
    plane_from_extrinsics,
    plane_from_height_pitch_roll,
    plane_to_height_pitch_roll,
    translate_plane,
    validate_plane,
)
from ed_jax.geometry.intrinsics import (
    KB_CROP_HEIGHT,
    KB_CROP_WIDTH,
    crop_intrinsics,
    invert_intrinsics,
    kb_crop_offsets,
    make_intrinsics,
    resize_intrinsics,
    scale_intrinsics,
)
from ed_jax.geometry.kitti_calibration import (
    KittiCalibration,
    read_calibration_file,
    read_kitti_object_calibration,
    read_kitti_raw_calibration,
    read_kitti_road_calibration,
)
from ed_jax.geometry.lidar import project_velodyne, read_velodyne_bin
from ed_jax.geometry.plane_depth import horizon_row, plane_depth, plane_range
from ed_jax.geometry.plane_fit import (
    fit_plane_least_squares,
    fit_plane_ransac,
    fit_plane_robust,
)
from ed_jax.geometry.rays import (
    depth_to_points,
    pixel_grid,
    pixel_rays,
    points_to_depth,
    project_points,
    scatter_nearest,
    unproject_pixels,
)

__all__ = [
    "KB_CROP_HEIGHT",
    "KB_CROP_WIDTH",
    "CameraSpec",
    "KittiCalibration",
    "camera_from_dict",
    "crop_intrinsics",
    "depth_to_points",
    "fit_plane_least_squares",
    "fit_plane_ransac",
    "fit_plane_robust",
    "horizon_row",
    "invert_intrinsics",
    "kb_crop_offsets",
    "make_intrinsics",
    "pixel_grid",
    "pixel_rays",
    "plane_depth",
    "plane_from_camera_to_road",
    "plane_from_extrinsics",
    "plane_from_height_pitch_roll",
    "plane_range",
    "plane_to_height_pitch_roll",
    "points_to_depth",
    "project_points",
    "project_velodyne",
    "read_calibration_file",
    "read_camera_file",
    "read_kitti_object_calibration",
    "read_kitti_raw_calibration",
    "read_kitti_road_calibration",
    "read_velodyne_bin",
    "resize_intrinsics",
    "scale_intrinsics",
    "scatter_nearest",
    "translate_plane",
    "unproject_pixels",
    "validate_plane",
]
