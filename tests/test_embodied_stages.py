"""The five embodied depth stages on scenes built here, with analytic answers."""

import math

import numpy as np
import pytest

from ed_jax.embodied import LabelGroups, embodied_depth_stages, fill_pyramid
from ed_jax.embodied.ground_extension import extend_ground, segments_from

ROAD, SIDEWALK, BUILDING, POLE, SIGN, SKY, CAR, UNLABELED = 7, 8, 11, 17, 20, 23, 26, 0
H, W = 48, 64
K = np.array([[40.0, 0.0, 31.5], [0.0, 40.0, 20.0], [0.0, 0.0, 1.0]])


def analytic_plane_depth(K, normal, offset, height, width):
    """z = h / (n·K⁻¹[u, v, 1]) for every pixel, float64; 0 where the ray misses the ground."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    cosine = rays @ np.asarray(normal, np.float64)
    with np.errstate(divide="ignore"):
        z = np.where(cosine > 1e-6, offset / cosine, 0.0)
    return np.where(z <= 80.0, z, 0.0)


def tilted_plane(height=1.5, pitch_deg=2.0, roll_deg=1.0):
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    normal = np.array([-math.sin(r) * math.cos(p), math.cos(r) * math.cos(p), math.sin(p)])
    return normal, height


def planar_labels(depth):
    labels = np.full((H, W), SKY, np.uint8)
    labels[depth > 0] = ROAD
    labels[depth > 0] = np.where(np.arange(W) < 10, SIDEWALK, ROAD)[None].repeat(H, 0)[depth > 0]
    return labels


def test_planar_scene_road_and_ground_equal_the_analytic_depth():
    normal, offset = tilted_plane()
    expected = analytic_plane_depth(K, normal, offset, H, W)
    labels = planar_labels(expected)
    stages = embodied_depth_stages(K, normal, offset, labels)
    on_plane = expected > 0
    assert on_plane.sum() > 0.3 * H * W
    for stage, mask in (
        ("surface", on_plane),
        ("road", on_plane & (labels == ROAD)),
        ("ground", on_plane),
    ):
        got = stages.stage(stage)
        np.testing.assert_allclose(got[mask], expected[mask], rtol=1e-4)
        assert np.all(got[~mask] == 0), stage
        np.testing.assert_array_equal(stages.masks[stage], mask)
    assert np.all(stages.road[labels == SIDEWALK] == 0)


def scene_with_objects():
    """Level camera 1.5 m up; a car on the road, a wall behind it, a pole with a sign."""
    normal, offset = np.array([0.0, 1.0, 0.0]), 1.5
    plane = analytic_plane_depth(K, normal, offset, H, W)
    labels = np.where(plane > 0, ROAD, SKY).astype(np.uint8)
    labels[12:30, 0:40] = BUILDING  # wall, bottom row 29 touches the road at row 30
    labels[22:36, 10:25] = CAR  # car in front of the wall, touching the road at row 36
    labels[10:40, 50:52] = POLE  # pole touching the road at row 40
    labels[5:10, 46:56] = SIGN  # sign on top of the pole, touching no ground
    return normal, offset, plane, labels


def test_box_on_the_plane_gets_its_contact_depth():
    normal, offset, plane, labels = scene_with_objects()
    stages = embodied_depth_stages(K, normal, offset, labels)
    ext = stages.extended_ground
    # Car columns: the road depth of row 36, the car's contact row (level camera: one depth).
    np.testing.assert_allclose(ext[22:36, 10:25], plane[36, 10], rtol=1e-5)
    # Wall columns clear of the car: their own contact at row 30.
    np.testing.assert_allclose(ext[12:30, 0:10], plane[30, 0], rtol=1e-5)
    np.testing.assert_allclose(ext[12:30, 25:40], plane[30, 0], rtol=1e-5)
    # Wall above the car: interpolated from the wall's own contacts, not the car's depth.
    np.testing.assert_allclose(ext[12:22, 10:25], plane[30, 0], rtol=1e-5)
    # Pole and the sign it carries: the pole's contact at row 40.
    np.testing.assert_allclose(ext[10:40, 50:52], plane[40, 50], rtol=1e-5)
    np.testing.assert_allclose(ext[5:10, 46:56], plane[40, 50], rtol=1e-5)
    # Ground unchanged; sky left empty.
    road = labels == ROAD
    np.testing.assert_allclose(ext[road], plane[road], rtol=1e-5)
    assert np.all(ext[labels == SKY] == 0)


def test_contact_depth_follows_a_sloping_contact_line():
    normal, offset = tilted_plane(pitch_deg=3.0, roll_deg=4.0)
    plane = analytic_plane_depth(K, normal, offset, H, W)
    labels = np.where(plane > 0, ROAD, SKY).astype(np.uint8)
    labels[25:34, 20:44] = CAR
    ext = embodied_depth_stages(K, normal, offset, labels).extended_ground
    # Rolled camera: the contact depth differs per column; each column keeps its own.
    np.testing.assert_allclose(
        ext[25:34, 20:44], np.broadcast_to(plane[34, 20:44], (9, 24)), rtol=1e-5
    )
    assert np.ptp(plane[34, 20:44]) > 0.1


def test_instances_keep_stacked_objects_of_one_class_apart():
    normal, offset = np.array([0.0, 1.0, 0.0]), 1.5
    plane = analytic_plane_depth(K, normal, offset, H, W)
    labels = np.where(plane > 0, ROAD, SKY).astype(np.uint8)
    labels[20:30, 10:50] = CAR  # far car, wide; touches the road at row 30 outside [20, 40)
    labels[26:38, 20:40] = CAR  # near car, hides the far car's wheels
    instances = np.zeros((H, W), np.int32)
    instances[20:30, 10:50] = 26001
    instances[26:38, 20:40] = 26002
    with_instances = embodied_depth_stages(K, normal, offset, labels, instances=instances)
    without = embodied_depth_stages(K, normal, offset, labels)
    np.testing.assert_allclose(with_instances.extended_ground[20:26, 20:40], plane[30, 0])
    # As one class the far car's top inherits the near car's contact (one column run).
    np.testing.assert_allclose(without.extended_ground[20:26, 20:40], plane[38, 0])
    np.testing.assert_allclose(with_instances.extended_ground[26:38, 20:40], plane[38, 0])


@pytest.mark.parametrize("fill", ["fast", "telea"])
def test_scene_has_no_holes_and_sky_has_the_configured_value(fill):
    normal, offset, plane, labels = scene_with_objects()
    labels[40:44, 0:6] = UNLABELED  # a hole on the road: filled from around it
    stages = embodied_depth_stages(K, normal, offset, labels, fill=fill, sky_depth=123.0)
    scene = stages.scene
    assert scene.dtype == np.float32 and np.all(np.isfinite(scene)) and np.all(scene > 0)
    assert np.all(scene[labels == SKY] == np.float32(123.0))
    assert stages.masks["scene"].all()
    known = stages.extended_ground > 0
    np.testing.assert_array_equal(scene[known], stages.extended_ground[known])
    hole = scene[40:44, 0:6]
    # Level camera: rows 40-43 lie between the road depths of rows 39 and 44.
    slack = 0.02
    assert plane[44, 0] * (1 - slack) <= hole.min() and hole.max() <= plane[39, 0] * (1 + slack)
    assert np.all(scene[labels != SKY] <= 80.0)


def test_fast_scene_is_the_pyramid_fill_of_the_extended_ground_capped_with_sky():
    """The pipeline fuses the fill's last level with the scene stage; the result must be
    bit for bit the public fill_pyramid of the extended ground, capped, with sky set."""
    normal, offset, _, labels = scene_with_objects()
    labels[40:44, 0:6] = UNLABELED
    labels[0:3, 30:34] = BUILDING  # above the horizon: no contact, filled from afar
    for max_depth in (80.0, 12.0):  # at 12 m the far road has no plane depth and is filled
        stages = embodied_depth_stages(
            K, normal, offset, labels, max_depth=max_depth, sky_depth=99.0
        )
        extended = stages.extended_ground
        filled = fill_pyramid(extended, extended <= 0)
        expected = np.where(labels == SKY, np.float32(99.0), np.minimum(filled, max_depth))
        expected = np.where(expected > 0, expected, np.float32(99.0))
        np.testing.assert_array_equal(stages.scene, expected)


def test_default_sky_is_the_max_depth_and_no_stage_has_nan():
    normal, offset, _, labels = scene_with_objects()
    stages = embodied_depth_stages(K, normal, offset, labels, max_depth=50.0)
    assert np.all(stages.scene[labels == SKY] == 50.0)
    for name in ("surface", "road", "ground", "extended_ground", "scene"):
        assert np.all(np.isfinite(stages.stage(name))), name
        assert stages.stage(name).max() <= 50.0


def test_all_sky_frame_gets_the_far_value_everywhere():
    labels = np.full((H, W), SKY, np.uint8)
    labels[:5] = UNLABELED
    stages = embodied_depth_stages(K, [0.0, 1.0, 0.0], 1.5, labels, sky_depth=70.0)
    assert np.all(stages.scene == 70.0) and np.all(stages.extended_ground == 0)


def test_batch_equals_frame_by_frame():
    normal_a, offset_a, _, labels_a = scene_with_objects()
    normal_b, offset_b = tilted_plane()
    labels_b = planar_labels(analytic_plane_depth(K, normal_b, offset_b, H, W))
    batch = embodied_depth_stages(
        np.stack([K, K]),
        np.stack([normal_a, normal_b]),
        np.array([offset_a, offset_b]),
        np.stack([labels_a, labels_b]),
    )
    for i, (n, h, lab) in enumerate(
        ((normal_a, offset_a, labels_a), (normal_b, offset_b, labels_b))
    ):
        single = embodied_depth_stages(K, n, h, lab)
        for name in ("surface", "road", "ground", "extended_ground", "scene"):
            np.testing.assert_allclose(batch.stage(name)[i], single.stage(name), rtol=1e-5)
        np.testing.assert_array_equal(batch.masks["road"][i], single.masks["road"])
    assert batch.scene.shape == (2, H, W)


def test_configurable_groups_change_what_counts_as_ground():
    normal, offset = tilted_plane()
    plane = analytic_plane_depth(K, normal, offset, H, W)
    labels = planar_labels(plane)
    road_only = LabelGroups(flat_ground=frozenset({ROAD}))
    stages = embodied_depth_stages(K, normal, offset, labels, groups=road_only)
    assert np.all(stages.ground[labels == SIDEWALK] == 0)
    np.testing.assert_array_equal(stages.ground, stages.road)
    assert stages.label_masks["sky"].sum() == (labels == SKY).sum()


def test_extend_ground_on_its_own():
    ground = np.zeros((6, 4), np.float32)
    ground[5] = [10, 11, 12, 13]
    vertical = np.zeros((6, 4), bool)
    vertical[1:5, 1:3] = True
    segments = segments_from(np.where(vertical, CAR, ROAD).astype(np.uint8), None)
    out = extend_ground(ground, vertical, segments)
    np.testing.assert_array_equal(out[1:5, 1:3], np.array([[11, 12]] * 4, np.float32))
    np.testing.assert_array_equal(out[5], ground[5])
    assert out[0].sum() == 0 and out[1:5, 0].sum() == 0


def test_objects_cut_by_the_bottom_border_stand_on_the_bottom_rows_plane_depth():
    # A pole in columns 1-2 reaches the bottom row: its contact is hidden below the image.
    ground = np.zeros((6, 4), np.float32)
    ground[5] = [10, 0, 0, 13]
    surface = np.tile(np.array([[10, 11, 12, 13]], np.float32), (6, 1))
    vertical = np.zeros((6, 4), bool)
    vertical[2:6, 1:3] = True
    segments = segments_from(np.where(vertical, CAR, ROAD).astype(np.uint8), None)
    out = extend_ground(ground, vertical, segments, surface=surface)
    np.testing.assert_array_equal(out[2:6, 1:3], np.array([[11, 12]] * 4, np.float32))
    # Without the plane depth there is no contact: rule 0 is skipped, the pole stays empty.
    assert extend_ground(ground, vertical, segments)[2:6, 1:3].sum() == 0
    # The full pipeline applies rule 0 too: the pole takes the plane depth of the bottom row.
    normal, offset = np.array([0.0, 1.0, 0.0]), 1.5
    plane = analytic_plane_depth(K, normal, offset, H, W)
    labels = planar_labels(plane)
    labels[H // 2 :, 10:13] = CAR
    stages = embodied_depth_stages(K, normal, offset, labels)
    np.testing.assert_allclose(
        stages.extended_ground[H // 2 :, 10:13],
        np.broadcast_to(plane[H - 1, 10:13], (H - H // 2, 3)),
        rtol=1e-5,
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"labels": np.zeros((H, W), np.float32)}, "labels"),
        ({"labels": np.zeros((W,), np.uint8)}, "labels"),
        ({"plane_offset": -1.0}, "offset|height"),
        ({"K": np.eye(3) * [0, 1, 1]}, "fx"),
        ({"fill": "magic"}, "fill"),
        ({"sky_depth": float("inf")}, "sky_depth"),
        ({"max_depth": 0.0}, "max_depth"),
        ({"instances": np.zeros((3, 3), np.int32)}, "instances"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, match):
    args = {
        "K": K,
        "plane_normal": [0.0, 1.0, 0.0],
        "plane_offset": 1.5,
        "labels": np.full((H, W), ROAD, np.uint8),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        embodied_depth_stages(**args)


def test_strided_labels_and_jax_inputs_give_the_same_stages():
    import jax.numpy as jnp

    normal, offset, _, labels = scene_with_objects()
    wide = np.repeat(labels, 2, axis=1)
    reference = embodied_depth_stages(K, normal, offset, labels)
    strided = embodied_depth_stages(jnp.asarray(K), jnp.asarray(normal), offset, wide[:, ::2])
    np.testing.assert_array_equal(strided.scene, reference.scene)
