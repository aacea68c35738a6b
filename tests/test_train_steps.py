"""Alternating steps: right groups updated, frozen optax states untouched, global-step LR,
global-norm clip, one compile per step, and 4-device data parallel == 1 device."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ed_jax.train import schedules, sharding, steps, train_state
from ed_jax.train.losses import LossConfig
from ed_jax.train.step_choice import StepChooser
from tests.helpers import D, F, StandInModel, host_copy, host_leaves, random_batch, same_leaves


def _setup(mesh=None, max_grad_norm=1.0):
    model = StandInModel(rngs=nnx.Rngs(0))
    opt_cfg = train_state.OptimizerConfig(learning_rate=1e-2, end_learning_rate=1e-3)
    optimizer = train_state.make_optimizer(opt_cfg)
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(1))
    lr = functools.partial(schedules.polynomial_lr, init_lr=1e-2, end_lr=1e-3, total_steps=10)
    fns = steps.make_train_steps(
        graphdef,
        optimizer,
        loss_config=LossConfig(),
        learning_rate=lr,
        max_grad_norm=max_grad_norm,
        mesh=mesh,
    )
    return graphdef, state, fns


def test_groups_cover_the_container_submodules():
    _, state, _ = _setup()
    counts = train_state.parameter_counts(state)
    assert counts == {
        "text": 2 * (F * D + D),
        "image": (48 * 4 + 4) + (16 * 4 + 4) + (8 * 8 + 8) + (16 * 4 + 4),
        "decoder": 80,
    }


@pytest.mark.parametrize("kind", ["text", "image"])
def test_step_updates_only_its_groups_and_leaves_frozen_adam_state(kind):
    _, state, fns = _setup()
    before = host_copy(state)
    new_state, metrics = fns(kind, state, random_batch())
    updated = train_state.STEP_GROUPS[kind]
    frozen = [g for g in train_state.GROUPS if g not in updated]
    for g in updated:
        assert not same_leaves(new_state.params[g], before.params[g]), g
        # Adam's count moved for updated groups only.
        assert int(new_state.opt_states[g][0].count) == 1
    for g in frozen:
        assert same_leaves(new_state.params[g], before.params[g]), g
        assert same_leaves(new_state.opt_states[g], before.opt_states[g]), g
        assert int(new_state.opt_states[g][0].count) == 0
    assert int(new_state.step) == 1
    assert np.isfinite(float(metrics["loss"]))
    assert float(metrics["loss"]) == pytest.approx(
        float(metrics["silog"]) + 1e-3 * float(metrics["kl"]), rel=1e-6
    )


def test_learning_rate_follows_the_global_step_and_steps_compile_once():
    _, state, fns = _setup()
    lrs = []
    for i, kind in enumerate(["text", "image", "image", "text", "image"]):
        state, metrics = fns(kind, state, random_batch(i))
        lrs.append(float(metrics["learning_rate"]))
    expected = [
        float(schedules.polynomial_lr(s, init_lr=1e-2, end_lr=1e-3, total_steps=10))
        for s in range(5)
    ]
    np.testing.assert_allclose(lrs, expected, rtol=1e-6)
    # The text group was updated twice although the global step is 5.
    assert int(state.opt_states["text"][0].count) == 2
    assert int(state.opt_states["image"][0].count) == 3
    assert fns.text._cache_size() == 1 and fns.image._cache_size() == 1


def test_global_norm_clip_scales_all_groups_together():
    grads = {"a": jnp.array([3.0, 0.0]), "b": jnp.array([0.0, 4.0])}
    clipped, norm = steps._clip_by_global_norm(grads, 1.0)
    assert float(norm) == pytest.approx(5.0)
    np.testing.assert_allclose(clipped["a"], [0.6, 0.0], rtol=1e-5)
    np.testing.assert_allclose(clipped["b"], [0.0, 0.8], rtol=1e-5)
    same, _ = steps._clip_by_global_norm(grads, 10.0)
    np.testing.assert_allclose(same["b"], grads["b"])


def test_polynomial_schedule_values():
    lr = functools.partial(schedules.polynomial_lr, init_lr=3e-5, end_lr=1e-5, total_steps=100)
    assert float(lr(0)) == pytest.approx(3e-5)
    assert float(lr(50)) == pytest.approx(2e-5 * 0.5**0.9 + 1e-5, rel=1e-6)
    assert float(lr(100)) == pytest.approx(1e-5) and float(lr(1000)) == pytest.approx(1e-5)
    with pytest.raises(ValueError, match="total_steps"):
        schedules.polynomial_lr(0, init_lr=1.0, end_lr=0.0, total_steps=0)


def test_four_device_data_parallel_equals_one_device():
    # The stand-in checks the sharding mechanics in seconds; test_train_depth_model.py makes
    # the same comparison with the real tiny DepthModel built by the experiment's Run.
    assert jax.device_count() >= 4, "conftest requests 4 fake CPU devices"
    kinds = ["text", "image", "image", "text"]
    _, state1, fns1 = _setup()
    for i, kind in enumerate(kinds):
        state1, _ = fns1(kind, state1, random_batch(i))

    mesh = sharding.make_data_mesh(4)
    _, state4, fns4 = _setup(mesh=mesh)
    state4 = sharding.replicate(state4, mesh)
    for i, kind in enumerate(kinds):
        batch = sharding.shard_batch(random_batch(i), mesh)
        assert len(batch["image"].sharding.device_set) == 4
        state4, _ = fns4(kind, state4, batch)
    for a, b in zip(host_leaves(state1.params), host_leaves(state4.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    leaf = jax.tree_util.tree_leaves(state4.params)[0]
    assert leaf.sharding.is_fully_replicated


def test_shard_batch_rejects_indivisible_batch():
    mesh = sharding.make_data_mesh(4)
    with pytest.raises(ValueError, match="divisible"):
        sharding.shard_batch(random_batch(batch_size=3), mesh)


def test_step_chooser_is_seeded_and_its_state_round_trips_through_json():
    chooser = StepChooser(seed=3, p_text=0.3)
    first = [chooser.choose() for _ in range(5)]
    saved = json.loads(json.dumps(chooser.get_state()))
    rest = [chooser.choose() for _ in range(200)]
    other = StepChooser(seed=99, p_text=0.9)
    other.set_state(saved)
    assert [other.choose() for _ in range(200)] == rest
    assert StepChooser(seed=3, p_text=0.3).choose() == first[0]
    assert 0.2 < rest.count("text") / 200 < 0.4
    assert all(StepChooser(seed=1, p_text=0.0).choose() == "image" for _ in range(20))
    with pytest.raises(ValueError, match="p_text"):
        StepChooser(seed=0, p_text=1.5)
