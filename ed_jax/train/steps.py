"""The two alternating train steps, each one ``jax.jit`` over plain pytrees.

- text step (host picks it with probability p): eps ~ N(0, I) decoded through the
  shared decoder; updates ``text`` + ``decoder``;
- image step: eps~ from the conditional sampler with the text VAE frozen (a draw around it
  for the Gaussian sampler); updates ``image`` + ``decoder``.

The frozen group is passed as a constant (no gradient is formed for it) and its
optax state is returned untouched, so Adam's moments and counts do not move
(a zero gradient would still move them). One global-norm clip spans the
gradients of the two updated groups. The learning rate comes from the global
step. The whole state is donated, which is safe because the function returns
the whole state.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from ed_jax.errors import InputError
from ed_jax.models.depth_model import rgb_to_unit, text_branch_reads
from ed_jax.train import sharding as sharding_lib
from ed_jax.train.losses import (
    LossConfig,
    eps_batch_kl_loss,
    eps_gaussian_kl_loss,
    text_kl_loss,
)
from ed_jax.train.train_state import GROUPS, STEP_GROUPS, TrainState, merge_model, split_model

#: Batch entries the steps read: uint8 or [0,1] float RGB, metres, text features.
BATCH_KEYS = ("image", "depth", "embodied_depth", "text_feature")


def _text_branch_mask(decoder_params, config):
    """Static bool pytree over the decoder's parameters: which ones the text branch reads."""
    return jax.tree_util.tree_map_with_path(
        lambda path, _: text_branch_reads(path, config), decoder_params
    )


def _select(take_new, new, old):
    """Leaf by leaf: ``new`` where ``take_new`` (a static bool pytree) is True, else ``old``."""
    return jax.tree_util.tree_map(lambda t, a, b: a if t else b, take_new, new, old)


def _keep_moments(take_new, new_state, old_state):
    """``new_state`` with Adam's moments of the leaves not in ``take_new`` taken from
    ``old_state`` (the step count is per group and advances for all of them)."""

    def is_adam(x):
        return isinstance(x, optax.ScaleByAdamState)

    def restore(new, old):
        if is_adam(new):
            return new._replace(
                mu=_select(take_new, new.mu, old.mu), nu=_select(take_new, new.nu, old.nu)
            )
        return new

    return jax.tree_util.tree_map(restore, new_state, old_state, is_leaf=is_adam)


def _clip_by_global_norm(grads, max_norm: float):
    norm = optax.tree.norm(grads)
    # torch.nn.utils.clip_grad_norm_: scale = max_norm / (norm + 1e-6), capped at 1.
    scale = jnp.minimum(1.0, max_norm / (norm + 1e-6))
    return jax.tree_util.tree_map(lambda g: g * scale, grads), norm


@dataclasses.dataclass(frozen=True)
class TrainSteps:
    """The jitted steps: ``text(state, batch)`` and ``image(state, batch)`` → (state, metrics).

    Inference is the model's own (``DepthModel.predict``, batched by ``ed_jax.eval.Predictor``).
    """

    text: Callable
    image: Callable

    def __call__(self, kind: str, state: TrainState, batch: dict):
        if kind == "text":
            return self.text(state, batch)
        if kind == "image":
            return self.image(state, batch)
        raise InputError(f"kind must be 'text' or 'image', got {kind!r}")


def make_train_steps(
    graphdef,
    optimizer: optax.GradientTransformation,
    *,
    loss_config: LossConfig,
    learning_rate: Callable,
    max_grad_norm: float = 1.0,
    mesh: jax.sharding.Mesh | None = None,
    freeze_unread_on_text_steps: bool = False,
) -> TrainSteps:
    """Builds and jit-compiles (lazily, once per input shape) the two steps.

    Args:
      graphdef: from :func:`ed_jax.train.train_state.create_train_state`.
      optimizer: per-group update direction (``make_optimizer``).
      loss_config: loss form and weights.
      learning_rate: global step (int32 array) → learning rate (float32), e.g.
        ``functools.partial(polynomial_lr, init_lr=..., end_lr=..., total_steps=...)``.
      max_grad_norm: one global-norm clip over the updated groups per step.
      mesh: data-parallel mesh; when given, the batch is sharded over ``data`` and the
        state kept replicated (inputs must already be placed, see ``sharding``).
      freeze_unread_on_text_steps: on text steps, keep the decoder parameters the text
        branch does not read (``text_branch_reads``) and their Adam moments bit-identical.

    Returns:
      :class:`TrainSteps`.
    """

    def forward(kind, params, rest, batch, key):
        model = merge_model(graphdef, params, rest)
        gt = batch["depth"]
        if kind == "text":
            depth, aux = model.text_branch(batch["text_feature"], key, batch.get("embodied_depth"))
            kl = text_kl_loss(aux["mu"], aux["log_var"])
            weight = loss_config.text_kl_weight
        else:
            mu, sigma, _ = model.text_prior(batch.get("text_feature"), gt.shape[0])
            mu, sigma = jax.lax.stop_gradient(mu), jax.lax.stop_gradient(sigma)
            depth, aux = model.image_branch(
                rgb_to_unit(batch["image"]), batch["embodied_depth"], mu, sigma, key
            )
            if "eps_log_scale" in aux:  # the Gaussian sampler decoded a draw
                kl = eps_gaussian_kl_loss(aux["eps_mean"], aux["eps_log_scale"])
            else:
                kl = eps_batch_kl_loss(aux["eps"])
            weight = loss_config.eps_kl_weight
        silog = loss_config.silog(depth, gt)
        loss = silog + weight * kl
        _, _, new_rest = split_model(model)
        return loss, ({"loss": loss, "silog": silog, "kl": kl}, new_rest)

    def make_step(kind):
        trainable_groups = STEP_GROUPS[kind]

        def step(state: TrainState, batch: dict):
            key = jax.random.fold_in(state.key, state.step)
            frozen = {g: state.params[g] for g in GROUPS if g not in trainable_groups}

            def loss_fn(trainable):
                return forward(kind, {**frozen, **trainable}, state.rest, batch, key)

            trainable = {g: state.params[g] for g in trainable_groups}
            grads, (metrics, new_rest) = jax.grad(loss_fn, has_aux=True)(trainable)
            grads, grad_norm = _clip_by_global_norm(grads, max_grad_norm)
            lr = learning_rate(state.step)
            new_params = dict(state.params)
            new_opt = dict(state.opt_states)
            for g in trainable_groups:
                updates, new_opt[g] = optimizer.update(grads[g], state.opt_states[g], trainable[g])
                updates = jax.tree_util.tree_map(lambda u: -lr * u, updates)
                new_params[g] = optax.apply_updates(trainable[g], updates)
                if freeze_unread_on_text_steps and kind == "text" and g == "decoder":
                    # Parameters the text branch does not read keep their values and moments.
                    model = merge_model(graphdef, state.params, state.rest)  # traced once
                    reads = _text_branch_mask(trainable[g], getattr(model, "config", None))
                    new_params[g] = _select(reads, new_params[g], trainable[g])
                    new_opt[g] = _keep_moments(reads, new_opt[g], state.opt_states[g])
            metrics = {**metrics, "grad_norm": grad_norm, "learning_rate": lr}
            new_state = state.replace(
                step=state.step + 1, params=new_params, rest=new_rest, opt_states=new_opt
            )
            return new_state, metrics

        return step

    if mesh is None:
        jit_step = lambda f: jax.jit(f, donate_argnums=0)
    else:
        rep, data = sharding_lib.replicated(mesh), sharding_lib.batch_sharding(mesh)
        jit_step = lambda f: jax.jit(
            f, in_shardings=(rep, data), out_shardings=(rep, rep), donate_argnums=0
        )
    return TrainSteps(text=jit_step(make_step("text")), image=jit_step(make_step("image")))


def state_model(graphdef, state: TrainState) -> nnx.Module:
    """A usable NNX model from a train state (for evaluation, figures, export)."""
    return merge_model(graphdef, state.params, state.rest)
