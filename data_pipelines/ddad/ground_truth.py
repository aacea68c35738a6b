"""DDAD depth ground truth: LiDAR sweeps projected into the cameras as DGP does.

DGP (``dgp/utils/camera.py::generate_depth_map``, used by its synchronised datasets with
``generate_depth_from_datum="lidar"``) builds a camera's depth map by

1. moving the sweep to the world with the LiDAR datum's pose,
2. into the camera with the inverse of the camera datum's pose (both poses are at their
   own timestamps, so the ~9 ms between LiDAR and camera is compensated by ego motion),
3. projecting with K (no distortion) and indexing pixels by truncating (u, v) to integers,
4. keeping points with z > 0 inside the image.

Here step 3 floors (u, v): the same pixels for every point inside the image; DGP's
``astype(int)`` also maps −1 < u < 0 to column 0, a one-pixel border artefact not kept.
When several points fall into one pixel DGP keeps whichever NumPy writes last; the
default here keeps the nearest (smallest z), the physically meaningful choice;
``collision="last"`` reproduces DGP's write order.

Note the pixel convention: DGP's pixel (u, v) holds points projected into [u, u+1) ×
[v, v+1), i.e. centred half a pixel right/below the ed_jax integer-centre convention.
At DDAD focal lengths (≥ 1000 px) that is under 0.05 % of a ray's angle, far below
LiDAR noise, so K is used unchanged everywhere else.
"""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from data_pipelines.ddad.dgp_reader import DgpCalibration, DgpDatum, DgpScene, load_point_cloud
from data_pipelines.ddad.poses import invert_pose, transform_points
from ed_jax.errors import InputError
from ed_jax.geometry.intrinsics import resize_intrinsics
from ed_jax.geometry.rays import scatter_nearest

COLLISIONS = ("nearest", "last")


def lidar_to_camera_from_poses(lidar: DgpDatum, camera: DgpDatum) -> np.ndarray:
    """LiDAR → camera transform through the world: inv(camera.pose) @ lidar.pose. [4, 4]."""
    return invert_pose(camera.pose) @ lidar.pose


def lidar_to_camera_from_extrinsics(
    calibration: DgpCalibration, lidar_name: str, camera_name: str
) -> np.ndarray:
    """LiDAR → camera transform from the static extrinsics (no ego-motion compensation). [4, 4].

    Shifts DDAD depths by a few centimetres against the pose-based transform, because LiDAR
    and camera timestamps differ by ~9 ms on a moving car.
    """
    for name in (lidar_name, camera_name):
        if name not in calibration.extrinsics:
            raise InputError(f"sensor {name!r} not in calibration {list(calibration.extrinsics)}")
    return invert_pose(calibration.extrinsics[camera_name]) @ calibration.extrinsics[lidar_name]


def project_to_depth_map(
    points_camera, K, height: int, width: int, *, collision: str = "nearest"
) -> np.ndarray:
    """Sparse z-depth map of camera-frame points with DGP's floor pixel indexing.

    Args:
      points_camera: [N, >=3] metres in the camera optical frame (x right, y down, z forward).
      K: [3, 3] intrinsics of the (height, width) image.
      height, width: output size in pixels.
      collision: "nearest" (smallest z wins a pixel) or "last" (DGP's write order).

    Returns:
      depth: [height, width] float32 metres, 0 where no point lands.

    Raises:
      ValueError: on a bad shape, size or collision rule.
    """
    if collision not in COLLISIONS:
        raise InputError(f"collision must be one of {COLLISIONS}, got {collision!r}")
    if int(height) <= 0 or int(width) <= 0:
        raise InputError(f"height and width must be positive, got {height}x{width}")
    points = np.asarray(points_camera, np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise InputError(f"points_camera must have shape [N, >=3], got {points.shape}")
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"K must be a finite [3, 3] matrix, got shape {K.shape}")
    points = points[points[:, 2] > 0, :3]
    projected = points @ K.T
    u = np.floor(projected[:, 0] / projected[:, 2]).astype(np.int64)
    v = np.floor(projected[:, 1] / projected[:, 2]).astype(np.int64)
    z = points[:, 2]
    if collision == "nearest":
        return scatter_nearest(u, v, z, int(height), int(width))
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.zeros((int(height), int(width)), np.float32)
    depth[v[inside], u[inside]] = z[inside]
    return depth


def read_self_occlusion_mask(path, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """DDAD self-occlusion mask (255 = valid, 0 = ego vehicle) as bool [H, W], True = valid.

    Args:
      path: the mask PNG (TRI-ML/vidar ``data/masks/ddad/XX.png``).
      image_size: optional (height, width) to resize to (nearest neighbour).
    """
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise InputError(f"path is not a readable mask image: {path}")
    if image_size is not None and tuple(mask.shape) != tuple(image_size):
        mask = cv2.resize(mask, (image_size[1], image_size[0]), interpolation=cv2.INTER_NEAREST)
    return mask > 127


def self_occlusion_mask_path(masks_dir, camera: str) -> pathlib.Path:
    """Mask file of a camera: ``masks_dir / "01.png"`` for "CAMERA_01"."""
    suffix = camera.rsplit("_", 1)[-1]
    if not suffix.isdigit():
        raise InputError(f"camera must be named like 'CAMERA_01', got {camera!r}")
    return pathlib.Path(masks_dir) / f"{suffix}.png"


def camera_ground_truth(
    scene: DgpScene,
    sample_index: int,
    camera: str,
    *,
    lidar: str = "LIDAR",
    use_extrinsics: bool = False,
    image_size: tuple[int, int] | None = None,
    valid_mask=None,
    collision: str = "nearest",
) -> np.ndarray:
    """Projected LiDAR depth of one camera of one sample.

    Args:
      scene: the parsed scene.
      sample_index: which sample.
      camera: camera name, e.g. "CAMERA_01".
      lidar: LiDAR datum name.
      use_extrinsics: project with the static extrinsics instead of the per-datum poses
        (DGP's default is the poses).
      image_size: (height, width) to render at (K resized to it); default full resolution.
      valid_mask: optional bool [height, width] (True = keep), e.g. the self-occlusion mask.
      collision: see :func:`project_to_depth_map`.

    Returns:
      depth: [height, width] float32 metres, 0 = no LiDAR point (or masked out).
    """
    if not 0 <= sample_index < len(scene.samples):
        raise InputError(f"sample_index must be in [0, {len(scene.samples)}), got {sample_index}")
    sample = scene.samples[sample_index]
    for name in (lidar, camera):
        if name not in sample.datums:
            raise InputError(f"sensor {name!r} not in sample: {sorted(sample.datums)}")
    lidar_datum, camera_datum = sample.datums[lidar], sample.datums[camera]
    calibration = scene.calibration(sample)
    if use_extrinsics:
        transform = lidar_to_camera_from_extrinsics(calibration, lidar, camera)
    else:
        transform = lidar_to_camera_from_poses(lidar_datum, camera_datum)
    points = transform_points(transform, load_point_cloud(scene.path(lidar_datum)))
    full_size = camera_datum.image_size
    K = calibration.intrinsics[camera]
    height, width = full_size if image_size is None else image_size
    if (height, width) != tuple(full_size):
        K = np.asarray(resize_intrinsics(K, full_size, (height, width)), np.float64)
    depth = project_to_depth_map(points, K, height, width, collision=collision)
    if valid_mask is not None:
        valid_mask = np.asarray(valid_mask, bool)
        if valid_mask.shape != depth.shape:
            raise InputError(f"valid_mask must have shape {depth.shape}, got {valid_mask.shape}")
        depth = np.where(valid_mask, depth, 0.0).astype(np.float32)
    return depth
