"""KITTI calibration files (raw, object and road layouts) for camera image_02.

KITTI's rectified cameras share one frame orientation; P2 = K·[I | t] projects points
of the rectified camera-0 frame into image_02, so image_02's own frame is X₂ = X₀ + t
with t = K⁻¹·P2[:, 3] (`cam2_offset`, ≈ (0.06, 0, 0) m). LiDAR depth maps use the third
homogeneous coordinate of P2·X₀, i.e. the z-depth in image_02's frame.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from ed_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class KittiCalibration:
    """Calibration of KITTI camera image_02 (all float64 numpy arrays).

    Attributes:
      K: [3, 3] rectified intrinsics of image_02 (P2[:, :3]), pixels.
      P2: [3, 4] projection of rectified camera-0 points into image_02.
      R_rect: [3, 3] rectifying rotation of camera 0 (R_rect_00 / R0_rect).
      velo_to_cam: [4, 4] Velodyne → rectified camera-0 frame (R_rect included), metres.
      cam2_offset: [3] t with X_cam2 = X_cam0 + t, metres.
      velo_to_image: [3, 4] P2 · velo_to_cam: Velodyne points → image_02 pixels · depth.
      image_size: (H, W) of the rectified image when the file states it (raw layout), else None.
    """

    K: np.ndarray
    P2: np.ndarray
    R_rect: np.ndarray
    velo_to_cam: np.ndarray
    cam2_offset: np.ndarray
    velo_to_image: np.ndarray
    image_size: tuple[int, int] | None = None

    @classmethod
    def from_matrices(cls, P2, R_rect, Tr_velo_to_cam, image_size=None) -> KittiCalibration:
        """Builds every derived field from P2 [3, 4], R_rect [3, 3] and Tr_velo_to_cam [3|4, 4]."""
        P2 = np.asarray(P2, np.float64).reshape(3, 4)
        R4 = np.eye(4)
        R4[:3, :3] = np.asarray(R_rect, np.float64).reshape(3, 3)
        Tr = np.eye(4)
        Tr[:3, :] = np.asarray(Tr_velo_to_cam, np.float64).reshape(-1, 4)[:3]
        K = P2[:, :3].copy()
        velo_to_cam = R4 @ Tr
        return cls(
            K=K,
            P2=P2,
            R_rect=R4[:3, :3],
            velo_to_cam=velo_to_cam,
            cam2_offset=np.linalg.solve(K, P2[:, 3]),
            velo_to_image=P2 @ velo_to_cam,
            image_size=image_size,
        )


def read_calibration_file(path) -> dict[str, np.ndarray]:
    """Parses a KITTI `key: v1 v2 ...` file into float64 arrays.

    Lines whose values are not all numbers (e.g. `calib_time: 09-Jan-2012 13:57:47`)
    are kept out; a numeric-looking line that fails to parse raises with path and line.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"calibration file not found: {path}")
    entries: dict[str, np.ndarray] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep or not key.strip():
            raise InputError(f"{path}:{number}: expected 'key: values', got {line!r}")
        key = key.strip()
        if key == "calib_time":
            continue
        try:
            entries[key] = np.array([float(v) for v in rest.split()], np.float64)
        except ValueError:
            raise InputError(f"{path}:{number}: non-numeric value in {line!r}") from None
    return entries


def _take(entries: dict, path, key: str, size: int) -> np.ndarray:
    if key not in entries:
        raise InputError(f"{path}: missing key {key!r} (found {sorted(entries)})")
    value = entries[key]
    if value.size != size:
        raise InputError(f"{path}: {key} must have {size} numbers, got {value.size}")
    if not np.all(np.isfinite(value)):
        raise InputError(f"{path}: {key} has non-finite values: {value.tolist()}")
    return value


def read_kitti_raw_calibration(date_dir) -> KittiCalibration:
    """KITTI raw: `<date>/calib_cam_to_cam.txt` and `<date>/calib_velo_to_cam.txt`."""
    date_dir = pathlib.Path(date_dir)
    cam_path = date_dir / "calib_cam_to_cam.txt"
    velo_path = date_dir / "calib_velo_to_cam.txt"
    cam = read_calibration_file(cam_path)
    velo = read_calibration_file(velo_path)
    P2 = _take(cam, cam_path, "P_rect_02", 12)
    R_rect = _take(cam, cam_path, "R_rect_00", 9)
    R = _take(velo, velo_path, "R", 9).reshape(3, 3)
    T = _take(velo, velo_path, "T", 3).reshape(3, 1)
    size = None
    if "S_rect_02" in cam:
        w, h = _take(cam, cam_path, "S_rect_02", 2)
        size = (int(round(h)), int(round(w)))
    return KittiCalibration.from_matrices(P2, R_rect, np.hstack([R, T]), size)


def read_kitti_object_calibration(path) -> KittiCalibration:
    """KITTI object / road: `calib/<frame>.txt` with P2, R0_rect and Tr_velo_to_cam."""
    entries = read_calibration_file(path)
    return KittiCalibration.from_matrices(
        _take(entries, path, "P2", 12),
        _take(entries, path, "R0_rect", 9),
        _take(entries, path, "Tr_velo_to_cam", 12),
    )


def read_kitti_road_calibration(path) -> tuple[KittiCalibration, np.ndarray]:
    """KITTI road: the object-layout fields plus `Tr_cam_to_road` as a [4, 4] matrix."""
    entries = read_calibration_file(path)
    T = np.eye(4)
    T[:3, :] = _take(entries, path, "Tr_cam_to_road", 12).reshape(3, 4)
    return read_kitti_object_calibration(path), T
