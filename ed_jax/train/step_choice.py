"""Host-side choice between the text step and the image step, with checkpointable state.

A seeded NumPy generator draws once per global step: "text" with probability
``p_text``, otherwise "image". Its bit-generator state is JSON-serialisable and
saved with every checkpoint, so a resumed run draws exactly the same sequence.
"""

from __future__ import annotations

import numpy as np

from ed_jax.errors import InputError


class StepChooser:
    """Seeded Bernoulli(p_text) draws of the step kind.

    Args:
      seed: generator seed.
      p_text: probability of a text step in [0, 1] (WorDepth code 0.5 default here; the
        paper reportedly 0.01). 0 gives image steps only (models without a text VAE).
    """

    def __init__(self, seed: int, p_text: float):
        if not 0.0 <= p_text <= 1.0:
            raise InputError(f"p_text must be in [0, 1], got {p_text}")
        self.p_text = float(p_text)
        self._rng = np.random.Generator(np.random.PCG64(seed))

    def choose(self) -> str:
        """Next step kind; always advances the generator by one draw."""
        return "text" if self._rng.random() < self.p_text else "image"

    def get_state(self) -> dict:
        """JSON-ready state (PCG64 state dict with Python ints)."""
        return {"p_text": self.p_text, "bit_generator": self._rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        """Restores a state from :meth:`get_state`."""
        self.p_text = float(state["p_text"])
        self._rng.bit_generator.state = state["bit_generator"]
