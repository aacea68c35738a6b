"""The generic training loop: alternating steps, logging, checkpoints, automatic resume.

``train_loop`` knows nothing about the model or the data set: it takes the
jitted steps, a resumable batch iterator (``__next__``, ``get_state``,
``set_state``), the host step chooser and a :class:`Checkpointer`. When the
checkpoint folder already holds a checkpoint, it restores the train state, the
iterator position and the chooser's generator state from it and continues
exactly where the earlier run stopped (even one killed with SIGKILL).

Every step's loss is checked on the host; a non-finite loss raises
:class:`NonFiniteLossError` before anything else is written, so the newest
checkpoint is always the last good one.

Multi-host: every process runs the loop (the same steps, chooser and checkpoints; orbax
writes one checkpoint together); only process 0 writes ``metrics.jsonl``, TensorBoard
files and the progress bar.
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from collections.abc import Callable

import jax
import numpy as np
import tqdm

from ed_jax.atomic_file import atomic_file
from ed_jax.errors import InputError
from ed_jax.train import sharding as sharding_lib
from ed_jax.train.checkpoints import Checkpointer
from ed_jax.train.step_choice import StepChooser
from ed_jax.train.steps import TrainSteps


class NonFiniteLossError(RuntimeError):
    """Training produced a NaN or infinite loss; the last good checkpoint is kept."""


class MetricsLog:
    """``metrics.jsonl`` (one JSON object per logged step) plus TensorBoard scalars.

    On resume, rows beyond the restored step (written by a killed run after its last
    checkpoint) and earlier evaluation rows are dropped, so the file describes exactly one
    trajectory.
    """

    def __init__(
        self, workdir, *, resume_step: int | None, tensorboard: bool = True, enabled: bool = True
    ):
        self.path = pathlib.Path(workdir) / "metrics.jsonl"
        # Off on all processes but one of a multi-host run, which would write every row twice.
        self.enabled = enabled
        if not enabled:
            self._writer = None
            return
        if self.path.exists():
            keep = []
            for line in self.path.read_text().splitlines():
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by a kill
                # Evaluation rows are rewritten after training, so only train rows are kept.
                is_train = all(k == "step" or k.startswith("train/") for k in row)
                if resume_step is not None and row.get("step", 0) <= resume_step and is_train:
                    keep.append(line)
            # Replaced whole: a kill during the rewrite keeps the previous history.
            with atomic_file(self.path) as file:
                file.write("".join(line + "\n" for line in keep).encode("utf-8"))
        self._writer = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._writer = SummaryWriter(str(pathlib.Path(workdir) / "tensorboard"))

    def write(self, step: int, scalars: dict, prefix: str = "train") -> None:
        if not self.enabled:
            return
        row = {"step": int(step), **{f"{prefix}/{k}": float(v) for k, v in scalars.items()}}
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self._writer is not None:
            for name, value in scalars.items():
                self._writer.add_scalar(f"{prefix}/{name}", float(value), int(step))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()


def train_loop(
    *,
    state,
    steps: TrainSteps,
    batches,
    chooser: StepChooser,
    checkpointer: Checkpointer,
    total_steps: int,
    config: dict,
    workdir,
    mesh: jax.sharding.Mesh | None = None,
    log_every: int = 10,
    prepare_batch: Callable[[dict], dict] | None = None,
    progress: bool = True,
    tensorboard: bool = True,
):
    """Runs (or resumes) training up to ``total_steps`` global steps.

    Args:
      state: a freshly created TrainState (the structure to restore into).
      steps: from :func:`ed_jax.train.steps.make_train_steps`.
      batches: resumable iterator of host batches (dict of NumPy arrays).
      chooser: host step chooser (its state is restored on resume).
      checkpointer: saves every ``save_interval_steps`` and at the end.
      total_steps: global step to stop at.
      config: JSON-ready run configuration, stored in each checkpoint.
      workdir: run directory (``metrics.jsonl``, ``tensorboard/``).
      mesh: data-parallel mesh (None: default device).
      log_every: steps between metric rows.
      prepare_batch: host-side transform of each batch before it is placed on devices.
      progress: tqdm bar with loss and speed.
      tensorboard: write TensorBoard event files.

    Returns:
      (final TrainState, summary dict with "resumed_from", "steps_run", "seconds").

    Raises:
      NonFiniteLossError: on a NaN/inf loss (nothing is saved for that step).
    """
    if total_steps < 0:
        raise InputError(f"total_steps must be >= 0, got {total_steps}")
    if mesh is not None:
        # Replicated first, so a checkpoint is restored straight onto every device (of every
        # process) in the layout the steps were compiled for.
        state = sharding_lib.replicate(state, mesh)
    resumed_from = checkpointer.latest_step()
    if resumed_from is not None:
        restored = checkpointer.restore(state)
        state = restored.state
        batches.set_state(restored.data_state)
        chooser.set_state(restored.host_state)
    start = int(jax.device_get(state.step))
    primary = jax.process_index() == 0
    log = MetricsLog(
        workdir, resume_step=resumed_from, tensorboard=tensorboard and primary, enabled=primary
    )
    bar = tqdm.tqdm(
        total=total_steps,
        initial=start,
        disable=not progress or not primary,
        unit="step",
        dynamic_ncols=True,
    )
    began = time.perf_counter()
    recent: dict[str, list[float]] = {}
    last_log_step, last_log_time = start, began
    try:
        for step in range(start, total_steps):
            kind = chooser.choose()
            batch = next(batches)
            if prepare_batch is not None:
                batch = prepare_batch(batch)
            if mesh is not None:
                batch = sharding_lib.shard_batch(batch, mesh)
            else:
                batch = {
                    k: v
                    for k, v in batch.items()
                    if isinstance(v, np.ndarray | jax.Array) and v.dtype.kind in "fiub"
                }
            state, metrics = steps(kind, state, batch)
            metrics = jax.device_get(metrics)
            loss = float(metrics["loss"])
            if not math.isfinite(loss):
                last = checkpointer.latest_step()
                raise NonFiniteLossError(
                    f"loss became {loss} at global step {step + 1} ({kind} step); training "
                    f"stopped and nothing was saved for it. The last good checkpoint is step "
                    f"{last} in {checkpointer.directory}. Lower the learning rate or check the "
                    "inputs (depth must be > 0 where valid) and rerun to resume from it."
                )
            done = step + 1
            for name, value in metrics.items():
                recent.setdefault(f"{kind}_{name}", []).append(float(value))
            if done % log_every == 0 or done == total_steps:
                scalars = {k: float(np.mean(v)) for k, v in recent.items()}
                now = time.perf_counter()
                scalars["steps_per_second"] = (done - last_log_step) / max(
                    now - last_log_time, 1e-9
                )
                last_log_step, last_log_time = done, now
                log.write(done, scalars)
                recent = {}
            checkpointer.save(
                done,
                state=state,
                data_state=batches.get_state(),
                host_state=chooser.get_state(),
                config=config,
                force=done == total_steps,
            )
            bar.set_postfix(loss=f"{loss:.4f}", kind=kind[0])
            bar.update(1)
    finally:
        bar.close()
        log.close()
    summary = {
        "resumed_from": resumed_from,
        "steps_run": total_steps - start,
        "seconds": time.perf_counter() - began,
    }
    return state, summary
