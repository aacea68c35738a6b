"""DGP reader: quaternion poses, scene dataset splits, scenes, calibration, sweeps."""

import json

import numpy as np
import pytest

from data_pipelines.ddad import dgp_reader, poses


def _scene_02(ddad_samples):
    root = ddad_samples / "dgp_test_scene"
    splits = dgp_reader.read_scene_dataset(root / "scene_dataset_v1.0.json")
    (path,) = [p for p in splits["val"] if p.parent.name == "scene_02"]
    return dgp_reader.read_scene(path)


def test_quaternion_rotation_matches_axis_angle():
    # 90° about z (qw = cos 45°, qz = sin 45°) maps x to y: Hamilton, scalar first.
    c = np.cos(np.pi / 4)
    rotation = poses.quaternion_to_rotation(c, 0.0, 0.0, c)
    np.testing.assert_allclose(rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    # Non-unit input is normalised; q and -q give the same rotation.
    np.testing.assert_allclose(poses.quaternion_to_rotation(-2 * c, 0, 0, -2 * c), rotation)
    with pytest.raises(ValueError, match="quaternion"):
        poses.quaternion_to_rotation(0.0, 0.0, 0.0, 0.0)


def test_pose_from_json_and_inverse():
    pose = {
        "rotation": {"qw": 0.5, "qx": -0.5, "qy": 0.5, "qz": -0.5},
        "translation": {"x": 1.0, "y": 2.0, "z": 3.0},
    }
    transform = poses.pose_from_json(pose)
    np.testing.assert_allclose(transform[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(poses.invert_pose(transform) @ transform, np.eye(4), atol=1e-12)
    points = np.array([[0.0, 0.0, 1.0], [4.0, -1.0, 2.0]])
    moved = poses.transform_points(transform, points)
    np.testing.assert_allclose(poses.transform_points(poses.invert_pose(transform), moved), points)
    # protobuf JSON drops zero fields: a missing qx..qz or x..z means 0.
    np.testing.assert_allclose(
        poses.pose_from_json({"rotation": {"qw": 1}, "translation": {}}), np.eye(4)
    )
    with pytest.raises(ValueError, match="pose"):
        poses.pose_from_json({"rotation": {"qw": 1.0}})


def test_scene_dataset_splits(ddad_samples):
    splits = dgp_reader.read_scene_dataset(ddad_samples / "dgp_test_scene/scene_dataset_v1.0.json")
    assert set(splits) == {"train", "val"}
    assert [p.parent.name for p in splits["train"]] == ["scene_01", "scene_02"]
    assert all(p.exists() for p in splits["train"] + splits["val"])


def test_scene_02_samples_calibration_and_sweeps(ddad_samples):
    scene = _scene_02(ddad_samples)
    assert len(scene.samples) == 3
    sample = scene.samples[1]
    assert sorted(sample.datums) == [
        "CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_07", "CAMERA_08", "CAMERA_09", "LIDAR",
    ]  # fmt: skip
    camera = sample.datums["CAMERA_01"]
    assert camera.kind == "image" and camera.image_size == (1216, 1936)
    assert camera.filename.endswith(".jpg") and scene.path(camera).exists()
    lidar = sample.datums["LIDAR"]
    assert lidar.kind == "point_cloud" and lidar.point_format == ("X", "Y", "Z", "INTENSITY")
    # The camviz frame stores this very camera pose (sensor → world) and extrinsics.
    reference = np.load(ddad_samples / "camviz/ddad_eval.npz")
    np.testing.assert_allclose(camera.pose, reference["pose"], atol=1e-9)
    calibration = scene.calibration(sample)
    np.testing.assert_allclose(
        calibration.extrinsics["CAMERA_01"], reference["extrinsics"], atol=1e-9
    )
    np.testing.assert_allclose(calibration.intrinsics["CAMERA_01"], reference["intrinsics_full"])
    assert "LIDAR" not in calibration.intrinsics  # all-zero intrinsics are not a camera
    np.testing.assert_allclose(calibration.extrinsics["LIDAR"], np.eye(4))
    heights = [calibration.camera_height(f"CAMERA_0{i}") for i in (1, 5, 6, 7, 8, 9)]
    # 1.53–1.58 m to the centimetre (CAMERA_09 is 1.5298 m).
    assert all(1.53 <= round(h, 2) <= 1.58 for h in heights), heights
    points = dgp_reader.load_point_cloud(scene.path(lidar))
    assert points.shape[1] == 4 and 40_000 < points.shape[0] < 60_000
    # Vehicle frame has its origin on the road: the ground points' height mode is ~0.
    counts, edges = np.histogram(points[:, 2], bins=np.arange(-1.0, 3.0, 0.1))
    assert abs(edges[np.argmax(counts)]) < 0.15
    image = dgp_reader.load_image(scene.path(camera))
    assert image.shape == (1216, 1936, 3) and image.dtype == np.uint8


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        dgp_reader.read_scene_dataset(tmp_path / "missing.json")
    (tmp_path / "other.json").write_text(json.dumps({"splits": {}}))
    with pytest.raises(ValueError, match="scene_splits"):
        dgp_reader.read_scene_dataset(tmp_path / "other.json")
    np.savez(tmp_path / "sweep.npz", points=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="'data'"):
        dgp_reader.load_point_cloud(tmp_path / "sweep.npz")
    with pytest.raises(ValueError, match="readable image"):
        dgp_reader.load_image(tmp_path / "sweep.npz")
