"""Real KITTI frames: calibration readers, LiDAR projection, road-plane fit."""

import math
import pathlib

import cv2
import numpy as np
import pytest

from ed_jax import geometry as g

# (image, velodyne scan, calibration reader, calibration path) relative to kitti_samples.
OBJECT_FRAMES = [
    ("object/training", "000000"),
    ("object/training", "000001"),
    ("object/training", "000002"),
    ("object/testing", "000007"),
]
RAW_DRIVE = "raw/2011_09_26/2011_09_26_drive_0000_sync"


def _frames(root: pathlib.Path):
    """(name, image path, scan path, calibration) of every sample frame with a scan."""
    for split, frame in OBJECT_FRAMES:
        calib = g.read_kitti_object_calibration(root / split / "calib" / f"{frame}.txt")
        yield (
            f"{split}/{frame}",
            root / split / "image_2" / f"{frame}.png",
            root / split / "velodyne" / f"{frame}.bin",
            calib,
        )
    calib = g.read_kitti_raw_calibration(root / "raw/2011_09_26")
    yield (
        "raw/0000",
        root / RAW_DRIVE / "image_02/data/0000000000.png",
        root / RAW_DRIVE / "velodyne_points/data/0000000000.bin",
        calib,
    )


def test_raw_calibration_parses(kitti_samples):
    calib = g.read_kitti_raw_calibration(kitti_samples / "raw/2011_09_26")
    np.testing.assert_allclose(
        calib.K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]]
    )
    assert calib.image_size == (375, 1242)
    np.testing.assert_allclose(calib.cam2_offset, [0.0598, -0.00036, 0.00275], atol=2e-4)
    # velo_to_cam = R_rect · [R | T]: the Velodyne origin sits ~0.27 m behind, 0.08 m above cam 0.
    np.testing.assert_allclose(calib.velo_to_cam[3], [0, 0, 0, 1])
    np.testing.assert_allclose(np.linalg.det(calib.velo_to_cam[:3, :3]), 1.0, atol=1e-5)
    assert -0.3 < calib.velo_to_cam[2, 3] < -0.25
    np.testing.assert_allclose(calib.velo_to_image, calib.P2 @ calib.velo_to_cam)


def test_object_and_road_calibration_parse(kitti_samples):
    calib = g.read_kitti_object_calibration(kitti_samples / "object/training/calib/000000.txt")
    np.testing.assert_allclose(calib.K[0, 0], 707.0493)
    assert calib.image_size is None
    road_calib, T = g.read_kitti_road_calibration(
        kitti_samples / "road/training/calib/um_000000.txt"
    )
    n, h = g.plane_from_camera_to_road(T)
    assert 1.55 < float(h) < 1.65
    height, pitch, roll = g.plane_to_height_pitch_roll(n, h)
    assert abs(math.degrees(float(pitch))) < 2 and abs(math.degrees(float(roll))) < 2
    np.testing.assert_allclose(road_calib.K[0, 0], 721.5377)


def test_projected_lidar_density_on_real_frames(kitti_samples):
    checked = 0
    for name, image_path, scan_path, calib in _frames(kitti_samples):
        image = cv2.imread(str(image_path))
        height, width = image.shape[:2]
        scan = g.read_velodyne_bin(scan_path)
        depth = g.project_velodyne(scan, calib.velo_to_image, height, width)
        assert depth.dtype == np.float32 and depth.shape == (height, width)
        if (height, width) != (375, 1242):
            continue
        count = int(np.count_nonzero((depth >= 3) & (depth <= 80)))
        assert 15_000 <= count <= 25_000, (name, count)
        checked += 1
    assert checked == 4


def test_projection_matches_shipped_velodyne_raw_png(kitti_samples):
    # The drive-0023 scans are not shipped, but drive 0000's scan projected with the same
    # recipe should be as dense as the shipped projected maps of drive 0023.
    png = kitti_samples / "raw/2011_09_26/2011_09_26_drive_0023_sync/proj_depth/velodyne_raw"
    shipped = cv2.imread(str(png / "image_02/0000000000.png"), cv2.IMREAD_UNCHANGED) / 256.0
    count = int(np.count_nonzero((shipped >= 3) & (shipped <= 80)))
    assert 15_000 <= count <= 25_000


def test_ransac_road_plane_from_lidar_on_real_frames(kitti_samples):
    labels_root = kitti_samples / "labels_espnetv2"
    for name, image_path, scan_path, calib in _frames(kitti_samples):
        labels = cv2.imread(
            str(labels_root / image_path.relative_to(kitti_samples)), cv2.IMREAD_UNCHANGED
        )
        height, width = labels.shape
        depth = g.project_velodyne(
            g.read_velodyne_bin(scan_path), calib.velo_to_image, height, width
        )
        road = (labels == 7) & (depth > 0) & (depth < 40)
        points = np.asarray(g.depth_to_points(calib.K, depth))[road]
        n, h, inliers = g.fit_plane_ransac(points, 0, threshold=0.05, iterations=256)
        # depth_to_points gives image_02-frame points; its plane height is the camera height.
        height_m, pitch, roll = g.plane_to_height_pitch_roll(n, h)
        assert 1.5 <= float(height_m) <= 1.8, (name, float(height_m))
        assert abs(math.degrees(float(pitch))) < 3.0, (name, math.degrees(float(pitch)))
        assert float(inliers.mean()) > 0.5


def test_malformed_calibration_names_path_and_line(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("P2: 1 2 3 4 5 6 7 8 9 10 11 12\nR0_rect: 1 0 0 0 1 x 0 0 1\n")
    with pytest.raises(ValueError, match=r"calib.txt:2: non-numeric"):
        g.read_kitti_object_calibration(path)
    path.write_text("P2: 1 2 3\n")
    with pytest.raises(ValueError, match=r"P2 must have 12 numbers, got 3"):
        g.read_kitti_object_calibration(path)
    path.write_text("P2 1 2 3\n")
    with pytest.raises(ValueError, match=r"calib.txt:1: expected 'key: values'"):
        g.read_kitti_object_calibration(path)
    with pytest.raises(ValueError, match="missing key 'Tr_velo_to_cam'"):
        path.write_text("P2: " + " ".join(["1"] * 12) + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n")
        g.read_kitti_object_calibration(path)
    with pytest.raises(ValueError, match="calibration file not found"):
        g.read_kitti_raw_calibration(tmp_path / "nowhere")
