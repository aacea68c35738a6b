"""Finding KITTI frames with calibration and LiDAR ground truth (raw and object layouts).

Raw layout (``<date>/<drive>/image_02/data/<frame>.png``): calibration from
``<date>/calib_cam_to_cam.txt`` + ``calib_velo_to_cam.txt``; ground truth, first found of
``<drive>/proj_depth/groundtruth/image_02/<frame>.png`` (annotated),
``<drive>/proj_depth/velodyne_raw/image_02/<frame>.png`` (one projected scan) and
``<drive>/velodyne_points/data/<frame>.bin`` (projected here).

Object layout (``<split>/image_2/<frame>.png``): ``<split>/calib/<frame>.txt`` and
``<split>/velodyne/<frame>.bin``. Road-layout calibration files (with ``Tr_cam_to_road``)
share that format.

Depth PNGs are uint16 / 256 = metres, 0 = no measurement.
"""

from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry import (
    KittiCalibration,
    project_velodyne,
    read_calibration_file,
    read_kitti_object_calibration,
    read_kitti_raw_calibration,
    read_velodyne_bin,
)


@dataclasses.dataclass(frozen=True)
class KittiFrame:
    """One image_02 frame and where its calibration and ground truth are.

    Attributes:
        frame_id: image path relative to the root, without suffix.
        group: "object" or the raw drive name (rows of the per-group table).
        image_path: RGB PNG.
        calibration: image_02 calibration.
        gt_path: depth PNG or Velodyne ``.bin``.
        gt_kind: "groundtruth", "velodyne_raw" or "velodyne_points".
        camera_to_road: [4, 4] KITTI road's ``Tr_cam_to_road`` (camera 0 -> road) or None.
    """

    frame_id: str
    group: str
    image_path: pathlib.Path
    calibration: KittiCalibration
    gt_path: pathlib.Path
    gt_kind: str
    camera_to_road: np.ndarray | None = None


def read_depth_png(path: str | pathlib.Path) -> np.ndarray:
    """KITTI depth PNG (uint16 / 256 m, 0 = none) -> float32 [H, W] metres."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise InputError(f"path {str(path)!r} is not a single-channel uint16 depth PNG")
    return raw.astype(np.float32) / 256.0


def read_rgb(path: str | pathlib.Path) -> np.ndarray:
    """uint8 RGB [H, W, 3] (OpenCV reads BGR)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"path {str(path)!r} is not a readable image")
    return np.ascontiguousarray(image[:, :, ::-1])


def load_ground_truth(frame: KittiFrame, image_shape: tuple[int, int]) -> np.ndarray:
    """Ground-truth z-depth float32 [H, W] metres of image_02 (0 = none)."""
    height, width = image_shape
    if frame.gt_kind == "velodyne_points":
        points = read_velodyne_bin(frame.gt_path)
        return project_velodyne(
            points, frame.calibration.velo_to_image, height, width, min_depth=0.5
        ).astype(np.float32)
    depth = read_depth_png(frame.gt_path)
    if depth.shape != (height, width):
        raise InputError(
            f"ground truth {frame.gt_path} has shape {depth.shape}, image has {(height, width)}"
        )
    return depth


def _raw_frames(root: pathlib.Path) -> list[KittiFrame]:
    frames = []
    calibrations: dict[pathlib.Path, KittiCalibration] = {}
    for image_path in sorted(root.rglob("image_02/data/*.png")):
        drive_dir = image_path.parents[2]
        date_dir = drive_dir.parent
        if not (date_dir / "calib_cam_to_cam.txt").is_file():
            continue
        name = image_path.stem
        candidates = (
            (drive_dir / "proj_depth/groundtruth/image_02" / f"{name}.png", "groundtruth"),
            (drive_dir / "proj_depth/velodyne_raw/image_02" / f"{name}.png", "velodyne_raw"),
            (drive_dir / "velodyne_points/data" / f"{name}.bin", "velodyne_points"),
        )
        found = next(((p, kind) for p, kind in candidates if p.is_file()), None)
        if found is None:
            continue
        if date_dir not in calibrations:
            calibrations[date_dir] = read_kitti_raw_calibration(date_dir)
        frames.append(
            KittiFrame(
                frame_id=str(image_path.relative_to(root).with_suffix("")),
                group=drive_dir.name,
                image_path=image_path,
                calibration=calibrations[date_dir],
                gt_path=found[0],
                gt_kind=found[1],
            )
        )
    return frames


def _object_frames(root: pathlib.Path) -> list[KittiFrame]:
    frames = []
    for image_path in sorted(root.rglob("image_2/*.png")):
        split_dir = image_path.parent.parent
        calib_path = split_dir / "calib" / f"{image_path.stem}.txt"
        velodyne_path = split_dir / "velodyne" / f"{image_path.stem}.bin"
        if not (calib_path.is_file() and velodyne_path.is_file()):
            continue
        entries = read_calibration_file(calib_path)
        camera_to_road = None
        if "Tr_cam_to_road" in entries and entries["Tr_cam_to_road"].size == 12:
            camera_to_road = np.eye(4)
            camera_to_road[:3] = entries["Tr_cam_to_road"].reshape(3, 4)
        frames.append(
            KittiFrame(
                frame_id=str(image_path.relative_to(root).with_suffix("")),
                group="object",
                image_path=image_path,
                calibration=read_kitti_object_calibration(calib_path),
                gt_path=velodyne_path,
                gt_kind="velodyne_points",
                camera_to_road=camera_to_road,
            )
        )
    return frames


def discover_frames(root: str | pathlib.Path) -> list[KittiFrame]:
    """Every frame under ``root`` (raw and object layouts) that has calibration and LiDAR.

    Frames without ground truth (e.g. KITTI road, which ships no scans) are left out.
    Sorted by frame id.
    """
    root = pathlib.Path(root)
    if not root.is_dir():
        raise InputError(f"kitti root {str(root)!r} is not a folder")
    frames = _raw_frames(root) + _object_frames(root)
    return sorted(frames, key=lambda f: f.frame_id)
