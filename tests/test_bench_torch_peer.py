"""The PyTorch peer of the train benchmark computes what the JAX steps compute.

``experiments.bench.train --peer torch`` compares step times with
``experiments/bench/torch_peer.py``; the comparison is fair only if the peer trains the same
model. On the real ``small`` model (its 2,007,021 parameters, at a 64×128 input and batch 2 to
keep the JAX compiles short; every parameter shape is independent of the input size), from
the same parameters, batch and text-step noise:

- the losses (loss, silog, kl) equal the jitted JAX steps' metrics;
- every parameter gradient equals JAX's within 2e-5 relative, per leaf
  ``||g_torch − g_jax||₂ / ||g_jax||₂`` (floored at 1e-3 of the whole gradient's norm, see
  ``RELATIVE_FLOOR``; a leaf whose JAX gradient is exactly zero, e.g. the
  skip projections on a text step, must be exactly zero in torch too), asserted on the max over
  leaves, with torch's native CPU kernels and with oneDNN (torch's default, the benchmarked
  path); see ``GRADIENT_RTOL`` for why 2e-5;
- one text step then one image step (clip, per-group Adam, learning rate) give the same
  parameters, within 1 % of the step's learning rate;
- the parameter counts per group match.

Needs torch (requirements-parity.lock, which ``make test`` installs); skipped where torch is
absent, failed when ``CI`` is set.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest
from flax import nnx

from ed_jax.models import model_config
from ed_jax.models.depth_model import rgb_to_unit
from ed_jax.train import schedules, steps, train_state
from ed_jax.train.losses import LossConfig, eps_batch_kl_loss, text_kl_loss
from ed_jax.train.model_init import init_model
from ed_jax.train.train_state import GROUPS, STEP_GROUPS, merge_model
from tests.helpers import require_module

pytestmark = pytest.mark.parity
torch = require_module("torch")

from experiments.bench import torch_peer  # noqa: E402  (needs torch)

CONFIG = model_config("small", image_size=(64, 128))
BATCH_SIZE = 2
#: Per-leaf tolerance of torch's gradients against JAX's, with torch's native CPU kernels and
#: with oneDNN (its default, the benchmarked path). The worst leaves are scalars summed over
#: every pixel (MDTA temperatures), so both sides' float32 summation orders show there. Against
#: a float64 torch reference (image step): JAX 8.9e-6 on rgb_encoder level 3's temperature since
#: ed_jax.models.convolutions (1x1 convolutions as matmuls, im2col; 4.0e-6 before), every other
#: JAX leaf ≤ 3.3e-6; torch native 2.5e-6, oneDNN 1.04e-5 (text step, decoder level 2). The
#: two errors add up, so 2e-5 for both; the rewrite itself is held to 1e-5 against XLA's own
#: convolutions in tests/test_models_convolutions.py.
GRADIENT_RTOL = 2e-5
LOSS_CONFIG = LossConfig()
OPTIMIZER_CONFIG = train_state.OptimizerConfig()
LEARNING_RATE = functools.partial(
    schedules.polynomial_lr, init_lr=1e-3, end_lr=1e-4, total_steps=1000
)


def jax_loss_and_grads(kind, graphdef, state, batch):
    """(loss, {path: grad}) of the step ``kind`` at ``state``: ``steps.forward``'s loss, grads
    of the trained groups only (the step's own jit returns no gradients)."""
    trained = STEP_GROUPS[kind]
    frozen = {g: state.params[g] for g in GROUPS if g not in trained}
    key = jax.random.fold_in(state.key, state.step)

    def loss_fn(trainable):
        model = merge_model(graphdef, {**frozen, **trainable}, state.rest)
        if kind == "text":
            depth, aux = model.text_branch(batch["text_feature"], key, batch["embodied_depth"])
            kl, weight = text_kl_loss(aux["mu"], aux["log_var"]), LOSS_CONFIG.text_kl_weight
        else:
            mu, sigma, _ = model.text_prior(batch["text_feature"], BATCH_SIZE)
            mu, sigma = jax.lax.stop_gradient(mu), jax.lax.stop_gradient(sigma)
            depth, aux = model.image_branch(
                rgb_to_unit(batch["image"]), batch["embodied_depth"], mu, sigma
            )
            kl, weight = eps_batch_kl_loss(aux["eps"]), LOSS_CONFIG.eps_kl_weight
        return LOSS_CONFIG.silog(depth, batch["depth"]) + weight * kl

    trainable = {g: state.params[g] for g in trained}
    loss, grads = jax.jit(jax.value_and_grad(loss_fn))(trainable)
    return float(loss), torch_peer.flat_jax_params(grads)


#: A leaf's error is relative to its own norm, but never to less than this fraction of the
#: step's whole gradient norm. A scalar whose gradient nearly cancels over the pixels (MDTA
#: temperature of rgb_encoder level 3 on the image step of the trusting small: norm 9.4e-6
#: against ~1e-3 for its neighbours) is as exact in absolute terms as the rest, but its own
#: relative error reaches 6.5e-5 for JAX against a float64 torch reference.
RELATIVE_FLOOR = 1e-3


def relative_errors(torch_values: dict, jax_values: dict) -> dict[str, float]:
    """Per leaf ||t − j||₂ / max(||j||₂, RELATIVE_FLOOR · ||all of j||₂) (0 where both are
    exactly zero, inf where only j is)."""
    floor = RELATIVE_FLOOR * np.sqrt(sum(np.sum(np.square(j)) for j in jax_values.values()))
    errors = {}
    for name, j in jax_values.items():
        t = torch_values[name]
        assert t.shape == j.shape, name
        diff, norm = np.linalg.norm(t - j), np.linalg.norm(j)
        errors[name] = diff / max(norm, floor) if norm else (0.0 if diff == 0 else np.inf)
    return errors


@pytest.fixture(scope="module")
def setup():
    model = init_model(CONFIG, 0)
    optimizer = train_state.make_optimizer(OPTIMIZER_CONFIG)
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(3))
    h, w = CONFIG.image_size
    rng = np.random.default_rng(0)
    depth = rng.uniform(2, 60, (BATCH_SIZE, h, w)).astype(np.float32)
    depth[:, :4] = 0.0  # invalid ground truth rows: the masks take part
    embodied = (depth * rng.uniform(0.8, 1.2, depth.shape)).astype(np.float32)
    embodied[:, -4:] = 0.0  # invalid embodied depth: the prior's and the encoder's masks
    batch = {
        "image": rng.integers(0, 255, (BATCH_SIZE, h, w, 3), dtype=np.uint8),
        "depth": depth,
        "embodied_depth": embodied,
        "text_feature": rng.normal(size=(BATCH_SIZE, CONFIG.text_feature_dim)).astype(np.float32),
    }
    # Host copies before any donating step consumes the state's buffers.
    params0 = torch_peer.flat_jax_params(state.params)
    noise0 = torch_peer.jax_text_step_noise(state, CONFIG, BATCH_SIZE)
    return graphdef, state, batch, params0, noise0


def make_peer(params, optimizer_config=OPTIMIZER_CONFIG):
    return torch_peer.TorchPeer(
        CONFIG,
        params,
        optimizer_config=optimizer_config,
        loss_config=LOSS_CONFIG,
        learning_rate=lambda step: float(LEARNING_RATE(step)),
    )


def test_parameter_counts_per_group_match(setup):
    _, state, _, params0, _ = setup
    counts = torch_peer.parameter_counts(make_peer(params0).model)
    assert counts == train_state.parameter_counts(state)
    assert sum(counts.values()) == 2_007_021  # the small preset (ed_jax.models.config)


@pytest.mark.parametrize(
    "prior",
    [
        {"embodied_prior": True, "prior_gate": True, "prior_trust": False},
        {"prior_trust": False},
    ],
)
def test_the_peer_ports_the_other_output_priors_too(prior):
    config = model_config("small", image_size=(64, 128), **prior)
    state = train_state.create_train_state(
        init_model(config, 0), train_state.make_optimizer(OPTIMIZER_CONFIG), jax.random.key(3)
    )[1]
    peer = torch_peer.TorchDepthModel(config)
    torch_peer.load_jax_params(peer, state.params)  # same names and shapes, or InputError
    assert torch_peer.parameter_counts(peer) == train_state.parameter_counts(state)
    with pytest.raises(ValueError, match="both on or both off"):
        torch_peer.TorchDepthModel(model_config("small", embodied_prior=True, prior_trust=False))


def test_parameters_round_trip_exactly(setup):
    *_, params0, _ = setup
    back = torch_peer.jax_layout_params(make_peer(params0).model)
    assert set(back) == set(params0)
    for name, value in params0.items():
        np.testing.assert_array_equal(back[name], value, err_msg=name)


@pytest.fixture(scope="module")
def jax_reference(setup):
    """kind → (loss, grads) of the JAX step, computed once per kind (one compile each)."""
    graphdef, state, batch, _, _ = setup
    return functools.cache(lambda kind: jax_loss_and_grads(kind, graphdef, state, batch))


@pytest.mark.parametrize("onednn", [False, True], ids=["native", "onednn"])
@pytest.mark.parametrize("kind", ["text", "image"])
def test_losses_and_gradients_match_jax(setup, jax_reference, kind, onednn):
    """Native torch kernels and oneDNN (the benchmarked path): 2e-5, see GRADIENT_RTOL."""
    _, _, batch, params0, noise0 = setup
    jax_loss, jax_grads = jax_reference(kind)
    with torch.backends.mkldnn.flags(enabled=onednn):
        metrics, torch_grads = make_peer(params0).gradients(kind, batch, noise0)
    np.testing.assert_allclose(metrics["loss"], jax_loss, rtol=1e-5)
    trained = [n for n in params0 if n.split("/")[0] in _modules_of(kind)]
    assert set(jax_grads) == set(trained)
    errors = relative_errors(torch_grads, jax_grads)
    worst = max(errors, key=errors.get)
    assert errors[worst] <= GRADIENT_RTOL, f"{worst}: {errors[worst]:.2e}"
    # The groups a step does not train get no gradient in torch either.
    assert all(not np.any(torch_grads[n]) for n in params0 if n not in jax_grads)


def _modules_of(kind):
    groups = STEP_GROUPS[kind]
    return {m for m, g in torch_peer._MODULE_GROUPS.items() if g in groups}


@pytest.mark.parametrize("freeze", [True, False], ids=["frozen_unread", "momentum_moves"])
def test_text_then_image_step_match_jax(setup, freeze):
    """Also with the decoder parameters a text step does not read left as they are
    (``freeze_unread_on_text_steps``): torch counts Adam steps per parameter, JAX per group."""
    graphdef, state, batch, params0, noise0 = setup
    optimizer_config = dataclasses.replace(OPTIMIZER_CONFIG, freeze_unread_on_text_steps=freeze)
    fns = steps.make_train_steps(
        graphdef,
        train_state.make_optimizer(optimizer_config),
        loss_config=LOSS_CONFIG,
        learning_rate=LEARNING_RATE,
        freeze_unread_on_text_steps=freeze,
    )
    peer = make_peer(params0, optimizer_config)
    # The steps donate the state: run on a copy so the module fixture stays usable.
    jax_state = jax.tree.map(lambda x: x.copy() if isinstance(x, jax.Array) else x, state)
    for kind in ("text", "image", "text", "image"):
        eps = torch_peer.jax_text_step_noise(jax_state, CONFIG, BATCH_SIZE)
        lr = float(LEARNING_RATE(jax_state.step))
        jax_state, jax_metrics = getattr(fns, kind)(jax_state, batch)
        metrics = peer.train_step(kind, batch, eps if kind == "text" else None)
        for name in ("loss", "silog", "kl", "grad_norm", "learning_rate"):
            np.testing.assert_allclose(
                metrics[name], float(jax_metrics[name]), rtol=1e-5, err_msg=f"{kind} {name}"
            )
        jax_params = torch_peer.flat_jax_params(jax_state.params)
        torch_params = torch_peer.jax_layout_params(peer.model)
        worst = max(np.max(np.abs(torch_params[n] - v)) for n, v in jax_params.items())
        assert worst <= 0.01 * lr, f"{kind} step: max |Δparam| {worst:.2e}, lr {lr:.1e}"
    assert peer.step == int(jax_state.step) == 4


def test_the_peer_blends_with_the_prior_trust_as_jax_does(setup):
    """The prior trust's per-pixel blend, with trust weights away from their zero start (so the
    trust is not 1/2 everywhere): the image branch's depth equals JAX's."""
    _, _, batch, _, _ = setup
    config = CONFIG  # small: with the prior trust
    model = init_model(config, 0)
    rng = np.random.default_rng(1)
    trust = model.decoder.prior_trust
    trust.kernel[...] = rng.normal(0.0, 0.3, trust.kernel.shape).astype(np.float32)
    trust.bias[...] = np.float32([0.5])
    mu, sigma, _ = model.encode_text(batch["text_feature"])
    rgb = rgb_to_unit(batch["image"])
    depth, aux = jax.jit(lambda m, *a: m.image_branch(*a))(
        model, rgb, batch["embodied_depth"], mu, sigma
    )
    assert float(np.std(np.asarray(aux["prior_trust"])[:, :-4])) > 0.02  # a real blend
    peer = torch_peer.TorchDepthModel(config)
    torch_peer.load_jax_params(peer, nnx.state(model, nnx.Param))
    with torch.no_grad():
        peer_depth, _ = peer.image_branch(
            torch.from_numpy(np.array(rgb)).permute(0, 3, 1, 2),
            torch.from_numpy(batch["embodied_depth"]),
            torch.from_numpy(np.array(mu)),
            torch.from_numpy(np.array(sigma)),
        )
    np.testing.assert_allclose(peer_depth.numpy(), np.asarray(depth), rtol=1e-4)


def test_bench_interleaves_the_jax_and_peer_steps_and_reports_each_rounds_ratio(monkeypatch):
    # Structure only, on tiny (no timing is asserted): both step kinds, the peer's medians, one
    # ratio per round, and the runners really taken in turn, round by round.
    from experiments.bench import train as bench_train

    calls = []
    real = bench_train.interleaved_step_times

    def spy(runners, kind, **kwargs):
        wrapped = {
            name: (lambda k, name=name, run=run: (calls.append((name, k)), run(k))[1])
            for name, run in runners.items()
        }
        return real(wrapped, kind, **kwargs)

    monkeypatch.setattr(bench_train, "interleaved_step_times", spy)
    out = bench_train.bench("tiny", 1, 2, None, rounds=3, profile=False, peer=torch_peer)
    for kind in ("text", "image"):
        assert len(out[kind]["ratio_torch_over_jax_per_round"]) == 3
        assert out[kind]["step_ms_median"] > 0 and out["peer"]["steps"][kind]["step_ms_median"] > 0
        # Each round: 2 warm-up + 2 timed steps of JAX, then the same of the peer.
        taken = [name for name, k in calls if k == kind]
        assert taken == (["jax"] * 4 + ["peer"] * 4) * 3
