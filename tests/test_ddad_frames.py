"""DDAD frames and road planes: heights from the extrinsics, plane agrees with LiDAR ground."""

import numpy as np
import pytest

from data_pipelines.ddad import camera_plane, dgp_reader, frames, poses


def _frames(ddad_samples, split="val", **kwargs):
    root = ddad_samples / "dgp_test_scene"
    return list(frames.iter_ddad_frames(root, split, masks_dir=ddad_samples / "masks", **kwargs))


def test_scene_02_camera_heights_and_planes(ddad_samples):
    found = _frames(ddad_samples, scenes=["scene_02"])
    # 3 samples × the 4 benchmark cameras.
    assert [f.camera for f in found[:4]] == ["CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09"]
    assert len(found) == 12 and {f.sample_index for f in found} == {0, 1, 2}
    for frame in found:
        assert 1.53 <= round(frame.plane_offset, 2) <= 1.58, (frame.key, frame.plane_offset)
        assert frame.plane_offset == pytest.approx(frame.camera_to_vehicle[2, 3], abs=1e-6)
        assert np.linalg.norm(frame.plane_normal) == pytest.approx(1.0, abs=1e-6)
        assert frame.plane_normal[1] > 0.99  # cameras are mounted nearly level
    assert found[0].key == "scene_02/00000/CAMERA_01"
    assert found[0].mask_path.name == "01.png"


def test_plane_passes_through_lidar_ground_points(ddad_samples):
    (frame,) = _frames(ddad_samples, cameras=["CAMERA_01"], scenes=["scene_02"])[1:2]
    sample = frame.scene.samples[frame.sample_index]
    sweep = dgp_reader.load_point_cloud(frame.scene.path(sample.datums["LIDAR"]))
    ahead = (np.abs(sweep[:, 2]) < 0.15) & (sweep[:, 0] > 5) & (np.abs(sweep[:, 1]) < 4)
    vehicle_to_camera = poses.invert_pose(frame.camera_to_vehicle)
    ground = poses.transform_points(vehicle_to_camera, sweep[ahead])
    residual = ground @ frame.plane_normal - frame.plane_offset
    # The plane has the road's orientation (tight residuals) and lies just below the LiDAR's
    # road returns, which sit ~0.1 m above the vehicle frame's z = 0 on this sample.
    assert ahead.sum() > 500 and -0.15 < np.median(residual) < 0.0
    q25, q75 = np.percentile(residual, [25, 75])
    assert q75 - q25 < 0.08


def test_frame_ground_truth_intrinsics_and_mask(ddad_samples):
    (frame,) = _frames(ddad_samples, cameras=["CAMERA_05"], scenes=["scene_02"])[:1]
    small = frame.intrinsics((384, 640))
    np.testing.assert_allclose(small[0, 0], frame.K[0, 0] * 640 / 1936, rtol=1e-6)
    np.testing.assert_allclose(small[1, 2], (frame.K[1, 2] + 0.5) * 384 / 1216 - 0.5, rtol=1e-6)
    depth = frame.ground_truth()
    mask = frame.valid_mask()
    assert depth.shape == (1216, 1936) and np.all(depth[~mask] == 0) and depth.max() > 50
    assert frame.load_image().shape == (1216, 1936, 3)


def test_scene_01_lacks_camera_09_and_bad_input(ddad_samples, tmp_path):
    found = _frames(ddad_samples, scenes=["scene_01"])
    assert {f.camera for f in found} == {"CAMERA_01", "CAMERA_05", "CAMERA_06"}
    assert all(1.34 < f.plane_offset < 1.38 for f in found)  # a different, lower car
    with pytest.raises(ValueError, match="split"):
        _frames(ddad_samples, split="test")
    with pytest.raises(ValueError, match="root"):
        frames.find_scene_dataset(tmp_path)
    with pytest.raises(ValueError, match="camera height"):
        camera_plane.camera_ground_plane(np.eye(4))
