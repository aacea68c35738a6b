"""grain input pipeline: exact resume, determinism, crops, flip geometry, fixed shapes."""

import json

import numpy as np
import pytest

from data_pipelines import augment
from data_pipelines.input_pipeline import make_input_pipeline
from data_pipelines.synthetic.examples import ArraySource, SyntheticSource, generate_arrays
from data_pipelines.synthetic.scene import SceneConfig

# A flat road (no camber, no vertical curve): the flip test compares road depth with the
# camera plane's depth.
CONFIG = SceneConfig(image_size=(32, 96), camber_probability=0.0, grade_change_probability=0.0)


@pytest.fixture(scope="module")
def arrays():
    return generate_arrays(6, config=CONFIG, embodied=True)


def _equal(a, b):
    return sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)


def test_restored_iterator_yields_exactly_the_batches_of_the_original(arrays):
    def build():
        return make_input_pipeline(
            ArraySource(arrays),
            batch_size=4,
            seed=7,
            train=True,
            crop="random",
            crop_size=(24, 64),
        )

    original = build()
    for _ in range(3):  # into the second epoch (6 examples, batches of 4)
        next(original)
    state = json.loads(json.dumps(original.get_state()))
    expected = [next(original) for _ in range(4)]
    restored = build()
    restored.set_state(state)
    got = [next(restored) for _ in range(4)]
    for a, b in zip(expected, got, strict=True):
        assert _equal(a, b)
    # And a fresh pipeline with another seed gives other batches.
    other = make_input_pipeline(
        ArraySource(arrays), batch_size=4, seed=8, train=True, crop="random", crop_size=(24, 64)
    )
    assert not _equal(next(other), next(build()))


def test_epochs_are_reshuffled_and_cover_every_example(arrays):
    pipeline = make_input_pipeline(
        ArraySource(arrays), batch_size=3, seed=0, train=True, flip=False, color=False
    )
    epochs = [np.concatenate([next(pipeline)["plane_offset"] for _ in range(2)]) for _ in range(3)]
    for epoch in epochs:
        np.testing.assert_array_equal(np.sort(epoch), np.sort(arrays["plane_offset"]))
    assert any(not np.array_equal(epochs[0], e) for e in epochs[1:])


def test_eval_pipeline_keeps_order_and_pads_the_last_batch(arrays):
    batches = list(make_input_pipeline(ArraySource(arrays), batch_size=4, seed=0, train=False))
    assert [b["image"].shape for b in batches] == [(4, 32, 96, 3)] * 2
    np.testing.assert_array_equal(batches[1]["valid"], [True, True, False, False])
    np.testing.assert_array_equal(batches[0]["depth"], arrays["depth"][:4])
    np.testing.assert_allclose(batches[0]["image"], arrays["image"][:4] / 255.0, atol=1e-6)
    assert batches[0]["image"].dtype == np.float32


def test_flip_mirrors_pixels_principal_point_and_plane(arrays):
    from ed_jax.geometry import plane_depth

    example = ArraySource(arrays)[0]
    flipped = augment.horizontal_flip(example)
    height, width = example["depth"].shape
    np.testing.assert_array_equal(flipped["embodied_depth"], example["embodied_depth"][:, ::-1])
    np.testing.assert_array_equal(flipped["labels"], example["labels"][:, ::-1])
    assert flipped["K"][0, 2] == pytest.approx(width - 1 - example["K"][0, 2])
    # The flipped camera's ground-plane depth is the mirror image of the original's.
    original, _ = plane_depth(
        example["K"], example["plane_normal"], example["plane_offset"], height, width
    )
    mirrored, _ = plane_depth(
        flipped["K"], flipped["plane_normal"], flipped["plane_offset"], height, width
    )
    np.testing.assert_allclose(np.asarray(mirrored), np.asarray(original)[:, ::-1], rtol=1e-4)
    road = example["labels"] == 7
    assert road.sum() > 50
    np.testing.assert_allclose(
        np.asarray(mirrored)[:, ::-1][road], example["depth"][road], rtol=1e-3
    )


def test_crops_shift_the_principal_point_like_geometry():
    from ed_jax.geometry import crop_intrinsics, kb_crop_offsets

    example = {
        "image": np.zeros((375, 1242, 3), np.uint8),
        "depth": np.arange(375 * 1242, dtype=np.float32).reshape(375, 1242),
        "K": np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]], np.float32),
    }
    cropped = augment.kb_crop(example)
    top, left = kb_crop_offsets(375, 1242)
    assert cropped["depth"].shape == (352, 1216)
    assert cropped["depth"][0, 0] == example["depth"][top, left]
    np.testing.assert_allclose(cropped["K"], np.asarray(crop_intrinsics(example["K"], top, left)))
    with pytest.raises(ValueError, match="KB crop"):
        augment.kb_crop({"image": np.zeros((300, 1000, 3), np.uint8)})


def test_random_crops_and_flips_vary_but_keep_shapes(arrays):
    pipeline = make_input_pipeline(
        ArraySource(arrays), batch_size=6, seed=3, train=True, crop="random", crop_size=(16, 48)
    )
    batch = next(pipeline)
    assert batch["image"].shape == (6, 16, 48, 3)
    assert batch["K"].shape == (6, 3, 3) and batch["plane_offset"].shape == (6,)
    # Crops at different places → different principal points; flips negate the normal's x.
    assert len(np.unique(batch["K"][:, 0, 2])) > 1
    assert np.all((batch["image"] >= 0) & (batch["image"] <= 1))


def test_on_the_fly_embodied_depth_equals_the_cached_one(arrays):
    cached = make_input_pipeline(ArraySource(arrays), batch_size=2, seed=0, train=False)
    without = {k: v for k, v in arrays.items() if k != "embodied_depth"}
    fly = make_input_pipeline(
        ArraySource(without), batch_size=2, seed=0, train=False, derived="on_the_fly"
    )
    a, b = next(cached), next(fly)
    np.testing.assert_allclose(a["embodied_depth"], b["embodied_depth"], rtol=1e-6)
    assert "caption" in b and b["caption"][0].startswith("A ")


def test_synthetic_source_streams_through_the_pipeline():
    source = SyntheticSource(4, config=SceneConfig(image_size=(16, 48)))
    batch = next(make_input_pipeline(source, batch_size=2, seed=0, train=True, derived="none"))
    assert batch["image"].shape == (2, 16, 48, 3) and "embodied_depth" not in batch


def test_bad_arguments_raise_value_error(arrays):
    source = ArraySource(arrays)
    with pytest.raises(ValueError, match="batch_size"):
        make_input_pipeline(source, batch_size=0, seed=0, train=True)
    with pytest.raises(ValueError, match="crop"):
        make_input_pipeline(source, batch_size=2, seed=0, train=True, crop="middle")
    with pytest.raises(ValueError, match="crop_size"):
        make_input_pipeline(source, batch_size=2, seed=0, train=True, crop="random")
    with pytest.raises(ValueError, match="derived"):
        make_input_pipeline(source, batch_size=2, seed=0, train=True, derived="yes")
    with pytest.raises(ValueError, match="shard_index"):
        make_input_pipeline(source, batch_size=2, seed=0, train=True, shard_count=2, shard_index=2)


def test_postprocess_adds_fixed_shape_fields(arrays):
    def tokens(example):
        # Stand-in for a tokenizer: the road fraction of the (flipped, cropped) labels.
        return {"road_fraction": np.float32((example["labels"] == 7).mean())}

    batch = next(
        make_input_pipeline(
            ArraySource(arrays), batch_size=3, seed=0, train=False, postprocess=tokens
        )
    )
    expected = [(arrays["labels"][i] == 7).mean() for i in range(3)]
    np.testing.assert_allclose(batch["road_fraction"], expected, rtol=1e-6)


def test_shards_split_the_data_without_overlap(arrays):
    seen = []
    for shard in range(2):
        pipeline = make_input_pipeline(
            ArraySource(arrays),
            batch_size=3,
            seed=0,
            train=False,
            shard_index=shard,
            shard_count=2,
        )
        seen.append(np.concatenate([b["plane_offset"][b["valid"]] for b in pipeline]))
    assert len(seen[0]) == len(seen[1]) == 3
    np.testing.assert_array_equal(np.sort(np.concatenate(seen)), np.sort(arrays["plane_offset"]))
