"""A trained run read back from its work directory: its config, its checkpoint, its scores."""

from __future__ import annotations

import pathlib

import jax
import numpy as np

from ed_jax.errors import InputError, read_json_file
from ed_jax.eval.inference import has_text
from ed_jax.eval.protocols import evaluate_batch, get_protocol
from ed_jax.eval.sparsification import protocol_sparsification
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
      "workdir"; where the split's ground truth is at the model's size (the synthetic roads),
      also :func:`uncertainty_and_text_scores`.
    """
    source.check((split,))
    run, state, config = load_trained(workdir)
    result, arrays, preds = source.evaluate(
        run, state, split, make_featurizer(config), figure_examples=0
    )
    if np.shape(arrays.get("depth")) == np.shape(preds):  # ground truth at the model's size
        result.update(uncertainty_and_text_scores(run, state, arrays, preds))
    result["split"] = split
    result["step"] = int(state.step)
    result["workdir"] = str(workdir)
    return result


def uncertainty_and_text_scores(run: Run, state, arrays: dict, preds: np.ndarray) -> dict:
    """How good the uncertainty map is, and what the text alone says, on one split.

    Args:
      run, state: the trained run.
      arrays: the split's model inputs and ``depth`` ground truth [N, H, W] at the model's size.
      preds: [N, H, W] the image branch's depth (metres).

    Returns:
      ``"uncertainty"``: AUSE and AURG of the latent-sample std (``config.uncertainty_samples``
      samples, key ``seed + 1`` as in the figures) for abs_rel and rmse
      (``ed_jax.eval.sparsification``); and, for models with a text VAE, ``"text_branch"``:
      the metrics of the depth decoded from the text's posterior mean alone (z = mu), and
      ``"text_swapped"``: the image branch's metrics when every example reads the text
      feature of the next example of the split (a cyclic shift by one). Close to
      ``metrics``, it says the image branch barely reads its sentences. And
      ``"text_branch_swapped"``: the text branch decoded from the next example's sentences;
      set against ``"text_branch"`` (the same images, their own sentences) it measures how
      much the sentences tell about their own image (equal: nothing).
    """
    config = run.config
    protocol = get_protocol(config.data.eval_protocol)
    predictor = run.predictor(min(8, len(arrays["image"])))
    key = jax.random.key(config.seed + 1)
    _, std = predictor.uncertainty(state, arrays, key, config.uncertainty_samples)
    out = {
        "uncertainty": protocol_sparsification(
            protocol, preds, std, arrays["depth"], with_curves=False
        )
    }
    if has_text(state):
        text_depth = predictor.text_depth(
            state, arrays["text_feature"], None, arrays.get("embodied_depth")
        )
        out["text_branch"] = evaluate_batch(protocol, text_depth, arrays["depth"]).result()
        if len(arrays["text_feature"]) > 1:
            # Another example's sentences, still from the same distribution (a zero or random
            # feature would measure a feature the model never saw instead).
            other_text = np.roll(arrays["text_feature"], 1, axis=0)
            swapped_depth = predictor.image_depth(state, dict(arrays, text_feature=other_text))
            out["text_swapped"] = evaluate_batch(protocol, swapped_depth, arrays["depth"]).result()
            other_text_depth = predictor.text_depth(
                state, other_text, None, arrays.get("embodied_depth")
            )
            out["text_branch_swapped"] = evaluate_batch(
                protocol, other_text_depth, arrays["depth"]
            ).result()
    return out
