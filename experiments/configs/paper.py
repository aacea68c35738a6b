"""Preset ``paper``: the published setting on KITTI Eigen.

KITTI Eigen split at the 352×1216 KB crop, the ``paper`` model (d = 128), the CLIP RN50
text encoder, WorDepth's / the paper's optimiser (Adam 3e-5 → 1e-5, polynomial power 0.9,
gradient-norm clip 1.0) and loss (max depth 80 m), batch 4 for 50 epochs, scored on
``test`` with the ``kitti_eigen_garg_full`` protocol.

Run (after preparing the ``kitti_eigen`` TFDS data set from the manual download, see
README.md, "Data")::

    python -m experiments.train --config paper --workdir runs/kitti \
        --set data.data_dir=/data/tfds --set text.weights=PATH      # CLIP RN50 weights
    python -m experiments.evaluate --workdir runs/kitti --out runs/kitti/test.json
    python -m experiments.sweep --config paper --sweep learning_rate --workdir runs/kitti_lr

Expected result: the paper's KITTI Table 6 row 5, abs_rel 0.0251 (row 1, image only:
0.050). Not reproduced here: KITTI cannot be downloaded on these machines, and a run of
this preset is ~290,000 steps at full resolution.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

from ed_jax.experiment.config import DataConfig, ExperimentConfig
from ed_jax.models import model_config
from ed_jax.text import TextEncoderSettings
from ed_jax.train.losses import LossConfig
from ed_jax.train.train_state import OptimizerConfig
from experiments.configs import sweeps

# WorDepth's schedule: 50 epochs at batch 4 of the 23,158 Eigen training frames (see
# docs/results.md, "paper preset").
_STEPS_PER_EPOCH = 5790


def get_config() -> ExperimentConfig:
    """The ``paper`` preset."""
    return ExperimentConfig(
        name="paper",
        model=model_config("paper"),
        data=DataConfig(dataset="kitti_eigen", eval_protocol="kitti_eigen_garg_full"),
        text=TextEncoderSettings(preset="rn50"),
        optimizer=OptimizerConfig(learning_rate=3e-5, end_learning_rate=1e-5, power=0.9),
        loss=LossConfig(max_depth=80.0),
        batch_size=4,
        total_steps=50 * _STEPS_PER_EPOCH,
        log_every=100,
        checkpoint_every=5000,
    )


def learning_rate() -> Iterator[dict]:
    """0.5x, 1x and 2x the paper's 3e-5 → 1e-5 (1.5e-5, 3e-5, 6e-5), the end rate with it."""
    yield from sweeps.scaled_learning_rates(get_config().optimizer)


SWEEPS: dict[str, Callable[[], Iterator[dict]]] = {
    "ablation": sweeps.ablation,
    "p_text": sweeps.p_text,
    "learning_rate": learning_rate,
    "silog_form": sweeps.silog_form,
    "kl_weight": sweeps.kl_weight,
}
