"""The synthetic embodied prior sees what a real camera sees: prior camera and label noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from data_pipelines.synthetic.derived_fields import compute_embodied_depth, prior_inputs
from data_pipelines.synthetic.examples import (
    DENSE_KEYS,
    SyntheticSource,
    generate_arrays,
    generate_example,
)
from data_pipelines.synthetic.label_noise import (
    ESPNETV2_LABEL_NOISE,
    LabelNoiseModel,
    apply_label_noise,
    confuse_regions,
    label_error_statistics,
    miss_regions,
    per_class_iou,
)
from data_pipelines.synthetic.prior_camera import (
    KITTI_CAMERA_RANGES,
    NOISY_ERROR_STD,
    PRIOR_CAMERAS,
    prior_plane,
)
from data_pipelines.synthetic.scene import SceneConfig, split_config
from data_pipelines.synthetic.source import synthetic_cache_path
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.errors import InputError
from ed_jax.experiment.config import DataConfig
from ed_jax.geometry import plane_from_height_pitch_roll, plane_to_height_pitch_roll
from ed_jax.model_inputs import embodied_depth_and_text, scene_text

CONFIG = SceneConfig(image_size=(32, 96))


@pytest.fixture(scope="module")
def nominal_arrays():
    return generate_arrays(4, split="test", config=CONFIG, embodied=True)


def test_nominal_prior_plane_is_fixed_while_the_true_camera_varies(nominal_arrays):
    np.testing.assert_array_equal(
        nominal_arrays["prior_plane_normal"], np.tile([0.0, 1.0, 0.0], (4, 1)).astype(np.float32)
    )
    np.testing.assert_array_equal(nominal_arrays["prior_plane_offset"], np.float32(1.65))
    assert np.ptp(nominal_arrays["plane_offset"]) > 0.01
    assert np.ptp(nominal_arrays["plane_normal"][:, 2]) > 1e-3
    # The truth stays in `labels`; the prior read other (noisy) labels.
    assert not np.array_equal(nominal_arrays["prior_labels"], nominal_arrays["labels"])


def test_true_camera_without_label_noise_reproduces_the_oracle_prior_exactly():
    example = generate_example(
        1,
        split="test",
        config=CONFIG,
        embodied=True,
        text=True,
        prior_camera="true",
        label_noise="none",
    )
    oracle = embodied_depth_and_text(
        example["K"],
        example["plane_normal"],
        example["plane_offset"],
        example["labels"],
        instances=example["instances"],
    )
    np.testing.assert_array_equal(example["embodied_depth"], oracle["embodied_depth"])
    assert example["caption"] == oracle["caption"]
    assert example["depth_text"] == oracle["depth_text"]


def test_render_does_not_depend_on_the_prior_settings():
    a = generate_example(2, split="val", config=CONFIG, prior_camera="noisy")
    b = generate_example(2, split="val", config=CONFIG, prior_camera="true", label_noise="none")
    for key in ("image", "depth", "labels", "instances", "plane_normal", "plane_offset"):
        np.testing.assert_array_equal(a[key], b[key])


def test_noisy_prior_errors_have_the_calibrated_spread():
    true_normal, true_offset = plane_from_height_pitch_roll(
        1.7, math.radians(0.5), math.radians(-0.3)
    )
    rng = np.random.default_rng(0)
    draws = 1000
    errors = []
    for _ in range(draws):
        normal, offset = prior_plane("noisy", true_normal, true_offset, rng)
        height, pitch, roll = (float(v) for v in plane_to_height_pitch_roll(normal, offset))
        errors.append((height - 1.7, math.degrees(pitch) - 0.5, math.degrees(roll) + 0.3))
    errors = np.array(errors)
    for column, key in enumerate(("height", "pitch_deg", "roll_deg")):
        std = NOISY_ERROR_STD[key]
        # 1000 normal draws: the sample std is within ~2.2 % (1 sigma) of the truth and the
        # mean within std / 32 of 0; the bounds are ~5 sigma.
        assert abs(errors[:, column].std() / std - 1) < 0.12, key
        assert abs(errors[:, column].mean()) < 5 * std / math.sqrt(draws), key


def test_estimated_prior_is_the_plane_estimated_from_the_image_and_the_prior_labels():
    # At the model's resolution: the estimator needs line segments a few pixels long.
    config = SceneConfig(image_size=(96, 320))
    arrays = generate_arrays(8, split="val", config=config, embodied=True, prior_camera="estimated")
    nominal = generate_arrays(8, split="val", config=config, embodied=True)
    for key in ("image", "depth", "labels", "prior_labels", "plane_normal"):
        np.testing.assert_array_equal(arrays[key], nominal[key])
    corrected, errors = 0, []
    for i in range(8):
        estimate = estimate_plane(
            arrays["prior_labels"][i],
            arrays["K"][i],
            nominal["prior_plane_normal"][i],
            float(nominal["prior_plane_offset"][i]),
            image=arrays["image"][i],
        )
        np.testing.assert_allclose(arrays["prior_plane_normal"][i], estimate.normal, atol=1e-7)
        # The image fixes no scale: the height stays nominal.
        assert arrays["prior_plane_offset"][i] == np.float32(1.65)
        # The embodied depth was computed with that plane (and the prior labels).
        example = {key: arrays[key][i] for key in DENSE_KEYS}
        np.testing.assert_array_equal(arrays["embodied_depth"][i], compute_embodied_depth(example))
        if not estimate.fallback:
            corrected += 1
            true_pitch = float(plane_to_height_pitch_roll(arrays["plane_normal"][i], 1.0)[1])
            pitch = float(plane_to_height_pitch_roll(arrays["prior_plane_normal"][i], 1.0)[1])
            errors.append((abs(pitch - true_pitch), abs(true_pitch)))
    # Most examples are corrected, and the corrected pitch is closer to the truth than the
    # level camera's (on these 8 examples: all 8 corrected, median errors 0.18° against 0.88°).
    assert corrected >= 5
    errors = np.degrees(np.array(errors))
    assert np.median(errors[:, 0]) < 0.5 * np.median(errors[:, 1])


def test_estimated_prior_needs_the_image():
    normal, offset = plane_from_height_pitch_roll(1.7)
    with pytest.raises(InputError, match="estimated.*image"):
        prior_plane("estimated", normal, offset, labels=np.zeros((4, 4), np.uint8), K=np.eye(3))


def test_noisy_prior_is_deterministic_per_example():
    a = generate_example(0, split="train", config=CONFIG, prior_camera="noisy")
    b = generate_example(0, split="train", config=CONFIG, prior_camera="noisy")
    c = generate_example(1, split="train", config=CONFIG, prior_camera="noisy")
    np.testing.assert_array_equal(a["prior_plane_normal"], b["prior_plane_normal"])
    assert a["prior_plane_offset"] == b["prior_plane_offset"]
    assert a["prior_plane_offset"] != a["plane_offset"]
    assert abs(c["prior_plane_offset"] - c["plane_offset"]) != abs(
        a["prior_plane_offset"] - a["plane_offset"]
    )


def test_label_noise_is_deterministic_and_leaves_most_pixels_unchanged(nominal_arrays):
    labels = nominal_arrays["labels"]
    noisy = [apply_label_noise(t, np.random.default_rng(7)) for t in labels]
    again = [apply_label_noise(t, np.random.default_rng(7)) for t in labels]
    other = [apply_label_noise(t, np.random.default_rng(8)) for t in labels]
    for a, b in zip(noisy, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert any(not np.array_equal(a, b) for a, b in zip(noisy, other, strict=True))
    unchanged = np.mean([np.mean(t == n) for t, n in zip(labels, noisy, strict=True)])
    assert 0.75 < unchanged < 0.995
    road = per_class_iou(list(zip(labels, noisy, strict=True)), [7])[7]
    assert 0.6 < road < 0.995
    # The stored prior labels are this model with the example's own stream.
    assert not np.array_equal(nominal_arrays["prior_labels"][0], labels[0])


def test_region_confusion_relabels_whole_components():
    labels = np.full((20, 40), 7, np.uint8)
    labels[:, :5] = 8  # two sidewalk regions
    labels[:, -5:] = 8
    always = confuse_regions(labels, [(8, 7, 1.0)], np.random.default_rng(0))
    np.testing.assert_array_equal(always, np.full_like(labels, 7))
    never = confuse_regions(labels, [(8, 7, 0.0)], np.random.default_rng(0))
    np.testing.assert_array_equal(never, labels)
    halves = [confuse_regions(labels, [(8, 7, 0.5)], np.random.default_rng(s)) for s in range(40)]
    # Each region flips as a whole, never a part of one.
    for out in halves:
        assert len(np.unique(out[:, :5])) == 1 and len(np.unique(out[:, -5:])) == 1
    flipped = np.mean([out[0, 0] == 7 for out in halves])
    assert 0.25 < flipped < 0.75


def test_band_error_grows_as_a_boundary_displacement_of_sigma():
    # KITTI-like width, so that the fitted sigma is ~2 px (not lost to nearest-pixel rounding).
    labels = np.zeros((64, 1024), np.uint8)
    labels[32:] = 7
    labels[:32] = 23
    model = LabelNoiseModel(boundary_sigma=ESPNETV2_LABEL_NOISE.boundary_sigma)
    measured = [
        label_error_statistics(
            [(labels, apply_label_noise(labels, np.random.default_rng(seed), model))]
        ).band_error_per_edge
        for seed in range(16)
    ]
    # A straight boundary moved by a normal displacement of std s gives E|d| = s·sqrt(2/π)
    # wrong pixels per edge (per width); measured 1.06 of it (one draw scatters by 14 %, the
    # mean of 16 by ~4 %).
    ratio = np.mean(measured) / (model.boundary_sigma * math.sqrt(2 / math.pi))
    assert 0.8 < ratio < 1.3


def test_objects_come_from_connected_components_not_renderer_instances():
    example = generate_example(3, split="test", config=CONFIG, embodied=True, text=True)
    assert "prior_instances" not in example
    assert prior_inputs(example)["instances"] is None
    expected = scene_text(example["embodied_depth"], example["prior_labels"], None)
    assert example["depth_text"] == expected["depth_text"]
    assert example["caption"] == expected["caption"]
    # The renderer's instance ids play no part in the prior.
    scrambled = dict(
        example, instances=np.arange(example["labels"].size).reshape(example["labels"].shape)
    )
    np.testing.assert_array_equal(compute_embodied_depth(scrambled), example["embodied_depth"])


def test_settings_are_validated_and_reach_the_cache_key():
    with pytest.raises(InputError, match="prior_camera"):
        DataConfig(prior_camera="level")
    with pytest.raises(InputError, match="label_noise"):
        DataConfig(label_noise="gaussian")
    with pytest.raises(InputError, match="prior_camera"):
        SyntheticSource(2, prior_camera="exact")
    with pytest.raises(InputError, match="label_noise"):
        generate_example(0, config=CONFIG, label_noise="cityscapes")
    assert DataConfig().prior_camera == "nominal" and DataConfig().label_noise == "espnetv2"
    paths = {
        synthetic_cache_path("test", 8, image_size=(32, 96), prior_camera=c, label_noise=n)
        for c in PRIOR_CAMERAS
        for n in ("espnetv2", "none")
    }
    assert len(paths) == 2 * len(PRIOR_CAMERAS) == 8


def test_shifted_split_keeps_cameras_outside_the_training_ranges():
    train, shifted = split_config("train"), split_config("test_shifted")
    ((low, high),) = train.camera_height_ranges
    assert all(h_high <= low or h_low >= high for h_low, h_high in shifted.camera_height_ranges)
    ((p_low, p_high),) = train.camera_pitch_ranges_deg
    assert all(b <= p_low or a >= p_high for a, b in shifted.camera_pitch_ranges_deg)


def test_missed_regions_take_the_labels_around_them():
    labels = np.full((20, 30), 7, np.uint8)
    labels[:3] = 23
    labels[5:10, 5:8] = 17  # a pole on the road
    labels[5:10, 20:22] = 17  # another
    out = miss_regions(labels, [(17, 1.0)], np.random.default_rng(0))
    np.testing.assert_array_equal(out, np.where(labels == 17, 7, labels))
    np.testing.assert_array_equal(
        miss_regions(labels, [(17, 0.0)], np.random.default_rng(0)), labels
    )


def test_training_camera_ranges_are_the_calibrated_ones():
    config = split_config("train")
    assert config.camera_height_ranges == (KITTI_CAMERA_RANGES["height"],)
    assert config.camera_pitch_ranges_deg == (KITTI_CAMERA_RANGES["pitch_deg"],)
    assert config.camera_roll_ranges_deg == (KITTI_CAMERA_RANGES["roll_deg"],)
