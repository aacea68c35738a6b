"""DDAD ground truth: DGP's LiDAR projection reproduces camviz's reference depth map."""

import numpy as np
import pytest

from data_pipelines.ddad import dgp_reader, ground_truth


@pytest.fixture
def scene_02(ddad_samples):
    splits = dgp_reader.read_scene_dataset(ddad_samples / "dgp_test_scene/scene_dataset_v1.0.json")
    (path,) = [p for p in splits["val"] if p.parent.name == "scene_02"]
    return dgp_reader.read_scene(path)


def test_projection_matches_camviz_reference(scene_02, ddad_samples):
    reference = np.load(ddad_samples / "camviz/ddad_eval.npz")["gt_depth"]
    depth = ground_truth.camera_ground_truth(scene_02, 1, "CAMERA_01")
    covered = depth > 0
    # The stored sweep is thinned to ~1/5 of the full one camviz projected.
    assert 5000 < covered.sum() < (reference > 0).sum()
    close = np.abs(depth[covered] - reference[covered]) < 1e-3
    assert close.mean() >= 0.99, (close.sum(), covered.sum())
    # DGP's own write order ("last") agrees equally well: differences are occlusions only.
    last = ground_truth.camera_ground_truth(scene_02, 1, "CAMERA_01", collision="last")
    assert np.array_equal(last > 0, covered)
    assert (np.abs(last[covered] - reference[covered]) < 1e-3).mean() >= 0.99
    assert np.all(depth[covered] <= last[covered])


def test_static_extrinsics_shift_depth_by_centimetres(scene_02, ddad_samples):
    reference = np.load(ddad_samples / "camviz/ddad_eval.npz")["gt_depth"]
    depth = ground_truth.camera_ground_truth(scene_02, 1, "CAMERA_01", use_extrinsics=True)
    both = (depth > 0) & (reference > 0)
    shift = np.median(depth[both] - reference[both])
    # LiDAR and camera are ~9 ms apart; the pose path compensates the car's motion.
    assert -0.05 < shift < -0.02, shift


def test_floor_indexing_and_collisions():
    K = np.array([[10.0, 0.0, 4.0], [0.0, 10.0, 3.0], [0.0, 0.0, 1.0]])
    points = np.array(
        [
            [0.199, 0.099, 1.0],  # u = 5.99, v = 3.99 → pixel (5, 3) by floor, not (6, 4)
            [0.1, 0.05, 1.0],  # u = 5.0, v = 3.5 → (5, 3)
            [0.2, 0.1, 2.0],  # same pixel, farther; written last
            [0.0, 0.0, -1.0],  # behind the camera
            [-0.45, 0.0, 1.0],  # u = -0.5: outside (DGP's truncation would use column 0)
        ]
    )
    nearest = ground_truth.project_to_depth_map(points, K, 6, 8)
    last = ground_truth.project_to_depth_map(points, K, 6, 8, collision="last")
    assert np.count_nonzero(nearest) == 1 and nearest[3, 5] == pytest.approx(1.0)
    assert np.count_nonzero(last) == 1 and last[3, 5] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="collision"):
        ground_truth.project_to_depth_map(points, K, 6, 8, collision="first")
    with pytest.raises(ValueError, match="points_camera"):
        ground_truth.project_to_depth_map(points[:, :2], K, 6, 8)


def test_masks_and_training_resolution(scene_02, ddad_samples):
    masks = ddad_samples / "masks"
    path = ground_truth.self_occlusion_mask_path(masks, "CAMERA_05")
    assert path.name == "05.png"
    mask = ground_truth.read_self_occlusion_mask(path)
    assert mask.shape == (1216, 1936) and 0.05 < 1 - mask.mean() < 0.15  # ego car ~9.5 %
    full = ground_truth.camera_ground_truth(scene_02, 0, "CAMERA_05")
    masked = ground_truth.camera_ground_truth(scene_02, 0, "CAMERA_05", valid_mask=mask)
    assert np.all(masked[~mask] == 0) and np.array_equal(masked[mask], full[mask])
    assert np.count_nonzero(full[~mask]) > 0  # LiDAR does hit the car body there
    # At the 384×640 training size the same points land on a coarser grid.
    small = ground_truth.camera_ground_truth(scene_02, 0, "CAMERA_05", image_size=(384, 640))
    assert small.shape == (384, 640)
    assert 0.5 * np.count_nonzero(full) < np.count_nonzero(small) < np.count_nonzero(full)
    assert abs(np.median(small[small > 0]) - np.median(full[full > 0])) < 1.0
    with pytest.raises(ValueError, match="camera"):
        ground_truth.self_occlusion_mask_path(masks, "FRONT")
    with pytest.raises(ValueError, match="sensor"):
        ground_truth.camera_ground_truth(scene_02, 0, "CAMERA_02")
    with pytest.raises(ValueError, match="sample_index"):
        ground_truth.camera_ground_truth(scene_02, 3, "CAMERA_01")
