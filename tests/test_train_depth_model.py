"""The alternating steps on the real ``DepthModel`` (tiny preset), built by the experiment's
``Run``: groups and frozen halves, and 4-device data parallel == 1 device."""

import jax
import numpy as np
import pytest

from ed_jax.experiment.run import Run  # the public training API: one line to update if it moves
from ed_jax.models import model_config, parameter_group
from ed_jax.train import sharding, train_state
from ed_jax.train.model_init import init_model
from experiments.configs import get_config
from tests.helpers import host_copy, host_leaves, random_batch, same_leaves

#: Both step kinds, each more than once; the same sequence on 1 and on 4 devices.
KINDS = ("text", "image", "image", "text")


def _batches(config):
    h, w = config.model.image_size
    return [
        random_batch(
            i, config.batch_size, height=h, width=w, features=config.model.text_feature_dim
        )
        for i in range(len(KINDS))
    ]


@pytest.fixture(scope="module")
def one_device():
    """(config, host copies of the state before and after each step of KINDS, metrics).

    Shared by the tests below so that the tiny model's steps compile once on one device.
    """
    config = get_config("tiny", {"num_devices": 1})
    run = Run(config)
    assert run.mesh is None
    state = run.state
    states, metrics = [host_copy(state)], []
    for kind, batch in zip(KINDS, _batches(config), strict=True):
        state, m = run.steps(kind, state, batch)  # the state is donated: keep host copies
        states.append(host_copy(state))
        metrics.append({k: float(v) for k, v in m.items()})
    return config, states, metrics


def test_real_model_alternating_steps_update_exactly_their_groups(one_device):
    _, states, metrics = one_device
    # The model's own group function agrees with the split.
    for group in train_state.GROUPS:
        paths = [p for p, _ in jax.tree_util.tree_leaves_with_path(states[0].params[group])]
        assert paths and all(parameter_group(p) == group for p in paths)
    counts = {g: 0 for g in train_state.GROUPS}
    for i, kind in enumerate(KINDS):
        before, after = states[i], states[i + 1]
        frozen = "image" if kind == "text" else "text"
        assert np.isfinite(metrics[i]["loss"]) and metrics[i]["grad_norm"] > 0, kind
        assert same_leaves(after.params[frozen], before.params[frozen]), (i, kind)
        assert same_leaves(after.opt_states[frozen], before.opt_states[frozen]), (i, kind)
        for group in train_state.STEP_GROUPS[kind]:
            assert not same_leaves(after.params[group], before.params[group]), (i, group)
            counts[group] += 1
        assert {g: int(after.opt_states[g][0].count) for g in counts} == counts
    assert int(states[-1].step) == len(KINDS)
    assert counts == {"text": 2, "image": 2, "decoder": 4}


def test_real_model_four_devices_train_like_one(one_device):
    assert jax.device_count() >= 4, "conftest requests 4 fake CPU devices"
    config, states, metrics = one_device
    run = Run(get_config("tiny", {"num_devices": 4}))  # same seed, same batches
    assert run.mesh is not None and run.mesh.devices.size == 4
    assert same_leaves(run.state.params, states[0].params)  # the same initial model
    state = sharding.replicate(run.state, run.mesh)
    for i, (kind, batch) in enumerate(zip(KINDS, _batches(config), strict=True)):
        batch = sharding.shard_batch(batch, run.mesh)
        assert len(batch["image"].sharding.device_set) == 4
        state, m = run.steps(kind, state, batch)
        for name, value in m.items():
            assert float(value) == pytest.approx(metrics[i][name], rel=1e-5), (i, name)
    assert all(x.sharding.is_fully_replicated for x in jax.tree_util.tree_leaves(state.params))
    assert int(state.step) == len(KINDS)
    one, four = host_leaves(states[-1].params), host_leaves(state.params)
    assert len(one) == len(four) > 50
    # 1e-5 relative to each value and to the model's parameter scale (RMS, 0.13): the
    # all-reduce sums the batch in another order, and Adam turns those rounding differences
    # into ~3e-8 differences of the parameters that started at zero (~1e-3 after 4 steps).
    scale = float(np.sqrt(np.mean(np.concatenate([x.ravel() for x in one]) ** 2)))
    for a, b in zip(one, four, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * scale)


def test_init_model_validates_the_config_eagerly():
    # (Equality with the eager constructor was checked by hand: 218 identical leaves for
    # `tiny`; an eager build costs ~45 s of per-op compilation, too slow for the suite.)
    with pytest.raises(ValueError, match="image_size"):
        init_model(model_config("tiny", image_size=(30, 64)))


def _learnable_batch(config) -> dict:
    """A fixed batch with a depth the tiny model can fit: far at the top, near at the bottom
    (5–40 m), the embodied prior 20 % off, random pixels and text features."""
    h, w = config.model.image_size
    rng = np.random.default_rng(0)
    rows = np.linspace(0.0, 1.0, h)[None, :, None]
    depth = ((40.0 - 35.0 * rows) * np.ones((config.batch_size, 1, w))).astype(np.float32)
    return {
        "image": rng.integers(0, 255, (config.batch_size, h, w, 3), dtype=np.uint8),
        "depth": depth,
        "embodied_depth": (1.2 * depth).astype(np.float32),
        "text_feature": rng.normal(size=(config.batch_size, config.model.text_feature_dim)).astype(
            np.float32
        ),
    }


@pytest.mark.parametrize(
    ("kind", "eps_distribution"), [("text", "point"), ("image", "point"), ("image", "gaussian")]
)
def test_each_step_alone_fits_a_fixed_batch(kind, eps_distribution):
    """Training learns: 40 steps of one kind on one batch bring its loss (SiLog + KL) under a
    quarter of where it started (measured: 0.07 for text, 0.06 for image steps, 0.07 for image
    steps of the Gaussian sampler, which decode a fresh draw each step)."""
    overrides = {"num_devices": 1, "total_steps": 1000, "model.eps_distribution": eps_distribution}
    config = get_config("tiny", overrides)
    run = Run(config)
    batch = _learnable_batch(config)
    state, losses = run.state, []
    for _ in range(40):
        state, metrics = run.steps(kind, state, batch)
        losses.append(float(metrics["loss"]))
    assert all(np.isfinite(losses))
    assert losses[-1] < 0.25 * losses[0], losses
    assert np.mean(losses[-5:]) < 0.3 * np.mean(losses[:5]), losses


@pytest.fixture(scope="module")
def frozen_unread():
    """Like ``one_device``, with ``optimizer.freeze_unread_on_text_steps`` on."""
    config = get_config("tiny", {"num_devices": 1, "optimizer.freeze_unread_on_text_steps": True})
    run = Run(config)
    state = run.state
    states = [host_copy(state)]
    for kind, batch in zip(KINDS, _batches(config), strict=True):
        state, _ = run.steps(kind, state, batch)
        states.append(host_copy(state))
    return config, states


def test_a_text_step_can_leave_what_the_text_branch_does_not_read_untouched(frozen_unread):
    """The decoder's skip projections (and prior gate and gain, unless the text branch has the
    prior) get a zero gradient on text steps; Adam would still move them by momentum. With
    ``freeze_unread_on_text_steps`` their values and Adam moments stay bit-identical on text
    steps, while the rest of the decoder trains."""
    import optax

    from ed_jax.models.depth_model import text_branch_reads

    config, states = frozen_unread

    def leaves(tree, read: bool):
        """The leaves the text branch reads (``read``) or does not read, in tree order."""
        return [
            np.asarray(v)
            for p, v in jax.tree_util.tree_leaves_with_path(tree)
            if text_branch_reads(p, config.model) == read
        ]

    def equal(a, b, read: bool) -> list[bool]:
        return [np.array_equal(x, y) for x, y in zip(leaves(a, read), leaves(b, read), strict=True)]

    def moments(state):
        (adam,) = [s for s in state.opt_states["decoder"] if isinstance(s, optax.ScaleByAdamState)]
        return adam.mu, adam.nu

    assert len(leaves(states[0].params["decoder"], read=False)) >= 4  # the skip projections
    for i, kind in enumerate(KINDS):
        before, after = states[i], states[i + 1]
        unread = equal(after.params["decoder"], before.params["decoder"], read=False)
        read = equal(after.params["decoder"], before.params["decoder"], read=True)
        assert not all(read), (i, kind)  # the rest of the decoder trains on every step
        if kind == "text":
            assert all(unread), i
            for new, old in zip(moments(after), moments(before), strict=True):
                assert all(equal(new, old, read=False)), i
        else:
            assert not any(unread), i  # the image step trains them
