"""Train state: the NNX model split once into parameter groups, one optax state per group.

Alternating training (paper §4.2, WorDepth) updates two of three groups per step:

- ``text``: the text VAE and, when one is trained (``ModelConfig.text_encoder`` "finetune" or
  "embedding"), the text encoder (updated by the text step only);
- ``image``: RGB encoder, depth encoder, fusion, conditional sampler (image step only);
- ``decoder``: the shared depth decoder (both steps).

The model is split with :func:`split_model` once; the jitted steps merge the
graph definition with the state inside the traced function (DESIGN.md §5: no
``nnx.jit`` with donation over a half-frozen model).
"""

from __future__ import annotations

import dataclasses

import flax.struct
import jax
import jax.numpy as jnp
import optax
from flax import nnx

from ed_jax.errors import InputError

GROUPS: tuple[str, ...] = ("text", "image", "decoder")
#: Which groups each alternating step updates.
STEP_GROUPS: dict[str, tuple[str, ...]] = {
    "text": ("text", "decoder"),
    "image": ("image", "decoder"),
}

_TEXT_MODULES = ("text_vae", "text_encoder", "text_embedding")
_IMAGE_MODULES = ("rgb_encoder", "depth_encoder", "fusion", "sampler")


def default_parameter_group(path: tuple) -> str:
    """Group of a parameter from the first element of its path (the submodule name).

    Used when the model has no ``parameter_group`` method of its own.
    """
    head = str(path[0]) if path else ""
    if head in _TEXT_MODULES:
        return "text"
    if head == "decoder":
        return "decoder"
    if head in _IMAGE_MODULES:
        return "image"
    raise InputError(f"parameter path {path!r} belongs to no group (text/image/decoder)")


def _group_fn(model: nnx.Module):
    fn = getattr(model, "parameter_group", None)
    return fn if callable(fn) else default_parameter_group


def _filters(model: nnx.Module):
    group_of = _group_fn(model)
    return tuple(
        nnx.All(nnx.Param, lambda path, _x, g=g: group_of(tuple(path)) == g) for g in GROUPS
    ) + (...,)


def split_model(model: nnx.Module):
    """Splits ``model`` into (graphdef, {group: params State}, rest State).

    ``rest`` holds every non-parameter variable (e.g. RNG counters, statistics).
    """
    graphdef, *states = nnx.split(model, *_filters(model))
    params = dict(zip(GROUPS, states[: len(GROUPS)], strict=True))
    return graphdef, params, states[len(GROUPS)]


def merge_model(graphdef, params: dict, rest) -> nnx.Module:
    """Inverse of :func:`split_model` (a fresh module object over the given arrays)."""
    return nnx.merge(graphdef, *(params[g] for g in GROUPS), rest)


@dataclasses.dataclass(frozen=True, kw_only=True)
class OptimizerConfig:
    """Adam with a polynomial learning rate on the global step and one global-norm clip.

    Defaults: WorDepth's KITTI learning rates (3e-5 → 1e-5, power 0.9) and clip (1.0); Adam
    epsilon 1e-6 is ours (WorDepth's train.py runs PyTorch's 1e-8, see
    ``experiments/configs/paper.py``). ``weight_decay`` is L2 added to the gradient (torch
    Adam semantics).
    """

    learning_rate: float = 3e-5
    end_learning_rate: float = 1e-5
    power: float = 0.9
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-6
    weight_decay: float = 0.0
    max_grad_norm: float = 1.0
    # On a text step, leave the decoder parameters the text branch never reads (skip
    # projections; prior trust; prior gate and gain unless text_branch_prior) and their Adam
    # moments untouched, instead of letting momentum move them on a zero gradient: a step
    # changes only what it trains (issue 18), as in WorDepth's PyTorch, whose Adam skips
    # parameters without a gradient. Row 5 of small, 600 steps, val abs_rel over seeds 0-2:
    # 0.1966 ± 0.0041 frozen, 0.1983 ± 0.0068 moved (docs/results.md).
    freeze_unread_on_text_steps: bool = True

    def __post_init__(self):
        if self.learning_rate < 0 or self.end_learning_rate < 0:
            raise InputError(
                f"learning rates must be >= 0, got learning_rate={self.learning_rate} "
                f"end_learning_rate={self.end_learning_rate}"
            )
        if not self.max_grad_norm > 0:
            raise InputError(f"max_grad_norm must be > 0, got {self.max_grad_norm}")


def make_optimizer(config: OptimizerConfig) -> optax.GradientTransformation:
    """The per-group update direction (Adam moments); the learning rate is applied by the step.

    Keeping the rate out of optax lets one global-step schedule drive groups whose own
    update counts differ.
    """
    parts = []
    if config.weight_decay:
        parts.append(optax.add_decayed_weights(config.weight_decay))
    parts.append(optax.scale_by_adam(b1=config.b1, b2=config.b2, eps=config.eps))
    return optax.chain(*parts)


@flax.struct.dataclass
class TrainState:
    """Everything that changes during training, as one pytree (checkpointed whole).

    Attributes:
      step: int32 scalar, the global step (number of updates done).
      params: {group: nnx.State of that group's parameters}.
      rest: nnx.State of the non-parameter variables.
      opt_states: {group: optax state}; a group's state only moves on steps that update it.
      key: typed PRNG key; step t uses ``fold_in(key, t)``.
    """

    step: jax.Array
    params: dict
    rest: nnx.State
    opt_states: dict
    key: jax.Array


def create_train_state(model: nnx.Module, optimizer: optax.GradientTransformation, key):
    """Splits ``model`` and initialises one optax state per group.

    Args:
      model: the NNX model (e.g. ``ed_jax.models.DepthModel``).
      optimizer: from :func:`make_optimizer`.
      key: typed PRNG key (``jax.random.key(seed)``) for per-step randomness.

    Returns:
      (graphdef, TrainState).
    """
    graphdef, params, rest = split_model(model)
    opt_states = {g: optimizer.init(params[g]) for g in GROUPS}
    state = TrainState(
        step=jnp.zeros((), jnp.int32), params=params, rest=rest, opt_states=opt_states, key=key
    )
    return graphdef, state


def parameter_counts(state: TrainState) -> dict[str, int]:
    """Number of scalars per group (the ablation tables report these)."""
    return {g: int(sum(x.size for x in jax.tree_util.tree_leaves(state.params[g]))) for g in GROUPS}
