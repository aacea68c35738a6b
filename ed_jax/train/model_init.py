"""Model construction as one quickly compiled program.

Building an NNX model eagerly runs every initializer as its own small XLA
program (one compilation each: ~45 s for the ``tiny`` preset on 2 busy cores).
Tracing the constructor once under ``jax.jit`` gives a single program, and since
it runs only once, LLVM's expensive optimisation passes are switched off for it
(compile ~8 s instead of ~45 s; the values are identical).
"""

from __future__ import annotations

import jax
from flax import nnx

#: XLA CPU options for run-once programs: compile fast, run slower (irrelevant here).
FAST_COMPILE_OPTIONS = {
    "xla_backend_optimization_level": 0,
    "xla_llvm_disable_expensive_passes": True,
}


def init_module(build, *, fast_compile: bool = True):
    """``build()`` (an NNX constructor closure) run inside one compiled program.

    Args:
      build: zero-argument callable returning an ``nnx.Module`` (it creates its own Rngs).
      fast_compile: compile with :data:`FAST_COMPILE_OPTIONS` (CPU backend only).

    Returns:
      The module, with the same parameters the eager call would give.
    """
    graphdef, _ = nnx.split(nnx.eval_shape(build))
    lowered = jax.jit(lambda: nnx.state(build())).lower()
    options = FAST_COMPILE_OPTIONS if fast_compile and jax.default_backend() == "cpu" else None
    state = lowered.compile(compiler_options=options)()
    return nnx.merge(graphdef, state)


def init_model(config, seed: int = 0):
    """``ed_jax.models.DepthModel(config, rngs=nnx.Rngs(seed))`` via :func:`init_module`."""
    from ed_jax.models import DepthModel

    return init_module(lambda: DepthModel(config, rngs=nnx.Rngs(seed)))
