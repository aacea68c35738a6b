"""Alternating steps: right groups updated, frozen optax states untouched, global-step LR,
global-norm clip, one compile per step, and 4-device data parallel == 1 device."""

import functools
import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from ed_jax.train import schedules, sharding, steps, train_state
from ed_jax.train.losses import LossConfig
from ed_jax.train.step_choice import StepChooser

H, W, F, D = 8, 16, 6, 4


class _StandInTextVAE(nnx.Module):
    def __init__(self, *, rngs):
        self.mean = nnx.Linear(F, D, rngs=rngs)
        self.log_variance = nnx.Linear(F, D, rngs=rngs)

    def __call__(self, feature):
        mu, log_var = self.mean(feature), 0.1 * self.log_variance(feature)
        return mu, jnp.exp(0.5 * log_var), log_var


class StandInModel(nnx.Module):
    """Smallest module with DepthModel's container API (submodule names, two branches)."""

    def __init__(self, *, rngs):
        self.config = SimpleNamespace(latent_dim=D)
        self.text_vae = _StandInTextVAE(rngs=rngs)
        self.rgb_encoder = nnx.Conv(3, 4, (4, 4), strides=(4, 4), rngs=rngs)
        self.depth_encoder = nnx.Conv(1, 4, (4, 4), strides=(4, 4), rngs=rngs)
        self.fusion = nnx.Linear(8, 8, rngs=rngs)
        self.sampler = nnx.Linear(8 + 2 * D, D, rngs=rngs)
        self.decoder = nnx.Linear(D, 16, rngs=rngs)

    def _decode(self, z):
        b, h, w, _ = z.shape
        x = self.decoder(z).reshape(b, h, w, 4, 4).transpose(0, 1, 3, 2, 4)  # [B, h, 4, w, 4]
        return 10.0 * jnp.exp(0.1 * x.reshape(b, h * 4, w * 4))

    def text_branch(self, text_feature, key, embodied_depth=None):
        mu, sigma, log_var = self.text_vae(text_feature)
        eps = jax.random.normal(key, (text_feature.shape[0], H // 4, W // 4, D))
        depth = self._decode(mu[:, None, None] + eps * sigma[:, None, None])
        return depth, {"mu": mu, "log_var": log_var, "eps": eps}

    def image_branch(self, rgb, embodied_depth, mu, sigma):
        fused = self.fusion(
            jnp.concatenate(
                [self.rgb_encoder(rgb), self.depth_encoder(embodied_depth[..., None] / 80.0)], -1
            )
        )
        b, h, w, _ = fused.shape
        cond = jnp.broadcast_to(jnp.concatenate([mu, sigma], -1)[:, None, None], (b, h, w, 2 * D))
        eps = self.sampler(jnp.concatenate([fused, cond], -1))
        depth = self._decode(mu[:, None, None] + eps * sigma[:, None, None])
        return depth, {"eps": eps, "mu": mu}


def _batch(seed=0, batch_size=4):
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 255, (batch_size, H, W, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 40, (batch_size, H, W)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 40, (batch_size, H, W)).astype(np.float32),
        "text_feature": rng.normal(size=(batch_size, F)).astype(np.float32),
    }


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


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b), strict=True))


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
    before = jax.tree_util.tree_map(np.asarray, state.replace(key=jax.random.key_data(state.key)))
    new_state, metrics = fns(kind, state, _batch())
    updated = train_state.STEP_GROUPS[kind]
    frozen = [g for g in train_state.GROUPS if g not in updated]
    for g in updated:
        assert not _same(new_state.params[g], before.params[g]), g
        # Adam's count moved for updated groups only.
        assert int(new_state.opt_states[g][0].count) == 1
    for g in frozen:
        assert _same(new_state.params[g], before.params[g]), g
        assert _same(new_state.opt_states[g], before.opt_states[g]), g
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
        state, metrics = fns(kind, state, _batch(i))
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
    assert jax.device_count() >= 4, "conftest requests 4 fake CPU devices"
    kinds = ["text", "image", "image", "text"]
    _, state1, fns1 = _setup()
    for i, kind in enumerate(kinds):
        state1, _ = fns1(kind, state1, _batch(i))

    mesh = sharding.make_data_mesh(4)
    _, state4, fns4 = _setup(mesh=mesh)
    state4 = sharding.replicate(state4, mesh)
    for i, kind in enumerate(kinds):
        batch = sharding.shard_batch(_batch(i), mesh)
        assert len(batch["image"].sharding.device_set) == 4
        state4, _ = fns4(kind, state4, batch)
    for a, b in zip(_leaves(state1.params), _leaves(state4.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    leaf = jax.tree_util.tree_leaves(state4.params)[0]
    assert leaf.sharding.is_fully_replicated


def test_shard_batch_rejects_indivisible_batch():
    mesh = sharding.make_data_mesh(4)
    with pytest.raises(ValueError, match="divisible"):
        sharding.shard_batch(_batch(batch_size=3), mesh)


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
