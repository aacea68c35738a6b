"""Training and evaluation arrays of the built-in synthetic roads, rendered once and cached.

The paper computes embodied depth and text offline, once per image. The examples of a
split are rendered once (``data_pipelines.synthetic.examples``) with their embodied depth,
caption and depth sentences, and cached as an ``.npz`` file keyed by everything that
determines them; their text features are added by ``ed_jax.text.featurizer``.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from data_pipelines.synthetic.examples import generate_arrays
from data_pipelines.synthetic.scene import SceneConfig
from ed_jax.atomic_file import atomic_file
from ed_jax.cache import cache_key, default_cache_dir
from ed_jax.errors import InputError
from ed_jax.experiment.run import evaluate_arrays
from ed_jax.text.featurizer import add_text_features
from ed_jax.train.batches import ArrayBatchIterator

#: Arrays the train and eval steps read.
TRAIN_KEYS = ("image", "depth", "embodied_depth", "K", "plane_normal", "plane_offset", "labels")


#: Version of the cached synthetic examples (part of the cache key): raised whenever the
#: rendering or the embodied depth changes, so no stale example is read. 3: rule 0 of the
#: extended ground.
SYNTHETIC_DATA_VERSION = 3


def synthetic_cache_path(
    split: str,
    num_examples: int,
    *,
    image_size: tuple[int, int],
    seed: int = 0,
    cache_dir: str | pathlib.Path | None = None,
) -> pathlib.Path:
    """The ``.npz`` file :func:`synthetic_split` caches these examples in (it may not exist)."""
    cache_dir = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
    key = cache_key(
        {
            "split": split,
            "n": num_examples,
            "size": list(image_size),
            "seed": seed,
            "version": SYNTHETIC_DATA_VERSION,
        }
    )
    return cache_dir / f"synthetic_{split}_{num_examples}_{key}.npz"


def synthetic_split(
    split: str,
    num_examples: int,
    *,
    image_size: tuple[int, int],
    seed: int = 0,
    cache_dir: str | pathlib.Path | None = None,
) -> dict[str, np.ndarray]:
    """Rendered examples 0..N-1 of a synthetic split, with embodied depth, caption, depth text.

    Args:
      split: "train", "val", "test" or "test_shifted".
      num_examples: N.
      image_size: (H, W).
      seed: data set seed.
      cache_dir: cache folder (None: :func:`default_cache_dir`).

    Returns:
      key → [N, ...] arrays: image uint8, depth, embodied_depth (metres), K, plane_normal,
      plane_offset, labels, camera_height, camera_pitch, and caption / depth_text ([N] str).
    """
    path = synthetic_cache_path(
        split, num_examples, image_size=image_size, seed=seed, cache_dir=cache_dir
    )
    if path.is_file():
        with np.load(path, allow_pickle=False) as archive:
            return {k: archive[k] for k in archive.files}
    arrays = generate_arrays(
        num_examples,
        split=split,
        seed=seed,
        config=SceneConfig(image_size=tuple(image_size)),
        embodied=True,
        text=True,
    )
    arrays = {k: (np.asarray(v, dtype=str) if v.dtype == object else v) for k, v in arrays.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    # Never a half-written cache, and two runs rendering the same split at once (the parallel
    # demo, a sweep) do not write into one temporary file.
    with atomic_file(path) as file:
        np.savez(file, **arrays)
    return arrays


class SyntheticSource:
    """The built-in synthetic roads as a run's data source (`ed_jax.experiment.DataSource`).

    Splits: train (``data.num_train`` examples), and val, test, test_shifted
    (``data.num_eval`` each); all rendered once and cached with their text features.

    Args:
      config: the run's `ExperimentConfig` (data, model image size and text switches, seed).
    """

    eval_splits = ("test", "test_shifted")
    splits = ("train", "val", "test", "test_shifted")
    version = f"synthetic_roads:{SYNTHETIC_DATA_VERSION}"

    def __init__(self, config):
        self.config = config

    def check(self, splits) -> None:
        for split in splits:
            if split not in self.splits:
                raise InputError(
                    f"split must be one of {', '.join(self.splits)} for dataset "
                    f"'synthetic_roads', got {split!r}"
                )

    def arrays(self, split: str, featurizer) -> dict[str, np.ndarray]:
        """All examples of ``split`` ([N, ...] arrays), with text features for text models."""
        config = self.config
        n = config.data.num_train if split == "train" else config.data.num_eval
        arrays = synthetic_split(
            split,
            n,
            image_size=config.model.image_size,
            seed=config.data.seed,
            cache_dir=config.data.cache_dir or None,
        )
        return add_text_features(
            arrays,
            split=split,
            featurizer=featurizer,
            use_caption=config.model.use_td,
            use_depth=config.model.use_dd,
            cache_dir=config.data.cache_dir or None,
        )

    def train_batches(self, featurizer, *, batch_size, shard_index=0, shard_count=1, log=print):
        if shard_count != 1:
            raise InputError(
                "the synthetic roads train on one process (they fit in memory); got "
                f"{shard_count} processes: use data.dataset='kitti_eigen' for multi-host runs"
            )
        began = time.perf_counter()
        train = self.arrays("train", featurizer)
        log(
            f"data: {len(train['image'])} training examples ready in "
            f"{time.perf_counter() - began:.1f} s"
        )
        keys = ["image", "depth", "embodied_depth"] + (["text_feature"] if featurizer else [])
        return ArrayBatchIterator({k: train[k] for k in keys}, batch_size, seed=self.config.seed)

    def evaluate(self, run, state, split, featurizer, *, figure_examples: int = 0):
        arrays = self.arrays(split, featurizer)
        result, preds = evaluate_arrays(run, state, arrays)
        return result, arrays, preds
