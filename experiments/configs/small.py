"""Preset ``small``: the CPU demo on the built-in synthetic roads.

96×320 synthetic roads (400 training and 64 evaluation examples per split), the ``small``
model, the frozen ``tiny`` text encoder, 300 steps of batch 4 at learning rate 1e-3 → 5e-5:
the budget in which the full model and the image-only baseline (paper Table 6 rows 5 and 1)
both train in about ten minutes on 2 CPU cores.

Run::

    python -m experiments.demo                 # or `make demo`: rows 5 and 1, side by side
    python -m experiments.train --config small --workdir runs/small
    python -m experiments.ablation --config small --workdir runs/demo      # Table 6 rows 1-5
    python -m experiments.sweep --config small --sweep learning_rate --workdir runs/sweep_lr

Expected result: the demo table in README.md (noted in commit 66c55f2; training is
deterministic on the CPU): ``test`` abs_rel 0.1203 for the full model (row 5) and 0.2430 for
the image-only baseline (row 1), ratio 0.495 (the paper's on KITTI: 0.0251 / 0.050 = 0.502);
``test_shifted`` 0.1794 and 0.3976. How the budget, rate and p_text were chosen, and what
the other settings scored: docs/results.md.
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
        # A 300-step run needs a far larger rate than the paper's 3e-5; 1e-3 was the best
        # of the rates tried at this budget for both rows (docs/results.md).
        optimizer=OptimizerConfig(learning_rate=1e-3, end_learning_rate=5e-5),
        # Batch 4 × 300 steps scored better than batch 8 × 150 in less time (docs/results.md).
        batch_size=4,
        # The step budget is what fits the 10-minute demo on 2 cores (rows 1 and 5 trained
        # side by side, see experiments.demo); see docs/results.md.
        total_steps=300,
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
