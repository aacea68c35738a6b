"""Preset ``paper``: the published setting on KITTI Eigen.

KITTI Eigen split at the 352×1216 KB crop, the ``paper`` model (d = 128), the CLIP RN50
text encoder, scored on ``test`` with the ``kitti_eigen_garg_full`` protocol. The paper
states none of its optimisation settings ("Following WorDepth, we use an alternating
optimization scheme", §4.2), so they are WorDepth's KITTI ones: its
``configs/arguments_train_kittieigen.txt`` (Adonis-galaxy/WorDepth) and what its
``src/train.py`` does with them; each value below says which.

Run (after preparing the ``kitti_eigen`` TFDS data set from the manual download, see
README.md, "Data")::

    python -m experiments.train --config paper --workdir runs/kitti \
        --set data.data_dir=/data/tfds --set text.weights=PATH \
        --set text.tokenizer=PATH/bpe_simple_vocab_16e6.txt.gz      # CLIP RN50 + its vocabulary
    python -m experiments.evaluate --workdir runs/kitti --out runs/kitti/test.json
    python -m experiments.sweep --config paper --sweep learning_rate --workdir runs/kitti_lr

``text.weights`` is required for the rows with text (Table 6 rows 4 and 5): without it the
run stops before training rather than use a random RN50 (``text.weights=random`` asks for one
on purpose). The vocabulary must be CLIP's; it may be left out when
``bpe_simple_vocab_16e6.txt.gz`` lies beside the weights or ``$ED_JAX_CLIP_TOKENIZER`` names it
(docs/language.md, "Vocabulary and weights").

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

# WorDepth's schedule: --num_epochs 50 at --batch_size 3 over the 23,158 Eigen training
# frames; train.py takes steps_per_epoch = len(dataloader) = ceil(23158 / 3) (the loader keeps
# the last, partial batch).
_BATCH_SIZE = 3
_STEPS_PER_EPOCH = -(-23158 // _BATCH_SIZE)  # 7720


def get_config() -> ExperimentConfig:
    """The ``paper`` preset."""
    return ExperimentConfig(
        name="paper",
        model=model_config("paper"),
        data=DataConfig(dataset="kitti_eigen", eval_protocol="kitti_eigen_garg_full"),
        text=TextEncoderSettings(preset="rn50"),
        optimizer=OptimizerConfig(
            # --learning_rate 3e-5, --end_learning_rate 1e-5; train.py's polynomial decay
            # (1 - step / total) ** 0.9 on the global step.
            learning_rate=3e-5,
            end_learning_rate=1e-5,
            power=0.9,
            # train.py builds torch.optim.Adam(params, lr, weight_decay) and never passes the
            # parsed --adam_eps (1e-3 in the config): PyTorch's default eps 1e-8 is what ran.
            eps=1e-8,
            weight_decay=0.0,  # --weight_decay 0.0
            max_grad_norm=1.0,  # train.py: clip_grad_norm_(model.parameters(), 1.0)
        ),
        loss=LossConfig(max_depth=80.0),  # --max_depth 80; --weight_kld 1e-3 is LossConfig's
        batch_size=_BATCH_SIZE,  # --batch_size 3
        p_text=0.01,  # --alter_prob 0.01 (train.py's default is 0.1)
        total_steps=50 * _STEPS_PER_EPOCH,  # --num_epochs 50
        log_every=100,
        checkpoint_every=5000,
    )


def learning_rate() -> Iterator[dict]:
    """0.5x, 1x and 2x the paper's 3e-5 → 1e-5 (1.5e-5, 3e-5, 6e-5), the end rate with it."""
    yield from sweeps.scaled_learning_rates(get_config().optimizer)


SWEEPS: dict[str, Callable[[], Iterator[dict]]] = sweeps.preset_sweeps(learning_rate)
