"""Synthetic road scenes: exact ground truth, determinism, split ranges, conventions."""

import math

import numpy as np
import pytest

from data_pipelines.synthetic.examples import (
    ArraySource,
    SyntheticSource,
    generate_arrays,
    generate_example,
)
from data_pipelines.synthetic.render import OWNER_GROUND, render_scene
from data_pipelines.synthetic.scene import (
    EGO_HALF_WIDTH,
    KITTI_CX,
    KITTI_CY,
    KITTI_FX,
    KITTI_FY,
    KITTI_IMAGE_SIZE,
    LABEL_BUS,
    LABEL_CAR,
    LABEL_ROAD,
    LABEL_SKY,
    LABEL_TRUCK,
    SceneConfig,
    sample_scene,
    split_seed,
)

SMALL = SceneConfig(image_size=(48, 160))
FLAT = SceneConfig(image_size=(48, 160), slope_probability=0.0)


def _scene(index, config=SMALL, split="train"):
    rng = np.random.default_rng(split_seed(split, 0, index))
    return sample_scene(rng, config), rng


def _rays(K, height, width):
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(np.asarray(K, np.float64)).T


def test_road_depth_equals_analytic_plane_depth():
    from ed_jax.geometry import plane_depth

    checked = 0
    for index in range(3):
        example = generate_example(index, config=FLAT)
        road = example["labels"] == LABEL_ROAD
        assert road.sum() > 200
        height, width = example["labels"].shape
        # Independent of the renderer: z = h / (n · K⁻¹[u, v, 1]).
        rays = _rays(example["K"], height, width)
        analytic = example["plane_offset"] / (rays @ example["plane_normal"].astype(np.float64))
        np.testing.assert_allclose(example["depth"][road], analytic[road], rtol=2e-5)
        geometry_depth, valid = plane_depth(
            example["K"],
            example["plane_normal"],
            example["plane_offset"],
            height,
            width,
            max_depth=1e4,
        )
        assert np.all(np.asarray(valid)[road])
        np.testing.assert_allclose(
            example["depth"][road], np.asarray(geometry_depth)[road], rtol=1e-4
        )
        checked += road.sum()
    assert checked > 1000


def _inside(primitive, points):
    """Points [N, 3] (road frame) inside the primitive's solid."""
    offset = points - primitive.centre
    half = primitive.half_size
    if primitive.shape == "box":
        c, s = math.cos(primitive.yaw), math.sin(primitive.yaw)
        local_x = offset[:, 0] * c - offset[:, 2] * s
        local_z = offset[:, 0] * s + offset[:, 2] * c
        return (
            (np.abs(local_x) <= half[0])
            & (np.abs(offset[:, 1]) <= half[1])
            & (np.abs(local_z) <= half[2])
        )
    radial = np.hypot(offset[:, 0], offset[:, 2])
    return (radial <= half[0]) & (np.abs(offset[:, 1]) <= half[1])


def test_pixel_depth_is_distance_to_the_object_it_shows_by_ray_marching():
    """Marches each ray in 1 cm steps with inside/outside tests only (no intersection code):
    the first point inside a solid must lie at the rendered depth, in the shown primitive
    (on a flat scene and on one whose ground turns into a ramp)."""
    step = 0.01
    sloped = SceneConfig(image_size=(48, 160), slope_probability=1.0)
    for index, config in ((0, FLAT), (1, sloped)):
        scene, rng = _scene(index, config)
        rendered = render_scene(scene, rng)
        height, width = scene.image_size
        rays = _rays(scene.K, height, width) @ scene.rotation  # road frame, camera z = 1
        pick = np.random.default_rng(index)
        object_pixels = np.argwhere(rendered.owner >= 0)
        chosen = object_pixels[pick.choice(len(object_pixels), 25, replace=False)]
        ground_pixels = np.argwhere(rendered.owner == OWNER_GROUND)
        chosen = np.concatenate([chosen, ground_pixels[pick.choice(len(ground_pixels), 10)]])
        ramp_pixels = np.argwhere(
            (rendered.owner == OWNER_GROUND) & (rendered.depth > scene.ground.slope_start + 1)
        )
        assert (len(ramp_pixels) > 20) == np.isfinite(scene.ground.slope_start)
        if len(ramp_pixels):
            chosen = np.concatenate([chosen, ramp_pixels[pick.choice(len(ramp_pixels), 10)]])
        for row, col in chosen:
            depth = float(rendered.depth[row, col])
            t = np.arange(step, depth + 0.5, step)
            points = scene.camera_position + t[:, None] * rays[row, col]
            # Under the ground: flat, then the ramp y = −grade·(z − start) beyond its start.
            ground = scene.ground
            beyond = np.maximum(points[:, 2] - ground.slope_start, 0.0)  # 0 when flat (inf)
            ground_y = -ground.slope_grade * beyond
            solid = points[:, 1] >= ground_y
            hit_by = np.full(len(t), -1)
            for k, primitive in enumerate(scene.primitives):
                inside = _inside(primitive, points) & ~solid
                hit_by[inside & (hit_by < 0)] = k
                solid |= inside
            first = int(np.argmax(solid))
            assert solid[first], (row, col)
            assert abs(t[first] - depth) <= step + 1e-6, (row, col, t[first], depth)
            expected_owner = OWNER_GROUND if hit_by[first] < 0 else hit_by[first]
            assert rendered.owner[row, col] == expected_owner


def test_sky_has_no_depth_and_every_other_pixel_has():
    example = generate_example(0, config=SMALL)
    sky = example["labels"] == LABEL_SKY
    assert sky.any() and not sky.all()
    assert np.all(example["depth"][sky] == 0)
    assert np.all(example["depth"][~sky] > 0)
    assert np.all(np.isfinite(example["depth"]))


def test_same_seed_gives_identical_bytes_and_other_seeds_differ():
    first = generate_example(5, split="val", seed=3, config=SMALL)
    again = generate_example(5, split="val", seed=3, config=SMALL)
    for key in ("image", "depth", "sparse_depth", "labels", "instances", "K", "plane_normal"):
        assert first[key].tobytes() == again[key].tobytes(), key
    for key in first["objects"]:
        assert first["objects"][key].tobytes() == again["objects"][key].tobytes()
    other_seed = generate_example(5, split="val", seed=4, config=SMALL)
    other_split = generate_example(5, split="test", seed=3, config=SMALL)
    assert first["image"].tobytes() != other_seed["image"].tobytes()
    assert first["image"].tobytes() != other_split["image"].tobytes()


def test_test_shifted_cameras_lie_outside_the_training_range():
    config = SceneConfig(image_size=(16, 48))
    train_heights, train_pitches = [], []
    for index in range(40):
        scene, _ = _scene(index, config, "train")
        train_heights.append(scene.camera_height)
        train_pitches.append(math.degrees(scene.camera_pitch))
        shifted, _ = _scene(index, dataclass_replace_shifted(config), "test_shifted")
        assert not 1.4 <= shifted.camera_height <= 1.9
        assert abs(math.degrees(shifted.camera_pitch)) > 2.0
    assert 1.4 <= min(train_heights) and max(train_heights) <= 1.9
    assert max(abs(p) for p in train_pitches) <= 2.0
    # The generated example carries the same camera.
    example = generate_example(0, split="test_shifted", config=config)
    assert not 1.4 <= float(example["camera_height"]) <= 1.9
    assert abs(math.degrees(float(example["camera_pitch"]))) > 2.0


def dataclass_replace_shifted(config):
    from data_pipelines.synthetic.scene import split_config

    return split_config("test_shifted", config)


def test_camera_follows_the_geometry_conventions():
    from ed_jax.geometry import make_intrinsics, plane_from_height_pitch_roll, resize_intrinsics

    example = generate_example(2, config=SMALL)
    normal, offset = plane_from_height_pitch_roll(
        example["camera_height"], example["camera_pitch"], example["camera_roll"]
    )
    np.testing.assert_allclose(example["plane_normal"], np.asarray(normal), atol=1e-6)
    np.testing.assert_allclose(example["plane_offset"], np.asarray(offset), rtol=1e-6)
    kitti = make_intrinsics(KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY)
    expected = resize_intrinsics(kitti, KITTI_IMAGE_SIZE, (48, 160))
    np.testing.assert_allclose(example["K"], np.asarray(expected), rtol=1e-5)
    assert example["plane_normal"][1] > 0.99  # the ground is below the camera


def test_sparse_depth_samples_the_dense_depth_along_scan_lines():
    example = generate_example(1, config=SceneConfig(image_size=(96, 320)))
    sparse, dense = example["sparse_depth"], example["depth"]
    has = sparse > 0
    np.testing.assert_array_equal(sparse[has], dense[has])
    # Sparse: a few percent of the pixels, spread over many rows and every part of the width.
    fraction = has.mean()
    assert 0.02 < fraction < 0.6
    assert len(np.unique(np.nonzero(has)[0])) > 30
    assert np.all(has.any(axis=0)[::40])


def test_labels_instances_and_objects_agree():
    example = generate_example(0, config=SMALL)
    instances, labels = example["instances"], example["labels"]
    things = instances > 0
    np.testing.assert_array_equal(instances[things] // 1000, labels[things])
    objects = example["objects"]
    assert len(objects["label"]) > 5
    assert np.all(objects["pixel_count"] > 0)
    # Ground classes are never object labels, so the objects own every other non-sky pixel.
    ground_pixels = np.isin(labels, (7, 8, 9, 22)).sum()
    assert int(objects["pixel_count"].sum()) == int((labels != LABEL_SKY).sum() - ground_pixels)
    # Every visible car instance is in the object list, in front of the camera.
    for instance in np.unique(instances[instances // 1000 == 26]):
        row = np.nonzero(objects["instance"] == instance)[0]
        assert len(row) == 1
        assert objects["position"][row[0], 2] > 0


def test_other_resolutions_scale_the_camera():
    example = generate_example(0, config=SceneConfig(image_size=(30, 100)))
    assert example["image"].shape == (30, 100, 3)
    np.testing.assert_allclose(example["K"][0, 0], KITTI_FX * 100 / 1242, rtol=1e-6)


def test_bad_arguments_raise_value_error():
    with pytest.raises(ValueError, match="split"):
        generate_example(0, split="training")
    with pytest.raises(ValueError, match="image_size"):
        SceneConfig(image_size=(4, 320))
    with pytest.raises(ValueError, match="camera_height_ranges"):
        SceneConfig(camera_height_ranges=((-1.0, 1.0),))
    with pytest.raises(ValueError, match="index"):
        generate_example(-1)
    with pytest.raises(ValueError, match="num_examples"):
        SyntheticSource(0)


def test_in_memory_arrays_match_the_examples():
    arrays = generate_arrays(3, split="test", config=SMALL, start=2)
    assert arrays["image"].shape == (3, 48, 160, 3)
    assert arrays["depth"].dtype == np.float32
    single = generate_example(3, split="test", config=SMALL)
    np.testing.assert_array_equal(arrays["image"][1], single["image"])
    np.testing.assert_array_equal(arrays["plane_normal"][1], single["plane_normal"])
    source = ArraySource(arrays)
    assert len(source) == 3
    np.testing.assert_array_equal(source[1]["depth"], single["depth"])
    lazy = SyntheticSource(4, split="test", config=SMALL)
    np.testing.assert_array_equal(lazy[3]["labels"], single["labels"])
    with pytest.raises(IndexError):
        lazy[4]


def test_no_primitive_stands_on_the_camera():
    config = SceneConfig(image_size=(16, 48))
    for index in range(150):
        scene, _ = _scene(index, config)
        for primitive in scene.primitives:
            offset = -primitive.centre[[0, 2]]
            if primitive.shape == "cylinder":
                assert np.hypot(*offset) >= primitive.half_size[0] + 0.99
            else:
                c, s = math.cos(primitive.yaw), math.sin(primitive.yaw)
                local = (offset[0] * c - offset[1] * s, offset[0] * s + offset[1] * c)
                assert (
                    abs(local[0]) >= primitive.half_size[0] + 0.99
                    or abs(local[1]) >= primitive.half_size[2] + 0.99
                )


def test_vehicles_in_the_camera_lane_stand_ahead_of_it():
    # Parked cars once stood beside the camera inside its own lane (a car at ~1 m covering
    # half the image); every vehicle overlapping the camera's corridor must be >= 7 m ahead.
    config = SceneConfig(image_size=(16, 48))
    in_corridor = 0
    for index in range(300):
        scene, _ = _scene(index, config)
        cos, sin = math.cos(scene.ground.road_yaw), math.sin(scene.ground.road_yaw)
        for primitive in scene.primitives:
            if primitive.label not in (LABEL_CAR, LABEL_TRUCK, LABEL_BUS):
                continue
            x, z = primitive.centre[0], primitive.centre[2]
            lateral, along = x * cos - z * sin, x * sin + z * cos
            if abs(lateral) - primitive.half_size[0] < EGO_HALF_WIDTH:
                in_corridor += 1
                assert along - primitive.half_size[2] > 6.8, (index, lateral, along)
    assert in_corridor > 20  # the check saw cars in the camera's lane
