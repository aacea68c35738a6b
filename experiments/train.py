"""Train one configuration: ``python -m experiments.train --config NAME --workdir DIR [--set k=v]``.

Data: ``data.dataset=synthetic_roads`` (built in, rendered into memory once and cached) or
``kitti_eigen`` (a prepared TFDS data set, ``data.data_dir`` / ``data.tfds_config``, streamed
through the grain input pipeline; evaluated on its ``test`` split with ``data.eval_protocol``).

The work directory receives ``config.json``, ``metrics.jsonl``, TensorBoard event files
(``tensorboard/``), orbax checkpoints (``checkpoints/``), the final evaluation
(``final_metrics.json``) and figures (``figures/``). Rerunning the same command on a
directory that holds a checkpoint resumes exactly where it stopped; on a finished run (trained to
``total_steps`` and evaluated on data of the same version) it reuses ``final_metrics.json``
and does nothing else (``--reevaluate`` scores it again).

Multi-host: pass ``--set distributed=true`` on every host (see ``ed_jax.train.sharding``).
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import time

import jax
import numpy as np

from ed_jax import cli
from ed_jax.atomic_file import atomic_file
from ed_jax.errors import InputError, output_directory, read_json_file
from experiments.configs import (
    ExperimentConfig,
    config_from_dict,
    get_config,
    parse_assignments,
    to_dict,
)

EVAL_SPLITS = ("test", "test_shifted")
#: Evaluation splits of KITTI Eigen (the builder has train and test only).
KITTI_EVAL_SPLITS = ("test",)


def eval_splits_for(config: ExperimentConfig) -> tuple[str, ...]:
    """The splits a run is evaluated on after training: those its data set has."""
    return KITTI_EVAL_SPLITS if config.data.dataset == "kitti_eigen" else EVAL_SPLITS


def enable_compilation_cache(cache_dir: pathlib.Path | None = None) -> None:
    """Persistent XLA cache so reruns (resume, evaluate, sweeps) skip recompiling."""
    from ed_jax.train.data_sources import default_cache_dir

    path = cache_dir or default_cache_dir() / "xla"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def load_split(config: ExperimentConfig, split: str, featurizer) -> dict:
    """Arrays of ``split`` (with text features when the model uses text)."""
    from ed_jax.train import data_sources

    if config.data.dataset != "synthetic_roads":
        raise InputError(
            f"load_split reads dataset 'synthetic_roads' in memory; {config.data.dataset!r} is "
            "streamed from TFDS (load_kitti, ed_jax.train.kitti_source)"
        )
    n = config.data.num_train if split == "train" else config.data.num_eval
    arrays = data_sources.synthetic_split(
        split,
        n,
        image_size=config.model.image_size,
        seed=config.data.seed,
        cache_dir=config.data.cache_dir or None,
    )
    return data_sources.add_text_features(
        arrays,
        split=split,
        featurizer=featurizer,
        use_caption=config.model.use_td,
        use_depth=config.model.use_dd,
        cache_dir=config.data.cache_dir or None,
    )


def load_kitti(config: ExperimentConfig, split: str, featurizer):
    """``split`` of the configured kitti_eigen data set with its text features (``KittiSplit``)."""
    from ed_jax.train import kitti_source

    return kitti_source.load_kitti_split(
        config.data,
        config.model,
        split,
        featurizer=featurizer,
        cache_dir=config.data.cache_dir or None,
    )


def make_featurizer(config: ExperimentConfig):
    """The frozen text encoder (None for models without text)."""
    from ed_jax.train.data_sources import TextFeaturizer

    return TextFeaturizer(config.text, seed=config.seed) if config.model.uses_text else None


class Run:
    """Model, state and step functions of one configuration (shared by train and evaluate)."""

    def __init__(self, config: ExperimentConfig):
        from ed_jax.train import schedules, sharding, steps, train_state
        from ed_jax.train.model_init import init_model

        self.config = config
        n_devices = config.num_devices or jax.device_count()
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
        )
        self._predictors = {}

    def predictor(self, batch_size: int):
        """The run's :class:`~ed_jax.eval.inference.Predictor` for ``batch_size``.

        One per batch size and run, so every split and figure reuses its compiled programs
        (a fresh Predictor would trace and compile them again: ~10 s per program on 2 cores).
        """
        from ed_jax.eval.inference import Predictor

        if batch_size not in self._predictors:
            self._predictors[batch_size] = Predictor(self.graphdef, batch_size=batch_size)
        return self._predictors[batch_size]

    def checkpointer(self, workdir: pathlib.Path):
        from ed_jax.train.checkpoints import Checkpointer

        return Checkpointer(
            workdir / "checkpoints", save_interval_steps=self.config.checkpoint_every
        )


def evaluate_arrays(run: Run, state, arrays: dict) -> tuple[dict, np.ndarray]:
    """(metrics dict with protocol and count, predictions [N, H, W])."""
    from ed_jax.eval import protocols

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


def evaluate_kitti(run: Run, state, split, *, figure_examples: int = 0):
    """Scores the image branch on a KITTI split with the run's protocol.

    Each scored frame (:func:`ed_jax.train.kitti_source.scored_indices`) is cut to the KB crop
    and resized to ``model.image_size`` as in training; the prediction [h, w] is resized
    bilinearly back to the 352×1216 crop, and the protocol pastes it into the full-resolution
    ground truth (Garg "full" variant) or cuts the ground truth to the crop ("kb" variant).

    Args:
      run, state: the trained run.
      split: a ``KittiSplit`` (:func:`load_kitti`).
      figure_examples: how many of the first scored frames to return for figures.

    Returns:
      (result dict with dataset, protocol, num_images, metrics, ground_truth and input,
      figure arrays {image uint8, depth, embodied_depth [k, h, w] (+ text_feature)},
      figure predictions [k, h, w] metres).
    """
    from ed_jax.eval import crops, protocols
    from ed_jax.eval.metrics import MetricAverager
    from ed_jax.train import kitti_source

    config = run.config
    protocol = protocols.get_protocol(config.data.eval_protocol)
    indices, gt_kind = kitti_source.scored_indices(split)
    if not indices:
        raise InputError(f"{split.name} has no frame with ground truth to score")
    examples = kitti_source.KittiExamples(split, config.model.image_size, full_depth=True)
    batch_size = min(8, len(indices))
    predictor = run.predictor(batch_size)
    keys = ["image", "depth", "embodied_depth"] + (
        ["text_feature"] if config.model.uses_text else []
    )
    averager = MetricAverager()
    figure_arrays: dict[str, list] = {k: [] for k in keys}
    figure_preds = []
    for start in range(0, len(indices), batch_size):
        items = [examples[i] for i in indices[start : start + batch_size]]
        arrays = {k: np.stack([item[k] for item in items]) for k in keys}
        preds = predictor.image_depth(state, arrays)  # [b, h, w] metres
        kb_preds = [protocols.resize_depth(p, *crops.KB_CROP_HW) for p in preds]
        protocols.evaluate_batch(
            protocol, kb_preds, [item["depth_full"] for item in items], averager
        )
        for i in range(min(len(items), figure_examples - len(figure_preds))):
            for k in keys:
                figure_arrays[k].append(arrays[k][i])
            figure_preds.append(preds[i])
    result = {
        "dataset": "kitti_eigen",
        "tfds_split": split.name,
        "protocol": protocol.describe(),
        "num_images": averager.count,
        "metrics": averager.result(),
        "ground_truth": {
            "source": gt_kind,
            "scored": len(indices),
            "not_scored": len(split) - len(indices),
            "resolution": "full (prediction resized to the KB crop, pasted into the frame)",
        },
        "input": {
            "image_size": list(config.model.image_size),
            "crop": "kb (bottom 352 rows, centred 1216 columns)",
            "resize": "none"
            if tuple(config.model.image_size) == crops.KB_CROP_HW
            else "KB crop resized to image_size (cv2.INTER_AREA)",
        },
    }
    if not figure_preds:
        return result, {}, np.zeros((0, *config.model.image_size), np.float32)
    return result, {k: np.stack(v) for k, v in figure_arrays.items()}, np.stack(figure_preds)


def write_figure(run: Run, state, arrays: dict, preds: np.ndarray, path: pathlib.Path, title: str):
    from ed_jax.eval.figures import save_result_figure
    from ed_jax.eval.inference import has_text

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


def _check_config_file(workdir: pathlib.Path, config_dict: dict) -> None:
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


def data_version(config: ExperimentConfig) -> str:
    """Names the version of the data a run is scored on (stored in ``final_metrics.json``)."""
    from ed_jax.train import data_sources

    if config.data.dataset == "kitti_eigen":
        # kitti_source.open_builder reads no other version, so this needs no second look at
        # the data set on disk.
        from data_pipelines.kitti_eigen import KittiEigen

        return f"kitti_eigen/{config.data.tfds_config}:{KittiEigen.VERSION}"
    return f"synthetic_roads:{data_sources.SYNTHETIC_DATA_VERSION}"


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
    *,
    eval_splits=None,
    progress: bool = True,
    figures: bool = True,
    reuse_finished: bool = True,
    log=print,
) -> dict:
    """Trains (or resumes) ``config`` in ``workdir``, then evaluates and draws figures.

    Args:
      config: the run.
      workdir: run directory (resumed when it holds a checkpoint).
      eval_splits: splits evaluated after training (None: :func:`eval_splits_for`, i.e.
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
    from ed_jax.train import sharding
    from ed_jax.train.batches import ArrayBatchIterator
    from ed_jax.train.loop import train_loop
    from ed_jax.train.step_choice import StepChooser

    began = time.perf_counter()
    kitti = config.data.dataset == "kitti_eigen"
    eval_splits = eval_splits_for(config) if eval_splits is None else tuple(eval_splits)
    if kitti:
        from ed_jax.train import kitti_source

        # Every data problem (split names, a missing field, an unbuilt data set) is found
        # before the text encoder is built and anything is written.
        kitti_source.check_dataset(config.data, config.model, ("train", *eval_splits))
    workdir = output_directory(workdir, what="workdir")
    config_dict = to_dict(config)
    _check_config_file(workdir, config_dict)
    data = data_version(config)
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
    t = time.perf_counter()
    if kitti:
        processes = jax.process_count()
        if config.batch_size % processes:
            raise InputError(
                f"batch_size {config.batch_size} must be divisible by the {processes} processes"
            )
        train_split = load_kitti(config, "train", featurizer)
        # Each process reads its own shard; the loop assembles the global batch from them.
        batches = kitti_source.make_train_batches(
            train_split,
            image_size=config.model.image_size,
            batch_size=config.batch_size // processes,
            seed=config.seed,
            shard_index=jax.process_index(),
            shard_count=processes,
        )
        log(
            f"data: {len(train_split)} training examples of {train_split.name} ready in "
            f"{time.perf_counter() - t:.1f} s"
        )
    else:
        train = load_split(config, "train", featurizer)
        log(
            f"data: {len(train['image'])} training examples ready in "
            f"{time.perf_counter() - t:.1f} s"
        )
        keys = ["image", "depth", "embodied_depth"] + (["text_feature"] if featurizer else [])
        batches = ArrayBatchIterator(
            {k: train[k] for k in keys}, config.batch_size, seed=config.seed
        )
    run = Run(config)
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
    out = {"config": config_dict, "data_version": data, "train": summary, "figures": []}
    for split in eval_splits:
        if kitti:
            result, arrays, preds = evaluate_kitti(
                run,
                state,
                load_kitti(config, split, featurizer),
                figure_examples=config.figure_examples if figures else 0,
            )
        else:
            arrays = load_split(config, split, featurizer)
            result, preds = evaluate_arrays(run, state, arrays)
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
    # Written whole or not at all: a kill here must not leave a truncated file behind.
    with atomic_file(workdir / "final_metrics.json") as file:
        file.write((json.dumps(out, indent=2) + "\n").encode())
    return out


def format_metrics_table(rows: list[tuple[str, dict]]) -> str:
    """Markdown table of (label, metrics) rows in the order of published tables."""
    from ed_jax.eval.metrics import METRIC_NAMES

    head = "| run | " + " | ".join(METRIC_NAMES) + " |"
    sep = "|---|" + "---|" * len(METRIC_NAMES)
    lines = [head, sep]
    for label, metrics in rows:
        lines.append(f"| {label} | " + " | ".join(f"{metrics[m]:.4f}" for m in METRIC_NAMES) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="preset: tiny, small or paper")
    parser.add_argument("--workdir", required=True, help="run directory (resumed if it exists)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="dotted override, e.g. --set model.latent_dim=64 (JSON values)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    parser.add_argument(
        "--reevaluate",
        action="store_true",
        help="score a finished run again (default: reuse its final_metrics.json)",
    )
    args = parser.parse_args(argv)
    try:
        config = get_config(args.config, parse_assignments(args.set))
    except ValueError as e:
        parser.error(str(e))
    out = run_experiment(
        config,
        args.workdir,
        progress=not args.no_progress,
        reuse_finished=not args.reevaluate,
    )
    rows = [(split, out[split]["metrics"]) for split in eval_splits_for(config) if split in out]
    print(format_metrics_table(rows))
    for path in out["figures"]:
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
