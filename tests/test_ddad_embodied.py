"""Embodied depth on DDAD scene_02 CAMERA_01 with ESPNetv2 labels vs the projected LiDAR."""

import numpy as np
import pytest

from data_pipelines.ddad.embodied import frame_embodied_stages, make_ddad_segmenter
from data_pipelines.ddad.frames import iter_ddad_frames
from ed_jax.geometry import plane_depth
from experiments import ddad_embodied


@pytest.fixture(scope="module")
def evaluated():
    from conftest import require_shared

    samples = require_shared("data", "ddad_samples")
    model = require_shared("models", "espnetv2_cityscapes", "espnetv2_cityscapes.onnx")
    frames = list(
        iter_ddad_frames(
            samples / "dgp_test_scene",
            "val",
            ["CAMERA_01"],
            masks_dir=samples / "masks",
            scenes=["scene_02"],
        )
    )
    segmenter = make_ddad_segmenter(model)
    return frames, segmenter, ddad_embodied.evaluate_frames(frames, segmenter)


def test_road_agreement_with_lidar(evaluated):
    frames, _, result = evaluated
    assert [f["id"] for f in result["frames"]] == [f"scene_02/0000{i}/CAMERA_01" for i in range(3)]
    for frame in result["frames"]:
        assert frame["plane"]["height"] == pytest.approx(1.5617, abs=1e-4)
        road = frame["stages"]["road"]
        assert road["pixels"] > 2000
        # Measured (see the DDAD README section): 0.353/0.840, 0.206/0.754, 0.182/0.661.
        assert 0.15 < road["within_5"] < 0.40 and 0.6 < road["within_10"] < 0.9
    pooled = result["pooled"]
    assert pooled["road"]["within_5"] == pytest.approx(0.246, abs=0.02)
    assert pooled["road"]["within_10"] == pytest.approx(0.751, abs=0.02)
    # Road pixels agree best; upright objects far less (the paper's Table 3 ordering).
    assert pooled["road"]["within_10"] > pooled["ground"]["within_10"]
    assert pooled["ground"]["within_10"] > pooled["scene"]["within_10"]


def test_road_stage_is_the_extrinsics_plane_on_road_labels(evaluated):
    frames, segmenter, _ = evaluated
    frame = frames[0]
    labels = segmenter.segment(frame.load_image())
    assert 0.3 < np.mean(labels == 7) < 0.5  # ESPNetv2 finds the road at 1024×640 input
    stages = frame_embodied_stages(frame, labels)
    height, width = frame.image_size
    plane, valid = plane_depth(
        frame.K.astype(np.float32), frame.plane_normal, frame.plane_offset, height, width,
        max_depth=200.0,
    )  # fmt: skip
    road = (labels == 7) & np.asarray(valid)
    np.testing.assert_allclose(stages.road[road], np.asarray(plane)[road], rtol=1e-5)
    assert np.all(stages.road[labels != 7] == 0)
    assert np.all(np.isfinite(stages.scene)) and np.all(stages.scene > 0)


def test_lidar_plane_lies_below_the_extrinsics_height(evaluated):
    frames, segmenter, _ = evaluated
    frame = frames[1]
    labels = segmenter.segment(frame.load_image())
    normal, offset = ddad_embodied.lidar_road_plane(frame, frame.ground_truth(), labels)
    # The road surface sits ~0.1 m above the vehicle frame's z = 0 here.
    assert 0.05 < frame.plane_offset - offset < 0.15
    # Its orientation agrees with the extrinsics within ~1° (measured 1.05°).
    assert float(np.dot(normal, frame.plane_normal)) > np.cos(np.radians(1.5))
