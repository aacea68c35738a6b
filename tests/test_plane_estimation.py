"""The ground plane from the road labels' edges: known synthetic geometry, and the fallback."""

import math

import numpy as np
import pytest

from ed_jax.embodied.plane_estimation import estimate_plane, road_edge_pixels
from ed_jax.geometry import plane_depth, plane_from_height_pitch_roll

HEIGHT, WIDTH = 120, 320
K = np.array([[200.0, 0, 159.5], [0, 200.0, 59.5], [0, 0, 1]])
NOMINAL = (np.array([0.0, 1.0, 0.0]), 1.65)
ROAD, SIDEWALK = 7, 8


def render_straight_road(pitch_deg, roll_deg=0.0, *, yaw_deg=0.0, half_width=3.0, centre=0.0):
    """Label map of a straight road strip |lateral − centre| < half_width (metres) on the
    plane of a camera 1.65 m up with the given pitch and roll; the road heads ``yaw_deg``
    to the right of straight ahead. Everything else is sidewalk."""
    normal, offset = (
        np.asarray(x, np.float64)
        for x in plane_from_height_pitch_roll(1.65, math.radians(pitch_deg), math.radians(roll_deg))
    )
    depth, valid = plane_depth(K.astype(np.float32), normal, float(offset), HEIGHT, WIDTH, 60.0)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH]
    points = (np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T) * np.asarray(depth)[
        ..., None
    ]  # [H, W, 3] metres
    yaw = math.radians(yaw_deg)
    heading = np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    forward = heading - (heading @ normal) * normal  # the road's direction, in the plane
    forward /= np.linalg.norm(forward)
    lateral = np.cross(normal, forward)
    road = np.asarray(valid) & (np.abs(points @ lateral - centre) < half_width)
    return np.where(road, ROAD, SIDEWALK).astype(np.uint8), normal


def pitch_roll_deg(normal):
    return math.degrees(math.asin(normal[2])), math.degrees(math.atan2(-normal[0], normal[1]))


@pytest.mark.parametrize(
    "pitch_deg, yaw_deg, centre", [(1.5, 0.0, 0.0), (-1.2, 0.0, 0.8), (0.8, 4.0, -0.5)]
)
def test_pitch_is_recovered_from_a_rendered_straight_road(pitch_deg, yaw_deg, centre):
    labels, true_normal = render_straight_road(pitch_deg, yaw_deg=yaw_deg, centre=centre)
    estimate = estimate_plane(labels, K, *NOMINAL)
    assert not estimate.fallback, estimate.reason
    pitch, roll = pitch_roll_deg(estimate.normal)
    assert pitch == pytest.approx(pitch_deg, abs=0.1)  # 0.1° ≈ 0.35 px at f = 200 px
    assert abs(roll) < 0.1  # level camera: the estimate keeps the nominal roll
    assert float(estimate.normal @ true_normal) > math.cos(math.radians(0.15))
    assert estimate.offset == 1.65  # one image has no scale: the nominal height
    description = estimate.description()
    assert set(description) >= {"pitch_deg", "roll_deg", "height_m", "fallback"}
    assert description["fallback"] is False and description["height_m"] == 1.65


def test_roll_is_not_observable_from_one_road_direction():
    """A rolled camera: the pitch is still recovered, the roll stays nominal (by design)."""
    labels, _ = render_straight_road(1.0, roll_deg=1.5)
    estimate = estimate_plane(labels, K, *NOMINAL)
    assert not estimate.fallback
    pitch, roll = pitch_roll_deg(estimate.normal)
    assert pitch == pytest.approx(1.0, abs=0.15)
    assert abs(roll) < 0.2


def test_edges_are_the_road_regions_sides_and_not_the_image_border():
    labels, _ = render_straight_road(0.0, half_width=30.0)  # wider than the view: no sides
    left, right = road_edge_pixels(labels == ROAD)
    assert np.all(left[:, 1] > 0) and np.all(right[:, 1] < WIDTH - 1)
    estimate = estimate_plane(labels, K, *NOMINAL)
    assert estimate.fallback and "edge rows" in estimate.reason
    np.testing.assert_allclose(estimate.normal, NOMINAL[0])


def test_ragged_road_regions_and_missing_roads_fall_back_to_the_nominal_plane():
    rng = np.random.default_rng(0)
    labels, _ = render_straight_road(0.5)
    ragged = labels.copy()
    # Cars parked along both sides: the region's sides are their outlines, not lines.
    for _ in range(40):
        v, u = rng.integers(60, HEIGHT), rng.integers(0, WIDTH)
        ragged[v : v + rng.integers(3, 15), u : u + rng.integers(10, 60)] = 26
    estimate = estimate_plane(ragged, K, *NOMINAL)
    assert estimate.fallback
    np.testing.assert_allclose(estimate.normal, NOMINAL[0])
    none = estimate_plane(np.full((HEIGHT, WIDTH), SIDEWALK, np.uint8), K, *NOMINAL)
    assert none.fallback and none.reason == "no road edges"
    assert none.description()["fallback"] is True


def test_bad_inputs_name_the_argument():
    labels, _ = render_straight_road(0.0)
    with pytest.raises(ValueError, match="nominal_offset"):
        estimate_plane(labels, K, NOMINAL[0], -1.0)
    with pytest.raises(ValueError, match="K must"):
        estimate_plane(labels, K[:2], *NOMINAL)
    with pytest.raises(ValueError, match="nominal_normal"):
        estimate_plane(labels, K, np.zeros(3), 1.65)


def render_marked_road_image(pitch_deg, *, yaw_deg=0.0):
    """RGB of ``render_straight_road``'s scene: grey road, light sidewalk, and three white
    lane markings 10 cm wide at lateral −1.5, 0 and +1.5 m (what the image path reads)."""
    labels, normal = render_straight_road(pitch_deg, yaw_deg=yaw_deg)
    lateral_labels = [
        render_straight_road(pitch_deg, yaw_deg=yaw_deg, half_width=0.05, centre=c)[0] == ROAD
        for c in (-1.5, 0.0, 1.5)
    ]
    image = np.where(labels == ROAD, 90, 170).astype(np.uint8)
    image[np.any(lateral_labels, axis=0)] = 250
    return labels, np.repeat(image[..., None], 3, axis=2), normal


@pytest.mark.parametrize("pitch_deg, yaw_deg", [(1.2, 0.0), (-0.9, 3.0)])
def test_pitch_is_recovered_from_the_images_line_segments(pitch_deg, yaw_deg):
    labels, image, true_normal = render_marked_road_image(pitch_deg, yaw_deg=yaw_deg)
    estimate = estimate_plane(labels, K, *NOMINAL, image=image)
    assert not estimate.fallback, estimate.reason
    pitch, roll = pitch_roll_deg(estimate.normal)
    assert pitch == pytest.approx(pitch_deg, abs=0.1)
    assert abs(roll) < 0.1 and estimate.offset == 1.65
    assert float(estimate.normal @ true_normal) > math.cos(math.radians(0.15))


def test_an_image_without_lines_on_the_road_falls_back():
    labels, _ = render_straight_road(0.5, half_width=30.0)  # road everywhere below the horizon
    flat = np.full((*labels.shape, 3), 90, np.uint8)
    estimate = estimate_plane(labels, K, *NOMINAL, image=flat)
    assert estimate.fallback and "segments" in estimate.reason
    np.testing.assert_allclose(estimate.normal, NOMINAL[0])


def test_an_image_of_another_size_is_refused():
    labels, _ = render_straight_road(0.0)
    with pytest.raises(ValueError, match="image must be uint8"):
        estimate_plane(labels, K, *NOMINAL, image=np.zeros((10, 10, 3), np.uint8))


def test_the_road_regions_edges_are_those_of_opencvs_largest_component():
    """The one-pass region (union-find over row runs) is OpenCV's largest 8-connected
    component, ties included, on random masks of every density."""
    import cv2

    rng = np.random.default_rng(0)
    for density in (0.3, 0.5, 0.6, 0.7):
        for _ in range(10):
            road = rng.random((40, 60)) < density
            _, components, stats, _ = cv2.connectedComponentsWithStats(road.astype(np.uint8), 8)
            region = components == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            rows = np.nonzero(region.sum(1) >= 4)[0]
            first = np.argmax(region[rows], 1)
            last = 59 - np.argmax(region[rows, ::-1], 1)
            left, right = road_edge_pixels(road)
            np.testing.assert_array_equal(left, np.stack([rows, first], -1)[first > 0])
            np.testing.assert_array_equal(right, np.stack([rows, last], -1)[last < 59])
