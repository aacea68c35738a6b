"""Hole filling: Telea (the paper's) and the fast push-pull pyramid."""

import numpy as np
import pytest

from ed_jax.embodied import fill_holes, fill_pyramid, fill_telea


def ramp_with_holes(height=40, width=64):
    rows, cols = np.mgrid[0:height, 0:width]
    depth = (5.0 + 0.2 * cols + 0.5 * rows).astype(np.float32)
    holes = np.zeros((height, width), bool)
    holes[10:18, 20:34] = True
    holes[30:, 50:] = True  # reaching the image corner
    holes[::7, 3] = True  # isolated pixels
    return depth, holes


@pytest.mark.parametrize("fill", [fill_pyramid, fill_telea])
def test_known_pixels_stay_and_holes_follow_the_surrounding_depth(fill):
    depth, holes = ramp_with_holes()
    given = np.where(holes, np.float32(0), depth)
    out = fill(given, holes)
    assert out.dtype == np.float32 and out.shape == depth.shape
    np.testing.assert_array_equal(out[~holes], depth[~holes])
    relative = np.abs(out[holes] - depth[holes]) / depth[holes]
    assert relative.mean() < 0.08 and relative.max() < 0.25


@pytest.mark.parametrize("fill", [fill_pyramid, fill_telea])
def test_constant_depth_fills_exactly(fill):
    depth = np.full((33, 47), 12.5, np.float32)  # odd sizes exercise the pyramid edges
    holes = np.zeros(depth.shape, bool)
    holes[5:25, 10:40] = True
    # Telea: cv2 leaves ±1.5 units of checkerboard; in millimetres that is 1.2e-4 relative.
    np.testing.assert_allclose(fill(np.where(holes, 0, depth), holes), 12.5, rtol=2e-4)


def test_pyramid_stays_within_the_range_of_the_known_depths():
    rng = np.random.default_rng(0)
    depth = rng.uniform(3.0, 40.0, (50, 70)).astype(np.float32)
    holes = rng.random((50, 70)) < 0.6
    out = fill_pyramid(depth, holes)
    known = depth[~holes]
    assert known.min() - 1e-4 <= out.min() and out.max() <= known.max() + 1e-4


def test_values_inside_holes_are_ignored_even_if_nan():
    depth, holes = ramp_with_holes()
    dirty = depth.copy()
    dirty[holes] = np.nan
    clean = fill_pyramid(np.where(holes, np.float32(0), depth), holes)
    np.testing.assert_array_equal(fill_pyramid(dirty, holes), clean)
    np.testing.assert_array_equal(fill_holes(dirty, holes, method="fast"), clean)


def test_batched_fill_and_edge_cases():
    depth, holes = ramp_with_holes()
    batch = fill_holes(np.stack([depth, depth * 2]), np.stack([holes, holes]), method="fast")
    np.testing.assert_allclose(batch[1], 2 * fill_pyramid(depth, holes), rtol=1e-5)
    nothing_known = np.ones(depth.shape, bool)
    for method in ("fast", "telea"):
        assert np.all(fill_holes(depth, nothing_known, method=method) == 0)
        np.testing.assert_array_equal(fill_holes(depth, ~nothing_known, method=method), depth)


def test_bad_arguments_raise():
    depth, holes = ramp_with_holes()
    with pytest.raises(ValueError, match="method"):
        fill_holes(depth, holes, method="nearest")
    with pytest.raises(ValueError, match="holes"):
        fill_holes(depth, holes[:-1])
    with pytest.raises(ValueError, match="finite"):
        bad = depth.copy()
        bad[0, 0] = np.inf
        fill_pyramid(bad, holes)
    with pytest.raises(ValueError, match="radius"):
        fill_telea(depth, holes, radius=0)
