"""One experiment run: build the model and train steps, train or resume, evaluate, draw figures.

``run_experiment(config, workdir, source)`` trains ``config`` on a data source
(:class:`ed_jax.experiment.data_source.DataSource`; ``data_pipelines.sources.open_source``
builds the configured one) in the work directory, which receives ``config.json``,
``metrics.jsonl``, TensorBoard event files (``tensorboard/``), orbax checkpoints
(``checkpoints/``), the final evaluation (``final_metrics.json``) and figures (``figures/``).
Rerunning on a directory that holds a checkpoint resumes exactly where it stopped; on a
finished run (trained to ``total_steps`` and evaluated on data of the same version) it
reuses ``final_metrics.json`` and does nothing else (``reuse_finished=False`` scores again).

Multi-host: ``config.distributed=True`` on every host (see ``ed_jax.train.sharding``); all
processes train together and write one checkpoint; process 0 alone evaluates and writes
``metrics.jsonl``, ``final_metrics.json`` and the figures (the others return without scores).
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import time

import jax
import numpy as np

from ed_jax.atomic_file import atomic_file
from ed_jax.cache import default_cache_dir
from ed_jax.errors import InputError, output_directory, read_json_file
from ed_jax.eval import protocols
from ed_jax.eval.figures import save_result_figure
from ed_jax.eval.inference import Predictor, has_text
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.experiment.config import ExperimentConfig, config_from_dict, to_dict
from ed_jax.experiment.data_source import DataSource
from ed_jax.text.featurizer import check_text_weights, make_featurizer
from ed_jax.train import schedules, sharding, steps, train_state
from ed_jax.train.checkpoints import Checkpointer
from ed_jax.train.loop import train_loop
from ed_jax.train.model_init import init_model
from ed_jax.train.step_choice import StepChooser

#: Environment variable that turns the persistent compilation cache off ("0").
COMPILATION_CACHE_ENV = "ED_JAX_COMPILATION_CACHE"


def enable_compilation_cache(cache_dir: pathlib.Path | None = None) -> None:
    """Persistent XLA cache so reruns (resume, evaluate, sweeps) skip recompiling.

    Programs that took at least 1 s to compile are stored under ``cache_dir`` (default
    ``default_cache_dir() / "xla"``) and loaded instead of compiled by any later process.
    ``ED_JAX_COMPILATION_CACHE=0`` turns the cache off (every process compiles afresh).
    """
    from jax.experimental.compilation_cache import compilation_cache

    if os.environ.get(COMPILATION_CACHE_ENV, "1").strip() == "0":
        jax.config.update("jax_enable_compilation_cache", False)
        compilation_cache.reset_cache()  # jax decides once per process whether to use it
        return
    path = str(cache_dir or default_cache_dir() / "xla")
    changed = (
        jax.config.jax_compilation_cache_dir != path or not jax.config.jax_enable_compilation_cache
    )
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if changed:
        # jax opens its cache at the first compilation and keeps it: a later directory
        # (another run's, a test's) takes effect only once the open one is let go.
        compilation_cache.reset_cache()


class Run:
    """Model, state and step functions of one configuration (shared by train and evaluate)."""

    def __init__(self, config: ExperimentConfig):
        self.config = config
        n_devices = config.num_devices or jax.device_count()
        if jax.process_count() > 1 and n_devices != jax.device_count():
            raise InputError(
                f"num_devices must be 0 (all {jax.device_count()} devices of the "
                f"{jax.process_count()} processes) in a multi-host run, got {config.num_devices}"
            )
        if config.batch_size % n_devices:
            raise InputError(
                f"batch_size {config.batch_size} must be divisible by the {n_devices} devices"
            )
        self.mesh = sharding.make_data_mesh(n_devices) if n_devices > 1 else None
        model = init_model(config.model, config.seed)
        self.optimizer = train_state.make_optimizer(config.optimizer)
        self.graphdef, self.state = train_state.create_train_state(
            model, self.optimizer, jax.random.key(config.seed)
        )
        lr = functools.partial(
            schedules.polynomial_lr,
            init_lr=config.optimizer.learning_rate,
            end_lr=config.optimizer.end_learning_rate,
            total_steps=config.total_steps,
            power=config.optimizer.power,
        )
        self.steps = steps.make_train_steps(
            self.graphdef,
            self.optimizer,
            loss_config=config.loss,
            learning_rate=lr,
            max_grad_norm=config.optimizer.max_grad_norm,
            mesh=self.mesh,
            freeze_unread_on_text_steps=config.optimizer.freeze_unread_on_text_steps,
        )
        self._predictors = {}

    def predictor(self, batch_size: int):
        """The run's :class:`~ed_jax.eval.inference.Predictor` for ``batch_size``.

        One per batch size and run, so every split and figure reuses its compiled programs
        (a fresh Predictor would trace and compile them again: ~10 s per program on 2 cores).
        """
        if batch_size not in self._predictors:
            self._predictors[batch_size] = Predictor(self.graphdef, batch_size=batch_size)
        return self._predictors[batch_size]

    def checkpointer(self, workdir: pathlib.Path):
        return Checkpointer(
            workdir / "checkpoints", save_interval_steps=self.config.checkpoint_every
        )


def evaluate_arrays(run: Run, state, arrays: dict) -> tuple[dict, np.ndarray]:
    """(metrics dict with protocol and count, predictions [N, H, W])."""
    protocol = protocols.get_protocol(run.config.data.eval_protocol)
    predictor = run.predictor(min(8, len(arrays["image"])))
    preds = predictor.image_depth(state, arrays)
    averager = protocols.evaluate_batch(protocol, preds, arrays["depth"])
    result = {
        "protocol": protocol.describe(),
        "num_images": averager.count,
        "metrics": averager.result(),
    }
    return result, preds


def write_figure(run: Run, state, arrays: dict, preds: np.ndarray, path: pathlib.Path, title: str):
    k = min(run.config.figure_examples, len(arrays["image"]))
    sub = {key: value[:k] for key, value in arrays.items()}
    predictor = run.predictor(k)
    key = jax.random.key(run.config.seed + 1)
    text_depth = None
    if has_text(state):
        text_depth = predictor.text_depth(
            state, sub["text_feature"], key, sub.get("embodied_depth")
        )
    _, std = predictor.uncertainty(state, sub, key, run.config.uncertainty_samples)
    return save_result_figure(
        path,
        images=sub["image"],
        predictions=preds[:k],
        ground_truth=sub["depth"],
        embodied_depth=sub["embodied_depth"] if run.config.model.use_esd else None,
        text_depth=text_depth,
        uncertainty=std,
        max_depth=run.config.model.max_depth,
        title=title,
    )


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted paths of the values that differ between two nested config dicts."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(prefix + key)
    return out


def write_config_file(workdir: pathlib.Path, config_dict: dict) -> None:
    """Writes ``workdir/config.json``; ValueError if the directory holds another run."""
    path = workdir / "config.json"
    if path.exists() and (workdir / "checkpoints").exists():
        old = read_json_file(path, what="run config")
        if old != config_dict:
            # Written by an earlier version, the file lacks the settings added since; they
            # take their defaults (the behaviour of that version), so compare what the file
            # means, not its spelling.
            try:
                old = to_dict(config_from_dict(old))
            except ValueError as error:
                raise InputError(
                    f"workdir {str(workdir)!r}: its config.json cannot be read by this version "
                    f"({error}); use a new --workdir"
                ) from None
            changed = _differences(old, config_dict)
            if changed:
                raise InputError(
                    f"workdir {str(workdir)!r} holds a run with another configuration "
                    f"(differs in {changed}); use a new --workdir or delete it"
                )
    # Whole or not at all: a kill mid-write must not leave a truncated config.json, which
    # would stop the run from ever resuming.
    with atomic_file(path) as file:
        file.write((json.dumps(config_dict, indent=2) + "\n").encode("utf-8"))


def finished_result(
    workdir: pathlib.Path, config_dict: dict, eval_splits, figures: bool, data: str
):
    """The ``final_metrics.json`` of a run of ``config_dict`` that already trained to its last
    step and scored ``eval_splits`` on data of version ``data`` (with their figures when
    ``figures``), else None.

    Rerunning a finished run then costs nothing: restoring the state, re-evaluating and
    redrawing took about a minute per ``small`` run and gives the same numbers (training and
    evaluation are deterministic). Rebuilt data (a new version) is scored again;
    ``--reevaluate`` or ``experiments.evaluate`` re-score on demand (after a code change).
    """
    path = workdir / "final_metrics.json"
    try:
        out = json.loads(path.read_text())
    except (OSError, ValueError):  # none yet, or unreadable: evaluate again
        return None
    if not isinstance(out, dict) or out.get("config") != config_dict:
        return None
    if out.get("data_version") != data:
        return None
    total_steps = config_dict["total_steps"]
    for split in eval_splits:
        if not isinstance(out.get(split), dict) or out[split].get("step") != total_steps:
            return None
    drawn = [workdir / "figures" / f"{split}.png" for split in eval_splits]
    if figures and not all(path.is_file() for path in drawn):
        return None
    # Paths as this call names the directory (it may have been moved, or named relatively).
    out["figures"] = [str(path) for path in drawn] if figures else []
    return out


def run_experiment(
    config: ExperimentConfig,
    workdir,
    source: DataSource,
    *,
    eval_splits=None,
    progress: bool = True,
    figures: bool = True,
    reuse_finished: bool = True,
    log=print,
) -> dict:
    """Trains (or resumes) ``config`` on ``source`` in ``workdir``, then evaluates and draws.

    Args:
      config: the run.
      workdir: run directory (resumed when it holds a checkpoint).
      source: the data (``data_pipelines.sources.open_source(config)`` for the configured one).
      eval_splits: splits evaluated after training (None: ``source.eval_splits``, i.e.
        test and test_shifted on synthetic roads, test on KITTI).
      progress: tqdm bar.
      figures: draw one figure per evaluated split.
      reuse_finished: return the stored results of a finished run (see
        :func:`finished_result`) instead of restoring it and scoring it again.
      log: where progress lines go.

    Returns:
      {"config": ..., "train": loop summary, "<split>": metrics result per split,
      "figures": [paths], "seconds": wall time}.
    """
    began = time.perf_counter()
    eval_splits = source.eval_splits if eval_splits is None else tuple(eval_splits)
    # Every data problem (split names, a missing field, an unbuilt data set) is found before
    # the text encoder is built and anything is written.
    check_text_weights(config)  # a pre-trained text encoder left random is refused
    source.check(("train", *eval_splits))
    workdir = output_directory(workdir, what="workdir")
    config_dict = to_dict(config)
    write_config_file(workdir, config_dict)
    data = source.version
    # Every host of a multi-host run must take the same path; they would need to agree on
    # what each sees in its work directory, so such runs always go the full way.
    finished = (
        finished_result(workdir, config_dict, eval_splits, figures, data)
        if reuse_finished and not config.distributed
        else None
    )
    if finished is not None:
        log(
            f"{workdir}: finished at step {config.total_steps}; its final_metrics.json is reused "
            "(experiments.train --reevaluate scores it again)"
        )
        return finished
    if config.distributed:
        sharding.initialize_distributed()
    enable_compilation_cache()

    featurizer = make_featurizer(config)
    processes = jax.process_count()
    if config.batch_size % processes:
        raise InputError(
            f"batch_size {config.batch_size} must be divisible by the {processes} processes"
        )
    # Each process reads its own shard; the loop assembles the global batch from them.
    batches = source.train_batches(
        featurizer,
        batch_size=config.batch_size // processes,
        shard_index=jax.process_index(),
        shard_count=processes,
        log=log,
    )
    run = Run(config)
    # Before the first collective (orbax's, when it opens the checkpoint folder).
    sharding.wait_for_all_processes("ed_jax:train_start")
    checkpointer = run.checkpointer(workdir)
    try:
        state, summary = train_loop(
            state=run.state,
            steps=run.steps,
            batches=batches,
            chooser=StepChooser(config.seed, config.effective_p_text),
            checkpointer=checkpointer,
            total_steps=config.total_steps,
            config=config_dict,
            workdir=workdir,
            mesh=run.mesh,
            log_every=config.log_every,
            progress=progress,
        )
    finally:
        checkpointer.close()
    # Multi-host: the state is replicated over every process's devices; process 0 scores its
    # copy alone and writes the results, the others are done.
    state = sharding.local_replica(state)
    primary = jax.process_index() == 0
    if not primary:
        eval_splits = ()
    out = {"config": config_dict, "data_version": data, "train": summary, "figures": []}
    for split in eval_splits:
        result, arrays, preds = source.evaluate(
            run, state, split, featurizer, figure_examples=config.figure_examples if figures else 0
        )
        result["split"] = split
        result["step"] = int(jax.device_get(state.step))
        out[split] = result
        with (workdir / "metrics.jsonl").open("a") as f:
            row = {
                "step": result["step"],
                **{f"{split}/{k}": v for k, v in result["metrics"].items()},
            }
            f.write(json.dumps(row) + "\n")
        if figures:
            path = write_figure(
                run,
                state,
                arrays,
                preds,
                workdir / "figures" / f"{split}.png",
                title=f"{config.name} — {split} (step {result['step']})",
            )
            out["figures"].append(str(path))
    out["seconds"] = time.perf_counter() - began
    if primary:
        # Written whole or not at all: a kill here must not leave a truncated file behind.
        with atomic_file(workdir / "final_metrics.json") as file:
            file.write((json.dumps(out, indent=2) + "\n").encode())
    return out


def format_metrics_table(rows: list[tuple[str, dict]]) -> str:
    """Markdown table of (label, metrics) rows in the order of published tables."""
    head = "| run | " + " | ".join(METRIC_NAMES) + " |"
    sep = "|---|" + "---|" * len(METRIC_NAMES)
    lines = [head, sep]
    for label, metrics in rows:
        lines.append(f"| {label} | " + " | ".join(f"{metrics[m]:.4f}" for m in METRIC_NAMES) + " |")
    return "\n".join(lines)
