"""Checkpoints: train state, data-iterator state, host generator state and config together.

One orbax ``CheckpointManager`` per work directory (``DIR/checkpoints``). Each
step directory holds four items:

- ``state``: the :class:`~ed_jax.train.train_state.TrainState` pytree (arrays);
- ``data``: the input iterator's JSON state (``get_state()``);
- ``host``: the host step chooser's JSON state (PCG64 state);
- ``config``: the run's configuration as JSON.

Saves are synchronous and orbax finalises a step directory only once it is
complete (written to a temporary name, then renamed), so a process killed with
SIGKILL at any moment leaves either the previous or the new checkpoint, never a
half-written one that would be picked up. Restoring uses an abstract target so
optax states come back as their own types (DESIGN.md §5).
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import orbax.checkpoint as ocp

from ed_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class Restored:
    """What :meth:`Checkpointer.restore` returns."""

    step: int
    state: object
    data_state: dict
    host_state: dict
    config: dict


class Checkpointer:
    """Saves and restores complete training snapshots in ``directory``.

    Args:
      directory: checkpoint folder (created when missing).
      max_to_keep: number of most recent checkpoints kept.
      save_interval_steps: ``save`` writes only on multiples of this (``force`` overrides).
    """

    def __init__(self, directory, *, max_to_keep: int = 2, save_interval_steps: int = 1):
        if max_to_keep < 1 or save_interval_steps < 1:
            raise InputError(
                f"max_to_keep and save_interval_steps must be >= 1, got {max_to_keep} and "
                f"{save_interval_steps}"
            )
        self.directory = pathlib.Path(directory).absolute()
        self.save_interval_steps = save_interval_steps
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep,
            # The interval is applied here, not by orbax, whose first save always writes.
            save_interval_steps=1,
            enable_async_checkpointing=False,
            create=True,
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=("state", "data", "host", "config")
        )

    def latest_step(self) -> int | None:
        """Step of the newest complete checkpoint, or None."""
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        """Steps of all kept complete checkpoints, ascending."""
        return sorted(self._manager.all_steps())

    def save(
        self,
        step: int,
        *,
        state,
        data_state: dict,
        host_state: dict,
        config: dict,
        force: bool = False,
    ) -> bool:
        """Writes a checkpoint for ``step`` (if due or forced). Returns whether it wrote."""
        if not force and step % self.save_interval_steps:
            return False
        if step in self._manager.all_steps():
            return False
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            data=ocp.args.JsonSave(data_state),
            host=ocp.args.JsonSave(host_state),
            config=ocp.args.JsonSave(config),
        )
        saved = self._manager.save(step, args=args, force=True)
        self._manager.wait_until_finished()
        return bool(saved)

    def restore(self, abstract_state, step: int | None = None) -> Restored:
        """Restores ``step`` (the latest when None) into the structure of ``abstract_state``.

        Args:
          abstract_state: a TrainState of ``jax.ShapeDtypeStruct`` (``abstract_like``) or of
            concrete arrays with the target shapes and shardings.
          step: which checkpoint.

        Raises:
          FileNotFoundError: if there is no checkpoint.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise InputError(f"no checkpoint in {str(self.directory)!r}")
        args = ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract_like(abstract_state)),
            data=ocp.args.JsonRestore(),
            host=ocp.args.JsonRestore(),
            config=ocp.args.JsonRestore(),
        )
        out = self._manager.restore(step, args=args)
        return Restored(
            step=int(step),
            state=out["state"],
            data_state=out["data"],
            host_state=out["host"],
            config=out["config"],
        )

    def read_config(self, step: int | None = None) -> dict:
        """Only the config item of a checkpoint (to rebuild the model before restoring)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise InputError(f"no checkpoint in {str(self.directory)!r}")
        out = self._manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
        return out["config"]

    def close(self) -> None:
        self._manager.close()


def abstract_like(tree):
    """``jax.ShapeDtypeStruct`` tree (with shardings) mirroring ``tree``."""
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)
