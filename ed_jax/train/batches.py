"""Resumable batches over in-memory example arrays (small data sets, caches, tests).

For data sets that fit in memory (the synthetic demo set with its cached text
features, tests) this gives what the grain pipeline gives for large ones:
fixed-shape batches in a seeded order and a JSON-serialisable iterator state,
so a checkpointed run resumes on exactly the next batch. In a multi-host run every process
walks the same global order and keeps its own slice of each global batch, so the processes
together train on exactly the batches of a one-process run.
"""

from __future__ import annotations

import numpy as np

from ed_jax.errors import InputError


class ArrayBatchIterator:
    """Infinite iterator of shuffled fixed-size batches over equally long arrays.

    Epoch e visits the examples in ``default_rng([seed, e]).permutation(n)``; the last
    incomplete batch of an epoch is dropped so every batch has the same shape.

    Args:
      arrays: name → array [N, ...] (all with the same N).
      batch_size: examples per (global) batch (<= N).
      seed: order seed.
      shuffle: False visits 0..N-1 in order every epoch.
      shard_index: which slice of each batch this iterator returns (this process's index).
      shard_count: slices per batch (processes): each returned batch holds rows
        ``shard_index * b .. (shard_index + 1) * b - 1`` of the global batch, with
        b = batch_size / shard_count.
    """

    def __init__(
        self,
        arrays: dict,
        batch_size: int,
        *,
        seed: int = 0,
        shuffle: bool = True,
        shard_index: int = 0,
        shard_count: int = 1,
    ):
        sizes = {name: len(a) for name, a in arrays.items()}
        if not sizes or len(set(sizes.values())) != 1:
            raise InputError(f"arrays must be non-empty and equally long, got lengths {sizes}")
        self.num_examples = next(iter(sizes.values()))
        if not 1 <= batch_size <= self.num_examples:
            raise InputError(
                f"batch_size must be in 1..{self.num_examples} (the number of examples), "
                f"got {batch_size}"
            )
        if not 0 <= shard_index < shard_count or batch_size % shard_count:
            raise InputError(
                f"shard_index must be in 0..shard_count-1 and batch_size divisible by "
                f"shard_count, got shard_index {shard_index}, shard_count {shard_count}, "
                f"batch_size {batch_size}"
            )
        self.arrays = arrays
        self.batch_size = int(batch_size)
        self.shard_size = self.batch_size // shard_count
        self.shard_index = int(shard_index)
        self.seed = int(seed)
        self.shuffle = bool(shuffle)
        self._epoch = 0
        self._position = 0
        self._order = self._epoch_order(0)

    def _epoch_order(self, epoch: int) -> np.ndarray:
        if not self.shuffle:
            return np.arange(self.num_examples)
        return np.random.default_rng([self.seed, epoch]).permutation(self.num_examples)

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self._position + self.batch_size > self.num_examples:
            self._epoch += 1
            self._position = 0
            self._order = self._epoch_order(self._epoch)
        index = self._order[self._position : self._position + self.batch_size]
        self._position += self.batch_size
        start = self.shard_index * self.shard_size
        index = index[start : start + self.shard_size]  # this process's rows
        batch = {
            name: np.asarray(a[index]) if not isinstance(a, list) else [a[i] for i in index]
            for name, a in self.arrays.items()
        }
        batch["index"] = index.astype(np.int32)
        return batch

    def get_state(self) -> dict:
        """JSON-ready position: {"seed", "epoch", "position"}."""
        return {"seed": self.seed, "epoch": self._epoch, "position": self._position}

    def set_state(self, state: dict) -> None:
        """Continues from a :meth:`get_state` result."""
        if int(state["seed"]) != self.seed:
            raise InputError(f"state seed {state['seed']} differs from the iterator's {self.seed}")
        self._epoch = int(state["epoch"])
        self._position = int(state["position"])
        self._order = self._epoch_order(self._epoch)
