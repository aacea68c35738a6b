"""The alternating steps on the real ``DepthModel`` (tiny preset): groups and frozen halves."""

import functools

import jax
import numpy as np
import pytest

from ed_jax.models import model_config, parameter_group
from ed_jax.train import schedules, steps, train_state
from ed_jax.train.losses import LossConfig
from ed_jax.train.model_init import init_model


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b), strict=True))


def test_real_model_alternating_steps_update_exactly_their_groups():
    config = model_config("tiny")
    model = init_model(config, seed=0)
    optimizer = train_state.make_optimizer(train_state.OptimizerConfig())
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(0))
    # The model's own group function agrees with the split.
    for group in train_state.GROUPS:
        paths = [p for p, _ in jax.tree_util.tree_leaves_with_path(state.params[group])]
        assert paths and all(parameter_group(p) == group for p in paths)
    lr = functools.partial(schedules.polynomial_lr, init_lr=1e-3, end_lr=1e-4, total_steps=10)
    fns = steps.make_train_steps(graphdef, optimizer, loss_config=LossConfig(), learning_rate=lr)
    rng = np.random.default_rng(0)
    h, w = config.image_size
    batch = {
        "image": rng.integers(0, 255, (2, h, w, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 40, (2, h, w)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 40, (2, h, w)).astype(np.float32),
        "text_feature": rng.normal(size=(2, config.text_feature_dim)).astype(np.float32),
    }
    for kind, frozen in (("text", "image"), ("image", "text")):
        before_frozen = jax.tree_util.tree_map(np.asarray, state.params[frozen])
        before_opt = jax.tree_util.tree_map(np.asarray, state.opt_states[frozen])
        before_decoder = jax.tree_util.tree_map(np.asarray, state.params["decoder"])
        state, metrics = fns(kind, state, batch)
        assert np.isfinite(float(metrics["loss"])) and float(metrics["grad_norm"]) > 0
        assert _same(state.params[frozen], before_frozen), kind
        assert _same(state.opt_states[frozen], before_opt), kind
        assert not _same(state.params["decoder"], before_decoder), kind
    assert int(state.step) == 2
    assert int(state.opt_states["decoder"][0].count) == 2


def test_init_model_validates_the_config_eagerly():
    # (Equality with the eager constructor was checked by hand: 218 identical leaves for
    # `tiny`; an eager build costs ~45 s of per-op compilation, too slow for the suite.)
    with pytest.raises(ValueError, match="image_size"):
        init_model(model_config("tiny", image_size=(30, 64)))
