"""The data source of an experiment config: what `ed_jax.experiment.run_experiment` trains on."""

from __future__ import annotations

from data_pipelines.kitti.source import KittiSource
from data_pipelines.synthetic.source import SyntheticSource
from ed_jax.errors import InputError
from ed_jax.experiment.config import ExperimentConfig
from ed_jax.experiment.data_source import DataSource

#: ``data.dataset`` → source class.
SOURCES = {"synthetic_roads": SyntheticSource, "kitti_eigen": KittiSource}


def open_source(config: ExperimentConfig) -> DataSource:
    """The source of ``config.data.dataset`` (nothing is read until it is used)."""
    if config.data.dataset not in SOURCES:
        raise InputError(
            f"data.dataset must be one of {sorted(SOURCES)}, got {config.data.dataset!r}"
        )
    return SOURCES[config.data.dataset](config)
