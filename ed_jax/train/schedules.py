"""Learning-rate schedules driven by the global step.

With one optax state per parameter group, each group's own step counter only
advances on the steps that update it (DESIGN.md §5), so schedules here take the
*global* step explicitly instead of reading an optax count.
"""

from __future__ import annotations

import jax.numpy as jnp

from ed_jax.errors import InputError


def polynomial_lr(step, *, init_lr: float, end_lr: float, total_steps: int, power: float = 0.9):
    """(init − end)·(1 − step/total)^power + end, held at ``end_lr`` after ``total_steps``.

    This is WorDepth's / BTS's schedule (paper preset: 3e-5 → 1e-5, power 0.9).

    Args:
      step: global step (int or int array, works under jit).
      init_lr: learning rate at step 0.
      end_lr: learning rate from ``total_steps`` on.
      total_steps: length of the decay (> 0).
      power: polynomial exponent.

    Returns:
      float32 scalar learning rate.
    """
    if total_steps <= 0:
        raise InputError(f"total_steps must be > 0, got {total_steps}")
    if init_lr < 0 or end_lr < 0:
        raise InputError(f"learning rates must be >= 0, got init_lr={init_lr} end_lr={end_lr}")
    frac = jnp.clip(jnp.asarray(step, jnp.float32) / total_steps, 0.0, 1.0)
    return (init_lr - end_lr) * (1.0 - frac) ** power + end_lr
