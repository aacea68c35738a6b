"""What a run needs from a data set: training batches, evaluation, a version.

Training takes its data source as an argument, so the library never imports a data set:
`data_pipelines.sources.open_source(config)` builds the source of an `ExperimentConfig`
(the built-in synthetic roads or a prepared KITTI Eigen TFDS data set), and any object with
these members can stand in (a user's own data set, a test's stand-in).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Protocol

import numpy as np


class TrainBatches(Protocol):
    """An endless iterator of host batches whose position is checkpointed with the state."""

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]: ...

    def __next__(self) -> dict[str, np.ndarray]: ...

    def get_state(self) -> dict: ...

    def set_state(self, state: dict) -> None: ...


class DataSource(Protocol):
    """The data of one experiment.

    Attributes:
      eval_splits: the splits a run is scored on after training, by default.
      version: names the data a run is scored on; recorded in ``final_metrics.json`` so a
        finished run is reused only on data of the same version.
    """

    eval_splits: tuple[str, ...]
    version: str

    def check(self, splits: tuple[str, ...]) -> None:
        """Raises `ed_jax.errors.InputError` before anything is written if a split or a field
        the model reads is missing."""

    def train_batches(
        self, featurizer, *, batch_size: int, shard_index: int, shard_count: int, log: Callable
    ) -> TrainBatches:
        """Batches of ``batch_size`` examples (this process's shard of the global batch) with
        the keys the train steps read: image, depth, embodied_depth (+ text_feature)."""

    def evaluate(
        self, run, state, split: str, featurizer, *, figure_examples: int
    ) -> tuple[dict, dict[str, np.ndarray], np.ndarray]:
        """Scores ``state`` on ``split`` with the data set's protocol.

        Returns:
          (result: {"protocol", "num_images", "metrics", ...}, the first ``figure_examples``
          inputs {image, depth, embodied_depth (+ text_feature)} [k, h, w(, 3)], their
          predictions [k, h, w] metres).
        """
