"""Embodied depth on DDAD scene_02 CAMERA_01 with ESPNetv2 labels vs the projected LiDAR."""

import json

import cv2
import numpy as np
import pytest

from data_pipelines.ddad.embodied import frame_embodied_stages, make_ddad_segmenter
from data_pipelines.ddad.embodied_eval import evaluate_frames, lidar_road_plane
from data_pipelines.ddad.frames import iter_ddad_frames
from ed_jax.geometry import plane_depth
from experiments import ddad_embodied, embodied_eval
from tests.helpers import require_shared


@pytest.fixture(scope="module")
def evaluated():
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
    return frames, segmenter, evaluate_frames(frames, segmenter)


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


def test_lidar_plane_is_a_plausible_mounting_that_fits_the_road_better(evaluated):
    frames, segmenter, _ = evaluated
    frame = frames[1]
    labels = segmenter.segment(frame.load_image())
    gt = frame.ground_truth()
    normal, offset = lidar_road_plane(frame, gt, labels)
    # The road-labelled points sit slightly above the vehicle frame's z = 0 (median
    # +0.11 m; cars and kerbs up to +0.4 m): the fit is at most 0.15 m higher and within
    # 2° of the extrinsics plane (measured 1.541 m against 1.562 m, 1.39°).
    assert 0.0 < frame.plane_offset - offset < 0.15
    assert float(np.dot(normal, frame.plane_normal)) > np.cos(np.radians(2.0))
    height, width = frame.image_size
    road = labels == 7

    def road_within_10(plane_normal, plane_offset):
        depth, valid = plane_depth(
            frame.K.astype(np.float32), plane_normal, plane_offset, height, width,
            max_depth=200.0,
        )  # fmt: skip
        scored = road & np.asarray(valid) & (gt > 0)
        return np.mean(np.abs(np.asarray(depth)[scored] - gt[scored]) < 0.1 * gt[scored])

    # Measured 0.912 against 0.740.
    assert road_within_10(normal, offset) > road_within_10(frame.plane_normal, frame.plane_offset)


def test_embodied_eval_dataset_ddad_reproduces_ddad_embodied(evaluated, tmp_path):
    _, _, expected = evaluated
    samples = require_shared("data", "ddad_samples")
    model = require_shared("models", "espnetv2_cityscapes", "espnetv2_cityscapes.onnx")
    out = tmp_path / "ddad.json"
    returned = embodied_eval.main(
        ["--dataset", "ddad", "--ddad-root", str(samples / "dgp_test_scene"),
         "--cameras", "CAMERA_01", "--scenes", "scene_02", "--masks", str(samples / "masks"),
         "--segmenter", f"onnx:{model}", "--out", str(out)]
    )  # fmt: skip
    written = json.loads(out.read_text())
    assert written == json.loads(json.dumps(returned))
    for key in ("frames", "pooled", "pooled_by_group"):
        assert written[key] == expected[key]
    assert set(written["pooled_by_group"]) == {"CAMERA_01"}
    assert written["pooled_by_group"]["CAMERA_01"] == written["pooled"]
    config = written["config"]
    assert config["dataset"] == "ddad" and config["plane"] == "extrinsics"
    assert config["max_depth"] == 200.0 and written["skipped"] == []
    # Measured with this command (README): pooled road within_5 0.2455, within_10 0.7511.
    assert written["pooled"]["road"]["within_5"] == pytest.approx(0.2455, abs=5e-4)
    assert written["pooled"]["road"]["within_10"] == pytest.approx(0.7511, abs=5e-4)
    road_pixels = sum(f["stages"]["road"]["pixels"] for f in written["frames"])
    assert written["pooled"]["road"]["pixels"] == road_pixels


def test_figures_of_one_frame_and_the_same_numbers(evaluated, tmp_path):
    frames, segmenter, expected = evaluated
    one = frames[:1]
    result = evaluate_frames(one, segmenter, figures=tmp_path)
    assert result["frames"] == expected["frames"][:1]
    written = sorted(p.name for p in tmp_path.glob("*.png"))
    assert written == [
        "scene_02__00000__CAMERA_01_errors.png",
        "scene_02__00000__CAMERA_01_stages.png",
    ]
    for name in written:
        assert cv2.imread(str(tmp_path / name)).shape[0] > 300


class _NoRoadSegmenter:
    """Every pixel is sky: no road LiDAR points for a plane fit."""

    def segment(self, image, *, image_path=None):
        return np.full(image.shape[:2], 23, np.uint8)


def test_lidar_plane_without_road_points_keeps_the_extrinsics(evaluated):
    frames, _, _ = evaluated
    result = evaluate_frames(frames[:1], _NoRoadSegmenter(), plane="lidar")
    frame = result["frames"][0]
    assert frame["plane"]["source"] == "extrinsics (lidar fit failed)"
    assert frame["plane"]["height"] == pytest.approx(frames[0].plane_offset, abs=1e-4)
    assert frame["road_label_fraction"] == 0.0 and frame["stages"]["road"]["pixels"] == 0
    with pytest.raises(ValueError, match="plane must be one of"):
        evaluate_frames(frames[:1], _NoRoadSegmenter(), plane="nominal")


class _StraightRoadSegmenter:
    """A straight road 3 m either side of the camera on the frame's extrinsics plane tilted
    by ``pitch_deg`` about the camera's x axis (known geometry); sidewalk elsewhere."""

    def __init__(self, frame, pitch_deg):
        angle = np.radians(pitch_deg)
        tilt = np.array(
            [[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]]
        )
        self.normal = tilt @ np.asarray(frame.plane_normal, np.float64)
        self.frame = frame

    def segment(self, image, *, image_path=None):
        frame, normal = self.frame, self.normal
        height, width = image.shape[:2]
        K = np.asarray(frame.K, np.float64)
        depth, valid = plane_depth(
            K.astype(np.float32), normal, float(frame.plane_offset), height, width, 60.0
        )
        v, u = np.mgrid[0:height, 0:width]
        points = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
        points = points * np.asarray(depth)[..., None]
        forward = np.array([0.0, 0.0, 1.0]) - normal[2] * normal  # straight ahead, in the plane
        lateral = np.cross(normal, forward / np.linalg.norm(forward))
        road = np.asarray(valid) & (np.abs(points @ lateral) < 3.0)
        return np.where(road, 7, 8).astype(np.uint8)


def test_estimated_plane_corrects_the_extrinsics_or_keeps_them(evaluated):
    frames, segmenter, extrinsics = evaluated
    # ESPNetv2's labels of these frames: no confident estimate, so the extrinsics plane.
    result = evaluate_frames(frames, segmenter, plane="estimated")
    for frame, reference in zip(result["frames"], extrinsics["frames"], strict=True):
        plane = frame["plane"]
        assert plane["source"] == "extrinsics (estimate not confident)"
        assert plane["fallback"] is True and plane["reason"]
        assert plane["height"] == reference["plane"]["height"]
        assert frame["stages"] == reference["stages"]
    # A road on a plane 1° steeper than the extrinsics': the estimate finds that plane.
    known = _StraightRoadSegmenter(frames[0], 1.0)
    result = evaluate_frames(frames[:1], known, plane="estimated")
    plane = result["frames"][0]["plane"]
    assert plane["source"] == "estimated" and plane["fallback"] is False
    reference = evaluate_frames(frames[:1], known)["frames"][0]["plane"]
    assert plane["pitch_deg"] - reference["pitch_deg"] == pytest.approx(1.0, abs=0.1)
    assert plane["roll_deg"] == pytest.approx(reference["roll_deg"], abs=0.1)
    assert plane["height_m"] == pytest.approx(frames[0].plane_offset, abs=1e-4)


def test_embodied_eval_ddad_reads_label_files(evaluated, tmp_path):
    """--labels-root: PNGs at each image's path relative to the folder of the scene folders."""
    frames, _, _ = evaluated
    root = frames[0].scene.directory.parent
    labels = tmp_path / "labels"
    for frame in frames:
        path = labels / frame.image_path.relative_to(root).with_suffix(".png")
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), np.full(frame.image_size, 7, np.uint8))  # all road
    result = embodied_eval.main(
        ["--dataset", "ddad", "--ddad-root", str(root), "--cameras", "CAMERA_01",
         "--scenes", "scene_02", "--labels-root", str(labels), "--out", str(tmp_path / "r.json")]
    )  # fmt: skip
    assert [f["id"] for f in result["frames"]] == [f.key for f in frames]
    assert result["config"]["segmentation"] == str(labels)
    for frame in result["frames"]:
        assert frame["road_label_fraction"] == 1.0
        # Everything is road, so the road stage is the plane depth, like the surface stage.
        assert frame["stages"]["road"] == frame["stages"]["surface"]
        assert frame["stages"]["road"]["pixels"] > 2000
    # experiments.ddad_embodied runs the same evaluation (files:DIR) and writes it as JSON.
    out = tmp_path / "ddad_embodied.json"
    same = ddad_embodied.main(
        ["--ddad-root", str(root), "--scenes", "scene_02", "--segmenter", f"files:{labels}",
         "--out", str(out)]
    )  # fmt: skip
    assert same["plane"] == "extrinsics" and same["frames"] == result["frames"]
    assert json.loads(out.read_text()) == json.loads(json.dumps(same))
