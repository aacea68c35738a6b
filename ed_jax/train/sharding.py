"""Data parallelism: one ``data`` mesh axis over every device, replicated train state.

Multi-host: call :func:`initialize_distributed` (behind ``--set distributed=true`` of
``experiments.train``) before any other JAX call on every host. The mesh then spans the
devices of all processes; each process feeds its own slice of the global batch
(``jax.process_index()`` selects it) and :func:`shard_batch` assembles the global array
from the per-process pieces; :func:`replicate` copies the state to every device of every
process, and :func:`local_replica` takes the copy of this process back for work that
stays on one host (evaluation, figures).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from ed_jax.errors import InputError

DATA_AXIS = "data"


def initialize_distributed() -> None:
    """``jax.distributed.initialize()`` with coordinator and process ids from the environment.

    On Cloud TPU and SLURM/Open MPI the arguments are discovered automatically; elsewhere set
    ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0, the same on every host),
    ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` (0 .. N-1, one per host). CPU hosts exchange
    gradients through gloo over TCP.
    """
    if jax.distributed.is_initialized():
        return
    kwargs = {}
    names = {"JAX_NUM_PROCESSES": "num_processes", "JAX_PROCESS_ID": "process_id"}
    for name, argument in names.items():
        value = os.environ.get(name)
        if value is None:
            continue  # left to jax's cluster auto-detection (SLURM, Open MPI, TPU)
        try:
            kwargs[argument] = int(value)
        except ValueError:
            raise InputError(f"{name} must be an integer, got {value!r}") from None
    # jax reads JAX_COORDINATOR_ADDRESS itself, but not the count and id above.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(**kwargs)


def wait_for_all_processes(name: str, timeout_s: float = 900.0) -> None:
    """Returns once every process of a multi-host run got here (at once on one process).

    Processes reach their first collective at different times (each renders or reads its
    data and compiles on its own); gloo gives up on a peer that takes more than 30 s to join
    that first collective, so they meet here first, on the coordination service, which waits
    ``timeout_s``. ``name`` must be the same on every process and new for every call.
    """
    if jax.process_count() == 1:
        return
    from jax._src import distributed  # the client has no public handle

    distributed.global_state.client.wait_at_barrier(name, int(timeout_s * 1000))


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
    """Places every leaf of ``tree`` on all devices of ``mesh``.

    With several processes each puts its own copy on its devices (every process must hold
    the same values: the same seed, or the same restored checkpoint); ``jax.device_put``
    cannot target devices of other processes from a committed array.
    """
    sharding = replicated(mesh)
    if sharding.is_fully_addressable:
        return jax.device_put(tree, sharding)
    devices = sorted(sharding.addressable_devices, key=lambda d: d.id)

    def one(leaf):
        return jax.make_array_from_single_device_arrays(
            leaf.shape, sharding, [jax.device_put(leaf, d) for d in devices]
        )

    return jax.tree_util.tree_map(one, tree)


def local_replica(tree):
    """This process's copy of every fully replicated array of ``tree`` (on its first device).

    Turns a state replicated over the devices of several processes back into ordinary
    one-device arrays, for work that each host does alone.
    """

    def one(leaf):
        if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
            if not leaf.is_fully_replicated:
                raise InputError(f"array of shape {leaf.shape} is not replicated: {leaf.sharding}")
            return leaf.addressable_data(0)
        return leaf

    return jax.tree_util.tree_map(one, tree)


def shard_batch(batch: dict, mesh: jax.sharding.Mesh) -> dict:
    """Splits every array of a host batch over ``data`` (batch size divisible by the devices).

    With several processes, ``batch`` is this process's slice of the global batch: the rows
    the mesh gives this process's devices (process p of P holds rows p·b .. (p+1)·b - 1 of a
    global batch of P·b, since the mesh lists the devices process by process).

    Non-array entries (strings, e.g. captions) are dropped: they never enter a jitted step.
    """
    out = {}
    sharding = batch_sharding(mesh)
    # A process's batch is split over its own devices of the mesh (all of them on one host).
    size = len(sharding.addressable_devices)
    for key, value in batch.items():
        if isinstance(value, np.ndarray | jax.Array) and value.dtype.kind in "fiub":
            if value.shape[0] % size:
                raise InputError(
                    f"batch size {value.shape[0]} of {key!r} must be divisible by the "
                    f"{size} devices of this process in the data mesh"
                )
            if jax.process_count() > 1:
                out[key] = jax.make_array_from_process_local_data(sharding, value)
            else:
                out[key] = jax.device_put(value, sharding)
    return out
