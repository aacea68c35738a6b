"""Training and evaluation arrays for the built-in synthetic roads, with text features.

The paper computes embodied depth and text offline, once per image, and encodes
the text with a frozen CLIP encoder. This module does the same for the synthetic
data set: the examples of a split are rendered once (``data_pipelines``), their
combined text T_combined (caption and/or depth sentences, by the TD / DD
switches) is encoded once with the frozen text encoder, and both are cached as
``.npz`` files keyed by everything that determines them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib

import numpy as np

from ed_jax.atomic_file import atomic_file

#: Arrays the train and eval steps read.
TRAIN_KEYS = ("image", "depth", "embodied_depth", "K", "plane_normal", "plane_offset", "labels")


#: Version of the cached synthetic examples (part of the cache key): raised whenever the
#: rendering or the embodied depth changes, so no stale example is read. 3: rule 0 of the
#: extended ground.
SYNTHETIC_DATA_VERSION = 3


def default_cache_dir() -> pathlib.Path:
    """``~/.cache/ed_jax`` (or ``$ED_JAX_CACHE``)."""
    return pathlib.Path(os.environ.get("ED_JAX_CACHE", pathlib.Path.home() / ".cache" / "ed_jax"))


def cache_key(payload: dict) -> str:
    """16 hex digits naming a cache file: sha256 of ``payload`` as sorted JSON."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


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
    from data_pipelines.synthetic_examples import generate_arrays
    from data_pipelines.synthetic_scene import SceneConfig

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


def combined_texts(arrays: dict, *, use_caption: bool, use_depth: bool, tokenizer) -> list[str]:
    """T_combined per example (ablation switches TD = caption, DD = depth sentences)."""
    from ed_jax.text import combine_text, split_sentences

    texts = []
    for caption, depth_text in zip(arrays["caption"], arrays["depth_text"], strict=True):
        texts.append(
            combine_text(
                str(caption),
                split_sentences(str(depth_text)),
                use_caption=use_caption,
                use_depth=use_depth,
                tokenizer=tokenizer,
            )
        )
    return texts


@dataclasses.dataclass
class TextFeaturizer:
    """A frozen text encoder + tokenizer that turns example texts into cached features."""

    settings: object  # ed_jax.text.TextEncoderSettings
    seed: int = 0

    def __post_init__(self):
        from flax import nnx

        from ed_jax.text import build_text_encoder
        from ed_jax.train.model_init import init_module

        # Random-initialised encoders are built in one compiled program (see model_init).
        if self.settings.weights is None:
            holder = {}

            def build():
                encoder, tokenizer = build_text_encoder(self.settings, rngs=nnx.Rngs(self.seed))
                holder["tokenizer"] = tokenizer
                return encoder

            self.encoder = init_module(build)
            self.tokenizer = holder["tokenizer"]
        else:
            self.encoder, self.tokenizer = build_text_encoder(
                self.settings, rngs=nnx.Rngs(self.seed)
            )

    def features(self, keys, texts, cache_path) -> np.ndarray:
        """[N, F] float32 features of ``texts`` (loaded from ``cache_path`` when it matches)."""
        from ed_jax.text import cache_text_features

        cache = cache_text_features(
            cache_path,
            list(keys),
            list(texts),
            self.encoder,
            self.tokenizer,
            batch_size=self.settings.batch_size,
        )
        return np.asarray(cache.features, np.float32)


def add_text_features(
    arrays: dict,
    *,
    split: str,
    featurizer: TextFeaturizer | None,
    use_caption: bool,
    use_depth: bool,
    cache_dir: str | pathlib.Path | None = None,
) -> dict:
    """``arrays`` plus ``text`` ([N] str) and ``text_feature`` [N, F] (models with text only)."""
    out = dict(arrays)
    if featurizer is None:
        return out
    texts = combined_texts(
        arrays, use_caption=use_caption, use_depth=use_depth, tokenizer=featurizer.tokenizer
    )
    cache_dir = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
    name = cache_key(
        {
            "split": split,
            "texts": texts[:3],
            "n": len(texts),
            "td": use_caption,
            "dd": use_depth,
            "preset": featurizer.settings.preset,
        }
    )
    keys = [f"{split}/{i}" for i in range(len(texts))]
    out["text"] = np.asarray(texts, dtype=str)
    out["text_feature"] = featurizer.features(keys, texts, cache_dir / f"text_{name}.npz")
    return out
