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
#: extended ground. 4: prior camera and label noise, the KITTI-calibrated camera spread, and
#: ground only nearly a plane (kerbs, camber, vertical curves, rising terrain).
SYNTHETIC_DATA_VERSION = 4


def synthetic_cache_path(
    split: str,
    num_examples: int,
    *,
    image_size: tuple[int, int],
    seed: int = 0,
    cache_dir: str | pathlib.Path | None = None,
    prior_camera: str = "nominal",
    label_noise: str = "espnetv2",
) -> pathlib.Path:
    """The ``.npz`` file :func:`synthetic_split` caches these examples in (it may not exist)."""
    cache_dir = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
    key = cache_key(
        {
            "split": split,
            "n": num_examples,
            "size": list(image_size),
            "seed": seed,
            "prior_camera": prior_camera,
            "label_noise": label_noise,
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
    prior_camera: str = "nominal",
    label_noise: str = "espnetv2",
) -> dict[str, np.ndarray]:
    """Rendered examples 0..N-1 of a synthetic split, with embodied depth, caption, depth text.

    Args:
      split: "train", "val", "test" or "test_shifted".
      num_examples: N.
      image_size: (H, W).
      seed: data set seed.
      cache_dir: cache folder (None: :func:`default_cache_dir`).
      prior_camera, label_noise: what the embodied depth and text assume and read (see
        ``data_pipelines.synthetic.examples.generate_example``).

    Returns:
      key → [N, ...] arrays: image uint8, depth, embodied_depth (metres), K, plane_normal,
      plane_offset, labels (the truth), prior_plane_normal, prior_plane_offset, prior_labels
      (what the embodied depth and text used), camera_height, camera_pitch, and caption /
      depth_text ([N] str).
    """
    path = synthetic_cache_path(
        split,
        num_examples,
        image_size=image_size,
        seed=seed,
        cache_dir=cache_dir,
        prior_camera=prior_camera,
        label_noise=label_noise,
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
        prior_camera=prior_camera,
        label_noise=label_noise,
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
            prior_camera=config.data.prior_camera,
            label_noise=config.data.label_noise,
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
        """Batches of ``batch_size`` examples: process ``shard_index``'s slice of every global
        batch of ``batch_size * shard_count``.

        Every process renders (or reads from the cache) the whole training set, which fits in
        memory, and walks the one-process order of global batches, so a run on P processes
        trains on exactly the batches of a one-process run of the same global batch.
        """
        began = time.perf_counter()
        train = self.arrays("train", featurizer)
        log(
            f"data: {len(train['image'])} training examples ready in "
            f"{time.perf_counter() - began:.1f} s"
        )
        keys = ["image", "depth", "embodied_depth"] + (["text_feature"] if featurizer else [])
        return ArrayBatchIterator(
            {k: train[k] for k in keys},
            batch_size * shard_count,
            seed=self.config.seed,
            shard_index=shard_index,
            shard_count=shard_count,
        )

    def evaluate(self, run, state, split, featurizer, *, figure_examples: int = 0):
        """The run's metrics on ``split``, the embodied prior alone scored with the same
        protocol (``"embodied_prior"``) and per-class abs_rel of both against the renderer's
        true labels (``"per_class"``, ``"embodied_prior_per_class"``, ``"per_class_images"``;
        see ``ed_jax.eval.per_class``)."""
        # Needed only when a split is scored, not when examples are rendered.
        from ed_jax.eval.per_class import prior_and_class_scores
        from ed_jax.eval.protocols import get_protocol

        arrays = self.arrays(split, featurizer)
        result, preds = evaluate_arrays(run, state, arrays)
        protocol = get_protocol(run.config.data.eval_protocol)
        result.update(
            prior_and_class_scores(
                protocol, preds, arrays["embodied_depth"], arrays["depth"], arrays["labels"]
            )
        )
        return result, arrays, preds
