"""Data parallelism: one ``data`` mesh axis over every device, replicated train state.

Multi-host: call :func:`initialize_distributed` (behind the ``--distributed`` flag of
``experiments.train``) before any other JAX call on every host. Each host then
feeds its own slice of the global batch (``jax.process_index()`` selects it);
:func:`shard_batch` assembles the global array from the per-host pieces.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from ed_jax.errors import InputError

DATA_AXIS = "data"


def initialize_distributed() -> None:
    """``jax.distributed.initialize()`` with coordinator and process ids from the environment.

    On Cloud TPU and SLURM/Open MPI the arguments are discovered automatically; elsewhere set
    ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``.
    """
    jax.distributed.initialize()


def make_data_mesh(num_devices: int | None = None) -> jax.sharding.Mesh:
    """1-D mesh named ``data`` over the first ``num_devices`` devices (all when None).

    Axes are ``Auto`` so XLA propagates the batch sharding through the model without
    explicit-sharding annotations inside it.
    """
    devices = jax.devices()
    n = len(devices) if num_devices is None else int(num_devices)
    if not 1 <= n <= len(devices):
        raise InputError(f"num_devices must be in 1..{len(devices)}, got {num_devices}")
    return jax.make_mesh(
        (n,), (DATA_AXIS,), axis_types=(jax.sharding.AxisType.Auto,), devices=devices[:n]
    )


def replicated(mesh: jax.sharding.Mesh) -> NamedSharding:
    """Sharding that keeps a full copy on every device (the train state)."""
    return NamedSharding(mesh, P())


def batch_sharding(mesh: jax.sharding.Mesh) -> NamedSharding:
    """Sharding that splits the leading (batch) axis over ``data``."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicate(tree, mesh: jax.sharding.Mesh):
    """Places every leaf of ``tree`` on all devices of ``mesh``."""
    return jax.device_put(tree, replicated(mesh))


def shard_batch(batch: dict, mesh: jax.sharding.Mesh) -> dict:
    """Splits every array of a host batch over ``data`` (batch size divisible by the mesh).

    Non-array entries (strings, e.g. captions) are dropped: they never enter a jitted step.
    """
    size = mesh.shape[DATA_AXIS]
    out = {}
    sharding = batch_sharding(mesh)
    for key, value in batch.items():
        if isinstance(value, np.ndarray | jax.Array) and value.dtype.kind in "fiub":
            if value.shape[0] % size:
                raise InputError(
                    f"batch size {value.shape[0]} of {key!r} must be divisible by the "
                    f"{size} devices of the data mesh"
                )
            if jax.process_count() > 1:
                out[key] = jax.make_array_from_process_local_data(sharding, value)
            else:
                out[key] = jax.device_put(value, sharding)
    return out
