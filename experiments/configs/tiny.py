"""Preset ``tiny``: the configuration of the tests.

32×64 synthetic roads (8 training and 4 evaluation examples), the ``tiny`` model and text
encoder, 4 steps of batch 4: small enough that a test trains, checkpoints, resumes and
evaluates a run in seconds on 2 cores.

Run::

    python -m experiments.train --config tiny --workdir runs/tiny
    python -m experiments.sweep --config tiny --sweep p_text,silog_form --workdir runs/sweep_tiny

Expected result: tests only, a few steps, no meaningful accuracy. The tests check that the
pieces fit together (shapes, files, resume, tables), not the metrics' values.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from ed_jax.experiment.config import DataConfig, ExperimentConfig
from ed_jax.models import model_config
from ed_jax.train.train_state import OptimizerConfig
from experiments.configs import sweeps


def get_config() -> ExperimentConfig:
    """The ``tiny`` preset."""
    return ExperimentConfig(
        name="tiny",
        model=model_config("tiny"),
        data=DataConfig(num_train=8, num_eval=4),
        optimizer=OptimizerConfig(learning_rate=1e-3, end_learning_rate=1e-4),
        batch_size=4,
        total_steps=4,
        log_every=1,
        checkpoint_every=2,
        figure_examples=1,
        uncertainty_samples=2,
    )


def learning_rate() -> Iterator[dict]:
    """0.5x, 1x and 2x the preset's rate (1e-3 → 1e-4), the end rate scaled with it."""
    yield from sweeps.scaled_learning_rates(get_config().optimizer)


SWEEPS: dict[str, Callable[[], Iterator[dict]]] = sweeps.preset_sweeps(learning_rate)
