"""Depth colour maps and the embodied-depth figures."""

import cv2
import numpy as np
import pytest

from ed_jax.embodied import embodied_depth_stages
from ed_jax.viz import (
    DepthPanel,
    colorize_depth,
    colorize_relative_error,
    save_error_distribution,
    save_nine_panel,
    save_panels,
)
from ed_jax.viz.colormaps import colormap_table


def test_colorize_depth_maps_range_ends_and_invalid_pixels():
    depth = np.array([[0.0, 1e-3, 40.0, 80.0, 200.0]], np.float32)
    rgb = colorize_depth(depth, 80.0)
    table = colormap_table("turbo_r")
    assert rgb.shape == (1, 5, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 0])  # invalid
    np.testing.assert_array_equal(rgb[0, 1], table[0])  # near end
    np.testing.assert_array_equal(rgb[0, 3], table[-1])  # far end
    np.testing.assert_array_equal(rgb[0, 4], table[-1])  # clipped
    assert not np.array_equal(rgb[0, 2], rgb[0, 1])
    with pytest.raises(ValueError, match="vmin"):
        colorize_depth(depth, 0.0)
    with pytest.raises(ValueError, match="cmap"):
        colorize_depth(depth, 80.0, cmap="no-such-map")
    with pytest.raises(ValueError, match="depth"):
        colorize_depth(depth[0], 80.0)


def test_relative_error_colours_are_symmetric_and_nan_is_white():
    rgb = colorize_relative_error(np.array([-0.2, 0.0, 0.2, np.nan]))
    table = colormap_table("coolwarm")
    np.testing.assert_array_equal(rgb[0], table[0])
    np.testing.assert_array_equal(rgb[2], table[-1])
    np.testing.assert_array_equal(rgb[3], [255, 255, 255])


def test_save_panels_writes_a_png_with_every_panel(tmp_path):
    depth = np.tile(np.linspace(1, 80, 64, dtype=np.float32), (32, 1))
    rgb = np.zeros((32, 64, 3), np.uint8)
    rgb[:, :32] = [255, 0, 0]
    path = save_panels(
        tmp_path / "sub" / "panels.png",
        [rgb, DepthPanel(depth), depth > 40, depth],
        ["rgb", "depth", "mask", "auto range"],
        columns=2,
        dpi=50,
    )
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 50 and image.shape[1] > 200
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # colour bars and maps drawn
    with pytest.raises(ValueError, match="title"):
        save_panels(tmp_path / "x.png", [rgb], ["a", "b"])
    with pytest.raises(ValueError, match="panel"):
        save_panels(tmp_path / "x.png", [np.zeros((2, 2, 2, 2))], ["a"])


def test_paper_figures_from_a_built_scene(tmp_path):
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 20.0], [0, 0, 1]])
    labels = np.full((48, 64), 23, np.uint8)
    labels[21:] = 7
    labels[21:, :12] = 8
    labels[18:30, 20:40] = 26
    stages = embodied_depth_stages(K, [0.0, 1.0, 0.0], 1.5, labels)
    image = np.zeros((48, 64, 3), np.uint8)
    gt = np.where(np.random.default_rng(0).random((48, 64)) < 0.3, stages.ground * 1.03, 0)
    nine = save_nine_panel(tmp_path / "nine.png", image, labels, stages, title="built scene")
    errors = save_error_distribution(tmp_path / "errors.png", stages, gt)
    for path in (nine, errors):
        figure = cv2.imread(str(path))
        assert figure is not None and figure.shape[0] > 200 and figure.shape[1] > 600
        assert figure.std() > 10
