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
from data_pipelines.synthetic.ray_casting import (
    BAND_CARRIAGEWAY,
    BAND_KERB,
    BAND_SIDEWALK,
    BAND_TERRAIN,
    intersect_ground,
)
from data_pipelines.synthetic.render import OWNER_GROUND, render_scene, surface_vector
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
    LABEL_SIDEWALK,
    LABEL_SKY,
    LABEL_TERRAIN,
    LABEL_TRUCK,
    GroundLayout,
    SceneConfig,
    sample_scene,
    split_seed,
)

SMALL = SceneConfig(image_size=(48, 160))
FLAT = SceneConfig(
    image_size=(48, 160),
    kerb_probability=0.0,
    camber_probability=0.0,
    grade_change_probability=0.0,
    terrain_rise_probability=0.0,
)
# Every relief at once, strong enough to be seen.
RELIEF = SceneConfig(
    image_size=(48, 160),
    kerb_probability=1.0,
    camber_probability=1.0,
    grade_change_probability=1.0,
    terrain_rise_probability=1.0,
    curve_start_range=(10.0, 15.0),
    curve_length_range=(20.0, 30.0),
)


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
    (on a flat scene and on ones with kerbs, camber, a vertical curve and rising terrain;
    the ground's solid is y >= −elevation(s, a), `GroundLayout.elevation`)."""
    step = 0.01
    for index, config in ((0, FLAT), (1, RELIEF), (2, RELIEF)):
        scene, rng = _scene(index, config)
        rendered = render_scene(scene, rng)
        height, width = scene.image_size
        rays = _rays(scene.K, height, width) @ scene.rotation  # road frame, camera z = 1
        pick = np.random.default_rng(index)
        object_pixels = np.argwhere(rendered.owner >= 0)
        chosen = object_pixels[pick.choice(len(object_pixels), 25, replace=False)]
        ground_pixels = np.argwhere(rendered.owner == OWNER_GROUND)
        chosen = np.concatenate([chosen, ground_pixels[pick.choice(len(ground_pixels), 10)]])
        far_pixels = np.argwhere(
            (rendered.owner == OWNER_GROUND) & (rendered.depth > scene.ground.curve_start + 1)
        )
        assert (len(far_pixels) > 20) == (config is RELIEF)
        kerb_pixels = np.argwhere(rendered.band == BAND_KERB)
        assert (len(kerb_pixels) > 0) == (config is RELIEF)
        for extra in (far_pixels, kerb_pixels):
            if len(extra):
                chosen = np.concatenate([chosen, extra[pick.choice(len(extra), 10)]])
        for row, col in chosen:
            depth = float(rendered.depth[row, col])
            t = np.arange(step, depth + 0.5, step)
            points = scene.camera_position + t[:, None] * rays[row, col]
            ground = scene.ground
            cos, sin = math.cos(ground.road_yaw), math.sin(ground.road_yaw)
            lateral = points[:, 0] * cos - points[:, 2] * sin
            along = points[:, 0] * sin + points[:, 2] * cos
            solid = points[:, 1] >= -ground.elevation(lateral, along)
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


# ---------------------------------------------------------------- ground that is nearly a plane


def _layout(**shape):
    """A straight road (yaw 0: s = x, a = z) from −5.25 to 1.75 m, sidewalks 2 m wide."""
    values = dict(
        road_yaw=0.0,
        road_left=-5.25,
        road_right=1.75,
        lane_width=3.5,
        parking_side=0,
        parking_width=2.4,
        sidewalk_width=2.0,
        camber=0.0,
        kerb_height=0.0,
        curve_start=math.inf,
        curve_length=30.0,
        curve_grade=0.0,
        terrain_grade=0.0,
        terrain_rise=0.0,
        road_color=np.zeros(3),
        sidewalk_color=np.zeros(3),
        terrain_color=np.zeros(3),
    )
    values.update(shape)
    return GroundLayout(**values)


CAMERA = np.array([0.0, -1.6, 0.0])


def _hit(ground, origin, direction):
    t, band = intersect_ground(np.array([origin]), np.array([direction]), surface_vector(ground))
    return float(t[0]), int(band[0])


def test_a_ray_onto_the_sidewalk_meets_the_plane_one_kerb_higher():
    ground = _layout(kerb_height=0.13)
    # Camera ray (camera z = 1 along the road) to a point 0.8 m into the right sidewalk, 12 m
    # ahead on the plane y = −0.13: its t is that point's depth, exactly.
    target = np.array([1.75 + 0.8, -0.13, 12.0])
    t, band = _hit(ground, CAMERA, (target - CAMERA) / 12.0)
    assert band == BAND_SIDEWALK
    assert t == pytest.approx(12.0, rel=1e-12)
    # The same direction over flush ground would reach y = 0 farther away: (1.6 / 1.47) x.
    t_flush, _ = _hit(_layout(), CAMERA, (target - CAMERA) / 12.0)
    assert t_flush == pytest.approx(12.0 * 1.6 / (1.6 - 0.13), rel=1e-12)
    # A ray 5 cm above the road heading right meets the kerb's vertical face at s = 1.75.
    t, band = _hit(ground, (0.0, -0.05, 0.0), (1.0, 0.0, 0.2))
    assert band == BAND_KERB and t == pytest.approx(1.75, rel=1e-12)
    # ... and one 20 cm above the road clears it and lands on the sidewalk's top.
    t, band = _hit(ground, (0.0, -0.20, 0.0), (1.0, 0.02, 0.2))
    assert band == BAND_SIDEWALK and t == pytest.approx((0.20 - 0.13) / 0.02, rel=1e-12)


def test_camber_lowers_the_road_edges_as_a_crown_at_the_centre_line():
    camber = 0.025
    ground = _layout(camber=camber)
    # Independently: a parabolic crown at the centre line s_c whose cross slope at the edges
    # (half width w from it) is `camber`, E(s) = −camber (s − s_c)² / (2w), seen from the
    # tangent plane under the camera (s = 0): e(s) = E(s) − E(0) − E'(0) s.
    s_c, w = (-5.25 + 1.75) / 2, (1.75 + 5.25) / 2

    def crown(s):
        return -camber * (s - s_c) ** 2 / (2 * w)

    def expected(s):
        return crown(s) - crown(0.0) - (-camber * (0.0 - s_c) / w) * s

    for s in (-5.25, -3.0, 0.0, 1.0, 1.75):
        t, band = _hit(ground, (s, -1.6, 20.0), (0.0, 1.0, 0.0))
        assert band == BAND_CARRIAGEWAY
        # Hit at y = −e(s): t = 1.6 − e(s).
        assert t == pytest.approx(1.6 - expected(s), abs=1e-12)
    assert expected(-5.25) == pytest.approx(-camber * 5.25**2 / 7.0)  # ~ −9.8 cm at the left
    # Seen from the camera, the flat-ground model is wrong only away from it.
    assert abs(float(ground.elevation(1.0, 5.0))) < 0.004
    assert float(ground.elevation(-5.25, 5.0)) < -0.09


def test_a_vertical_curve_gives_the_road_height_of_the_parabola_then_the_grade():
    start, length, grade = 15.0, 40.0, -0.05  # a crest: the road falls away beyond it
    ground = _layout(curve_start=start, curve_length=length, curve_grade=grade)
    for a, expected in (
        (10.0, 0.0),
        (15.0, 0.0),
        (35.0, grade * 20.0**2 / (2 * length)),  # −0.25 m half-way through the curve
        (55.0, grade * length / 2),  # −1 m at its end
        (80.0, grade * length / 2 + grade * 25.0),  # then the full grade: −2.25 m
    ):
        t, _ = _hit(ground, (0.0, -3.0, a), (0.0, 1.0, 0.0))
        assert t == pytest.approx(3.0 - expected, abs=1e-12), a
    # A camera ray along the road meets the crest's far side exactly where the parabola is.
    direction = np.array([0.0, 0.08, 1.0])
    t, _ = _hit(ground, CAMERA, direction)
    assert math.isfinite(t) and t > 1.6 / 0.08  # farther than on the tangent plane
    point = CAMERA + t * direction
    assert point[1] == pytest.approx(-float(ground.along_elevation(point[2])), abs=1e-9)
    assert point[1] > 0.01  # below the tangent plane
    # The grade at the end: slope of the hits 1 m apart is the grade.
    heights = [3.0 - _hit(ground, (0.0, -3.0, a), (0.0, 1.0, 0.0))[0] for a in (90.0, 91.0)]
    assert heights[1] - heights[0] == pytest.approx(grade, abs=1e-9)


def test_terrain_rises_away_from_the_sidewalk_then_levels_off():
    ground = _layout(kerb_height=0.12, terrain_grade=0.2, terrain_rise=1.0)
    outer = 1.75 + 2.0
    rises = []
    for s in (outer + 1.0, outer + 3.0, outer + 5.0, outer + 10.0, -5.25 - 2.0 - 3.0):
        t, band = _hit(ground, (s, -5.0, 20.0), (0.0, 1.0, 0.0))
        assert band == BAND_TERRAIN
        rises.append(5.0 - t - 0.12)
    np.testing.assert_allclose(rises, [0.2, 0.6, 1.0, 1.0, 0.6], atol=1e-12)


def test_ground_pixels_lie_on_the_surface_and_labels_name_their_part():
    """Every ground pixel's depth puts its point on the surface e(s, a) computed in NumPy
    (`GroundLayout.elevation`, not the intersection kernel), kerb-face pixels on the kerb's
    vertical line between road and sidewalk level; labels follow the part."""
    kinds = set()
    for index in range(4):
        scene, rng = _scene(index, RELIEF)
        rendered = render_scene(scene, rng)
        height, width = scene.image_size
        rays = _rays(scene.K, height, width) @ scene.rotation
        ground = scene.ground
        cos, sin = math.cos(ground.road_yaw), math.sin(ground.road_yaw)
        on_ground = rendered.owner == OWNER_GROUND
        # float64 points from the float32 depth: ~1e-7 relative.
        points = scene.camera_position + rendered.depth[..., None].astype(np.float64) * rays
        lateral = points[..., 0] * cos - points[..., 2] * sin
        along = points[..., 0] * sin + points[..., 2] * cos
        gap = points[..., 1] + ground.elevation(lateral, along)
        tolerance = 2e-7 * rendered.depth + 1e-6
        kerb = rendered.band == BAND_KERB
        top = on_ground & ~kerb
        assert np.all(np.abs(gap[top]) <= tolerance[top])
        kerbs = np.array([ground.side_edges(side)[0] for side in (-1, 1)])
        nearest_kerb = kerbs[np.argmin(np.abs(lateral[kerb][:, None] - kerbs), 1)]
        assert np.all(np.abs(lateral[kerb] - nearest_kerb) <= tolerance[kerb])
        road_level = -ground.camber_coefficient * nearest_kerb**2 + ground.along_elevation(
            along[kerb]
        )
        up = -points[..., 1][kerb]
        assert np.all((up >= road_level - 1e-5) & (up <= road_level + ground.kerb_height + 1e-5))
        labels = rendered.labels
        assert np.all(labels[kerb] == LABEL_SIDEWALK)
        assert np.all(labels[rendered.band == BAND_SIDEWALK] == LABEL_SIDEWALK)
        assert np.all(labels[rendered.band == BAND_TERRAIN] == LABEL_TERRAIN)
        assert np.all(np.isin(labels[rendered.band == BAND_CARRIAGEWAY], (LABEL_ROAD, 9)))
        kinds |= set(np.unique(rendered.band[on_ground]).tolist())
    assert kinds == {BAND_CARRIAGEWAY, BAND_KERB, BAND_SIDEWALK, BAND_TERRAIN}


def test_a_lidar_fit_near_the_car_gives_the_true_plane_and_the_far_road_departs():
    from ed_jax.geometry import plane_depth

    far_off = []
    for index in range(6):
        example = generate_example(index, split="test", config=SceneConfig(image_size=(96, 320)))
        height, width = example["labels"].shape
        rays = _rays(example["K"], height, width)
        sparse = example["sparse_depth"]
        near_road = (example["labels"] == LABEL_ROAD) & (sparse > 0) & (sparse < 12.0)
        points = sparse[near_road][:, None] * rays[near_road]  # camera frame
        points = points[np.abs(points[:, 0]) < 2.0]
        assert len(points) > 30
        # Least-squares plane n·X = d through the near LiDAR road returns.
        centroid = points.mean(0)
        normal = np.linalg.svd(points - centroid)[2][-1]
        normal *= np.sign(normal[1])
        true_normal = example["plane_normal"].astype(np.float64)
        angle = math.degrees(math.acos(min(float(normal @ true_normal), 1.0)))
        assert angle < 0.5, (index, angle)
        assert abs(float(normal @ centroid) - float(example["plane_offset"])) < 0.03
        # The true plane's depth on the far road (> 30 m) is off by percents.
        plane, _ = plane_depth(
            example["K"], example["plane_normal"], example["plane_offset"], height, width,
            max_depth=1e4,
        )  # fmt: skip
        far_road = (example["labels"] == LABEL_ROAD) & (example["depth"] > 30.0)
        if far_road.sum() > 20:
            relative = np.abs(np.asarray(plane)[far_road] / example["depth"][far_road] - 1.0)
            far_off.append(float(np.median(relative)))
    assert len(far_off) >= 3 and max(far_off) > 0.05, far_off


def test_ground_shape_settings_are_checked():
    with pytest.raises(ValueError, match="kerb_probability"):
        SceneConfig(kerb_probability=1.5)
    with pytest.raises(ValueError, match="camber_range"):
        SceneConfig(camber_range=(0.03, 0.01))
    with pytest.raises(ValueError, match="curve_length_range"):
        SceneConfig(curve_length_range=(0.0, 10.0))


def test_scalar_and_array_elevations_agree_and_sunk_boxes_leave_no_gap():
    for index in range(3):
        scene, _ = _scene(index, RELIEF)
        ground = scene.ground
        pick = np.random.default_rng(index)
        s, a = pick.uniform(-40, 40, 200), pick.uniform(-10, 120, 200)
        scalar = [ground.elevation_at(float(si), float(ai)) for si, ai in zip(s, a, strict=True)]
        np.testing.assert_allclose(scalar, ground.elevation(s, a), atol=1e-12)
        cos, sin = math.cos(ground.road_yaw), math.sin(ground.road_yaw)
        for primitive in scene.primitives:
            if primitive.label not in (11, 12, 13) or primitive.shape != "box":
                continue  # buildings, walls, fences: sunk into the ground
            bottom_y = primitive.centre[1] + primitive.half_size[1]
            c, s_ = math.cos(primitive.yaw), math.sin(primitive.yaw)
            for u in (-1, 0, 1):
                for w in (-1, 0, 1):
                    local = (u * primitive.half_size[0], w * primitive.half_size[2])
                    x = primitive.centre[0] + local[0] * c + local[1] * s_
                    z = primitive.centre[2] - local[0] * s_ + local[1] * c
                    ground_y = -ground.elevation_at(x * cos - z * sin, x * sin + z * cos)
                    assert bottom_y >= ground_y + 0.99
