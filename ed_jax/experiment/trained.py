"""A trained run read back from its work directory: its config, its checkpoint, its scores."""

from __future__ import annotations

import pathlib

from ed_jax.errors import InputError, read_json_file
from ed_jax.experiment.config import ExperimentConfig, config_from_dict
from ed_jax.experiment.data_source import DataSource
from ed_jax.experiment.run import Run, enable_compilation_cache
from ed_jax.text.featurizer import make_featurizer


def read_run_config(workdir) -> ExperimentConfig:
    """The ``ExperimentConfig`` of a training workdir (its ``config.json``)."""
    config_path = pathlib.Path(workdir) / "config.json"
    if not config_path.is_file():
        raise InputError(f"{config_path} not found: is {str(workdir)!r} a training workdir?")
    data = read_json_file(config_path, what="run config")  # its errors name the file
    try:
        return config_from_dict(data)
    except InputError as error:
        raise InputError(f"run config {str(config_path)!r}: {error}") from None


def load_trained(workdir) -> tuple[Run, object, ExperimentConfig]:
    """(Run, restored state, config) of the newest checkpoint in ``workdir``."""
    workdir = pathlib.Path(workdir)
    config = read_run_config(workdir)
    enable_compilation_cache()
    run = Run(config)
    checkpointer = run.checkpointer(workdir)
    try:
        if checkpointer.latest_step() is None:
            raise InputError(f"no checkpoint in {str(workdir / 'checkpoints')!r}")
        restored = checkpointer.restore(run.state)
    finally:
        checkpointer.close()
    return run, restored.state, config


def evaluate_workdir(workdir, source: DataSource, split: str = "test") -> dict:
    """Metrics of the newest checkpoint of ``workdir`` on ``split`` of ``source``.

    Args:
      workdir: a training run directory (``config.json`` and ``checkpoints/``).
      source: the run's data (``data_pipelines.sources.open_source(read_run_config(workdir))``).
      split: a split of ``source`` (checked before the checkpoint is restored).

    Returns:
      The source's result (protocol, num_images, metrics, ...) plus "split", "step" and
      "workdir".
    """
    source.check((split,))
    run, state, config = load_trained(workdir)
    result, _, _ = source.evaluate(run, state, split, make_featurizer(config), figure_examples=0)
    result["split"] = split
    result["step"] = int(state.step)
    result["workdir"] = str(workdir)
    return result
