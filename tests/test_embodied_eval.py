"""The embodied-depth evaluation command on the real KITTI sample frames.

The nominal-plane numbers are checked against an independent computation written here from
the KITTI file formats (own calibration parsing, own Velodyne projection, own ray-plane
depth), and against the reference numbers in kitti_samples/README.md.
"""

import json
import pathlib

import cv2
import numpy as np
import pytest

from data_pipelines.kitti.embodied_eval import (
    evaluate_kitti_frames,
    kitti_segmenter,
    load_kitti_frames,
)
from data_pipelines.kitti.frames import discover_frames, load_ground_truth
from ed_jax.embodied.evaluation import markdown_tables
from ed_jax.errors import InputError
from experiments import embodied_eval
from tests.helpers import require_shared

DRIVE = "2011_09_26_drive_0023_sync"
# kitti_samples/README.md: (road within_5, within_10, ground within_5, within_10).
REFERENCE = {"object": (0.508, 0.796, 0.403, 0.701), DRIVE: (0.452, 0.885, 0.453, 0.879)}
GROUND_IDS = [6, 7, 8, 9, 10, 22]


def parse_calibration(path):
    values = {}
    for line in pathlib.Path(path).read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            values[key.strip()] = np.array([float(x) for x in rest.split()])
        except ValueError:
            pass
    return values


def independent_frame(samples, image_path):
    """(labels, plane depth, gt) of one frame, computed without the library."""
    relative = image_path.relative_to(samples)
    labels = cv2.imread(str(samples / "labels_espnetv2" / relative), cv2.IMREAD_UNCHANGED)
    height, width = labels.shape
    if relative.parts[0] == "raw":
        drive = image_path.parents[2]
        cam = parse_calibration(drive.parent / "calib_cam_to_cam.txt")
        P2 = cam["P_rect_02"].reshape(3, 4)
        gt_png = drive / "proj_depth/velodyne_raw/image_02" / image_path.name
        gt = cv2.imread(str(gt_png), cv2.IMREAD_UNCHANGED).astype(np.float64) / 256.0
    else:
        split = image_path.parent.parent
        calib = parse_calibration(split / "calib" / f"{image_path.stem}.txt")
        P2 = calib["P2"].reshape(3, 4)
        R0 = np.eye(4)
        R0[:3, :3] = calib["R0_rect"].reshape(3, 3)
        Tr = np.eye(4)
        Tr[:3] = calib["Tr_velo_to_cam"].reshape(3, 4)
        scan = np.fromfile(split / "velodyne" / f"{image_path.stem}.bin", np.float32)
        xyz1 = np.c_[scan.reshape(-1, 4)[:, :3], np.ones(scan.size // 4)]
        p = xyz1 @ (P2 @ R0 @ Tr).T
        p = p[p[:, 2] > 0.5]
        u = np.round(p[:, 0] / p[:, 2]).astype(int)
        v = np.round(p[:, 1] / p[:, 2]).astype(int)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        gt = np.full((height, width), np.inf)
        np.minimum.at(gt, (v[inside], u[inside]), p[inside, 2])  # the nearest point wins
        gt[np.isinf(gt)] = 0.0
    K = P2[:, :3]
    # Nominal plane: 1.65 m under rectified camera 0; image_02's origin is K⁻¹·P2[:, 3] away.
    normal = np.array([0.0, 1.0, 0.0])
    offset = 1.65 + normal @ np.linalg.solve(K, P2[:, 3])
    v_idx, u_idx = np.mgrid[0:height, 0:width]
    rays = np.stack([u_idx, v_idx, np.ones_like(u_idx)], -1) @ np.linalg.inv(K).T
    cosine = rays @ normal
    with np.errstate(divide="ignore"):
        depth = np.where(cosine > 0, offset / cosine, 0.0)
    depth[depth > 80] = 0.0
    return labels, depth, gt


def independent_numbers(samples, image_paths):
    counts = {"road": np.zeros(3), "ground": np.zeros(3)}
    for image_path in image_paths:
        labels, depth, gt = independent_frame(samples, image_path)
        valid = (gt > 0) & (gt <= 80) & (depth > 0)
        for name, mask in (("road", labels == 7), ("ground", np.isin(labels, GROUND_IDS))):
            m = valid & mask
            rel = np.abs(depth[m] - gt[m]) / gt[m]
            counts[name] += [m.sum(), (rel < 0.05).sum(), (rel < 0.10).sum()]
    return tuple(float(counts[n][k] / counts[n][0]) for n in ("road", "ground") for k in (1, 2))


@pytest.fixture(scope="module")
def samples():
    return require_shared("data", "kitti_samples")


@pytest.fixture(scope="module")
def nominal_results(samples, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "nominal.json"
    embodied_eval.main(
        [
            "--kitti-root",
            str(samples),
            "--labels-root",
            str(samples / "labels_espnetv2"),
            "--plane",
            "nominal",
            "--out",
            str(out),
        ]
    )
    return json.loads(out.read_text())


def test_discovery_finds_every_sample_frame_with_lidar(samples):
    frames = discover_frames(samples)
    kinds = {f.frame_id: f.gt_kind for f in frames}
    assert len(frames) == 9
    assert sum(k == "velodyne_raw" for k in kinds.values()) == 4
    assert kinds["raw/2011_09_26/2011_09_26_drive_0000_sync/image_02/data/0000000000"] == (
        "velodyne_points"
    )
    assert sum(f.group == "object" for f in frames) == 4


def test_output_has_the_documented_shape(nominal_results):
    assert set(nominal_results["pooled"]) == {
        "surface",
        "road",
        "ground",
        "extended_ground",
        "scene",
    }
    frame = nominal_results["frames"][0]
    assert set(frame) >= {"id", "plane", "stages"}
    assert set(frame["plane"]) >= {"normal", "height"}
    for stage in frame["stages"].values():
        assert set(stage) == {"pixels", "within_5", "within_10", "abs_rel", "rmse"}
    pooled_pixels = sum(f["stages"]["road"]["pixels"] for f in nominal_results["frames"])
    assert nominal_results["pooled"]["road"]["pixels"] == pooled_pixels
    # Scene is dense: at least every pixel any other stage covers.
    assert (
        nominal_results["pooled"]["scene"]["pixels"]
        >= (nominal_results["pooled"]["extended_ground"]["pixels"])
    )


@pytest.mark.parametrize("group", ["object", DRIVE])
def test_nominal_plane_matches_independent_computation_and_reference(
    samples, nominal_results, group
):
    frames = [f for f in discover_frames(samples) if f.group == group]
    assert len(frames) == 4
    independent = independent_numbers(samples, [f.image_path for f in frames])
    stages = nominal_results["pooled_by_group"][group]
    ours = (
        stages["road"]["within_5"],
        stages["road"]["within_10"],
        stages["ground"]["within_5"],
        stages["ground"]["within_10"],
    )
    np.testing.assert_allclose(ours, independent, atol=0.01)
    np.testing.assert_allclose(ours, REFERENCE[group], atol=0.01)
    # The nominal plane is 1.65 m under camera 0, i.e. 1.65 + t_y under image_02.
    heights = [f["plane"]["height"] for f in nominal_results["frames"] if f["group"] == group]
    np.testing.assert_allclose(heights, 1.65, atol=0.01)


def test_lidar_plane_beats_the_papers_road_accuracy(samples, tmp_path):
    out = tmp_path / "lidar.json"
    embodied_eval.main(
        [
            "--kitti-root",
            str(samples),
            "--labels-root",
            str(samples / "labels_espnetv2"),
            "--plane",
            "lidar",
            "--out",
            str(out),
        ]
    )
    results = json.loads(out.read_text())
    eight = [f for f in results["frames"] if f["group"] in ("object", DRIVE)]
    assert len(eight) == 8 and all(f["plane"]["source"] == "lidar" for f in eight)
    road = [f["stages"]["road"] for f in eight]
    pixels = sum(s["pixels"] for s in road)
    within_5 = sum(s["within_5"] * s["pixels"] for s in road) / pixels
    within_10 = sum(s["within_10"] * s["pixels"] for s in road) / pixels
    # Measured 0.879 / 0.955 (the fixed 5 cm RANSAC band gave 0.854 / 0.940).
    assert within_5 >= 0.87 and within_10 >= 0.95
    for f in eight:  # fitted planes are plausible KITTI mountings (README: 1.55-1.71 m)
        assert 1.5 < f["plane"]["height"] < 1.8 and abs(f["plane"]["pitch_deg"]) < 3


def test_estimated_plane_records_its_estimate_and_falls_back_to_nominal(
    samples, tmp_path, nominal_results
):
    out = tmp_path / "estimated.json"
    embodied_eval.main(
        ["--kitti-root", str(samples), "--labels-root", str(samples / "labels_espnetv2"),
         "--plane", "estimated", "--out", str(out)]
    )  # fmt: skip
    results = json.loads(out.read_text())
    assert results["config"]["plane"] == "estimated"
    nominal = {f["id"]: f for f in nominal_results["frames"]}
    for frame in results["frames"]:
        plane = frame["plane"]
        assert {"pitch_deg", "roll_deg", "height_m", "fallback"} <= set(plane)
        assert plane["height_m"] == pytest.approx(plane["height"], abs=1e-3)
        if plane["fallback"]:  # not confident: exactly the nominal plane and its numbers
            assert plane["source"] == "nominal (estimate not confident)" and plane["reason"]
            assert plane["normal"] == nominal[frame["id"]]["plane"]["normal"]
            assert frame["stages"] == nominal[frame["id"]]["stages"]
        else:
            assert plane["source"] == "estimated"


def test_calib_plane_skips_frames_without_a_road_transform(samples, tmp_path):
    with pytest.raises(SystemExit, match="no frame could be evaluated"):
        embodied_eval.main(
            [
                "--kitti-root",
                str(samples / "object"),
                "--labels-root",
                str(samples / "labels_espnetv2" / "object"),
                "--plane",
                "calib",
                "--out",
                str(tmp_path / "calib.json"),
            ]
        )


def test_figures_are_written_per_frame(samples, tmp_path):
    figures = tmp_path / "figures"
    results = embodied_eval.main(
        [
            "--kitti-root",
            str(samples / "object" / "testing"),
            "--labels-root",
            str(samples / "labels_espnetv2" / "object" / "testing"),
            "--out",
            str(tmp_path / "one.json"),
            "--figures",
            str(figures),
        ]
    )
    assert [f["id"] for f in results["frames"]] == ["image_2/000007"]
    written = sorted(p.name for p in figures.glob("*.png"))
    assert written == ["image_2__000007_errors.png", "image_2__000007_stages.png"]
    for name in written:
        assert cv2.imread(str(figures / name)).shape[0] > 300


def test_library_evaluation_is_what_the_command_writes(samples, nominal_results):
    root = samples / "object" / "testing"
    frames = load_kitti_frames(root)
    labels = samples / "labels_espnetv2" / "object" / "testing"
    result = evaluate_kitti_frames(frames, kitti_segmenter(root, labels_root=labels))
    assert [f["id"] for f in result["frames"]] == ["image_2/000007"] and result["skipped"] == []
    (expected,) = [f for f in nominal_results["frames"] if f["id"].endswith("image_2/000007")]
    assert result["frames"][0]["stages"] == expected["stages"]
    assert result["pooled"] == result["pooled_by_group"]["object"] == expected["stages"]
    table = markdown_tables(result["pooled"], result["pooled_by_group"]).splitlines()
    road = expected["stages"]["road"]
    assert table[-2].startswith("| object | ") and table[-1].startswith("| all | ")
    assert f"{100 * road['within_5']:.2f}%" in table[-1]


def test_library_refuses_bad_arguments(samples, tmp_path):
    with pytest.raises(InputError, match="no KITTI frames"):
        load_kitti_frames(tmp_path)
    with pytest.raises(InputError, match="exactly one of labels_root and onnx_path"):
        kitti_segmenter(samples)
    frames = load_kitti_frames(samples / "object" / "testing")
    segmenter = kitti_segmenter(samples, labels_root=samples / "labels_espnetv2")
    with pytest.raises(InputError, match="plane must be one of .* got 'extrinsics'"):
        evaluate_kitti_frames(frames, segmenter, plane="extrinsics")
    with pytest.raises(InputError, match="max_depth must be > 0, got -1"):
        evaluate_kitti_frames(frames, segmenter, max_depth=-1.0)


def test_discovery_prefers_annotated_ground_truth(samples, tmp_path):
    date = tmp_path / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    (drive / "image_02/data").mkdir(parents=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        (date / name).write_text((samples / "raw/2011_09_26" / name).read_text())
    depth = np.zeros((4, 6), np.uint16)
    depth[2, 3] = 256 * 10
    for kind in ("groundtruth", "velodyne_raw"):
        (drive / "proj_depth" / kind / "image_02").mkdir(parents=True)
        cv2.imwrite(
            str(drive / "proj_depth" / kind / "image_02" / "0000000000.png"),
            depth * (1 if kind == "groundtruth" else 2),
        )
    cv2.imwrite(str(drive / "image_02/data/0000000000.png"), np.zeros((4, 6, 3), np.uint8))
    cv2.imwrite(str(drive / "image_02/data/0000000001.png"), np.zeros((4, 6, 3), np.uint8))
    frames = discover_frames(tmp_path)
    assert [f.gt_kind for f in frames] == ["groundtruth"]  # frame 1 has no ground truth
    assert frames[0].group == "2011_09_26_drive_0001_sync"
    gt = load_ground_truth(frames[0], (4, 6))
    assert gt[2, 3] == 10.0 and gt.sum() == 10.0


def test_dataset_options_resolve_per_dataset(tmp_path):
    common = ["--segmenter", "onnx:model.onnx", "--out", str(tmp_path / "r.json")]
    kitti = embodied_eval.parse_args(["--kitti-root", str(tmp_path), *common])
    assert (kitti.dataset, kitti.plane, kitti.max_depth) == ("kitti", "nominal", 80.0)
    ddad = embodied_eval.parse_args(["--dataset", "ddad", "--ddad-root", str(tmp_path), *common])
    assert (ddad.plane, ddad.max_depth, ddad.split) == ("extrinsics", 200.0, "val")
    assert tuple(ddad.cameras) == ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_09")
    files = embodied_eval.parse_args(
        ["--dataset", "ddad", "--ddad-root", str(tmp_path), "--segmenter", "files:labels",
         "--plane", "lidar", "--max-depth", "120", "--out", "r.json"]
    )  # fmt: skip
    assert (files.segmenter, files.plane, files.max_depth) == ("files:labels", "lidar", 120.0)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--dataset", "ddad", "--plane", "nominal"], "DDAD has no nominal mounting"),
        (["--dataset", "ddad", "--plane", "calib"], "--plane calib is not a ddad choice"),
        (["--plane", "extrinsics"], "--plane extrinsics is not a kitti choice"),
        (["--dataset", "ddad", "--camera-height", "1.5"], "--camera-height does not apply"),
        (["--cameras", "CAMERA_01"], "--cameras does not apply to --dataset kitti"),
        (["--masks", "m"], "--masks does not apply to --dataset kitti"),
    ],
)
def test_options_of_the_other_dataset_are_refused(tmp_path, capsys, argv, message):
    root = "--kitti-root" if "ddad" not in argv else "--ddad-root"
    with pytest.raises(SystemExit):
        embodied_eval.parse_args(
            [root, str(tmp_path), "--segmenter", "onnx:m.onnx", "--out", "r.json", *argv]
        )
    assert message in capsys.readouterr().err


def test_each_dataset_needs_its_root(capsys):
    for argv, message in (
        ([], "--dataset kitti needs --kitti-root DIR"),
        (["--dataset", "ddad", "--kitti-root", "k"], "--kitti-root does not apply"),
        (["--dataset", "ddad"], "--dataset ddad needs --ddad-root DIR"),
        (["--dataset", "kitti", "--ddad-root", "d"], "--ddad-root does not apply"),
    ):
        with pytest.raises(SystemExit):
            embodied_eval.parse_args([*argv, "--segmenter", "onnx:m.onnx", "--out", "r.json"])
        assert message in capsys.readouterr().err
