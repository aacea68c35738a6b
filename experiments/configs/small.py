"""Preset ``small``: the CPU demo on the built-in synthetic roads.

96×320 synthetic roads (400 training and 64 evaluation examples per split), the ``small``
model, the frozen ``tiny`` text encoder, 1000 steps of batch 4 at learning rate 1e-3 → 5e-5:
the budget in which the full model and the image-only baseline (paper Table 6 rows 5 and 1)
both train in under ten minutes on 2 CPU cores.

Run::

    python -m experiments.demo                 # or `make demo`: rows 5 and 1, side by side
    python -m experiments.train --config small --workdir runs/small
    python -m experiments.ablation --config small --workdir runs/demo      # Table 6 rows 1-5
    python -m experiments.sweep --config small --sweep learning_rate --workdir runs/sweep_lr

Expected result: the demo table in README.md (seed 0, ``make demo``): ``test`` abs_rel 0.1809
for the full model (row 5), 0.1916 for the image-only baseline (row 1) and 0.2971 for the
embodied prior alone; ``test_shifted`` 0.4661, 0.3901 and 0.7740. Training is deterministic on
one machine; another CPU can round differently. How the budget, rate and p_text were chosen,
and what the other settings scored: docs/results.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from ed_jax.experiment.config import DataConfig, ExperimentConfig
from ed_jax.models import model_config
from ed_jax.train.train_state import OptimizerConfig
from experiments.configs import sweeps


def get_config() -> ExperimentConfig:
    """The ``small`` preset."""
    return ExperimentConfig(
        name="small",
        model=model_config("small"),
        data=DataConfig(num_train=400, num_eval=64),
        # A run of a few hundred steps needs a far larger rate than the paper's 3e-5; 1e-3 was
        # the best of the rates tried at 300 steps for both rows (docs/results.md).
        optimizer=OptimizerConfig(learning_rate=1e-3, end_learning_rate=5e-5),
        # Batch 4 × 300 steps scored better than batch 8 × 150 in less time (docs/results.md).
        batch_size=4,
        # The step budget is what fits the 10-minute demo on 2 cores (rows 1 and 5 trained
        # side by side, see experiments.demo). Row 5 on val (data version 4, seeds 0-2):
        # abs_rel 0.1968 ± 0.0030 at 600 steps, 0.1856 ± 0.0018 at 1000, lower on every
        # seed; rows 1 and 5 side by side took 363 s and 396 s at 1000 steps once the
        # faster steps of issue 20 landed (docs/results.md, thirteenth session).
        total_steps=1000,
        # WorDepth's training-script default (alter_prob), and better than 0.5 in a short run
        # (docs/results.md).
        p_text=0.1,
        log_every=10,
        checkpoint_every=100,
    )


def learning_rate() -> Iterator[dict]:
    """3e-4, 1e-3 and 2e-3 (0.3x, 1x, 2x the preset's rate), the end rate a tenth of each.

    These points, and their end rate of a tenth (not the preset's 1/20), are kept as they
    were when the sweep was written, so tables of earlier sweeps stay comparable.
    """
    yield from sweeps.learning_rates((lr, lr / 10) for lr in (3e-4, 1e-3, 2e-3))


SWEEPS: dict[str, Callable[[], Iterator[dict]]] = sweeps.preset_sweeps(learning_rate)
