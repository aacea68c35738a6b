"""The grain input pipeline: source → (derived fields) → crop → flip → colour → fixed batches.

    pipeline = make_input_pipeline(source, batch_size=8, seed=0, train=True)
    batch = next(pipeline)              # dict of [B, ...] NumPy arrays
    state = pipeline.get_state()        # JSON-serialisable; save it with the checkpoint
    ...
    pipeline.set_state(state)           # continues with exactly the batches that followed

`source` is anything with `__len__` and `__getitem__` returning example dicts: a TFDS data
source (`tfds.data_source("synthetic_roads", ...)`), `SyntheticSource`, `ArraySource`, a KITTI
source. Randomness is a function of (seed, epoch, position) only (grain's index-based
shuffling and per-element generators), which is what makes resuming exact.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from typing import Any

import grain
import numpy as np

from data_pipelines import augment
from data_pipelines.synthetic.derived_fields import add_derived_fields
from ed_jax.errors import InputError

CROP_MODES = (None, "kb", "random", "center", "kb+random")
DERIVED_MODES = ("cached", "on_the_fly", "none")

# Keys passed on to batches when present (fixed shape per example after cropping).
DEFAULT_KEYS = (
    "image",
    "depth",
    "sparse_depth",
    "labels",
    "instances",
    "embodied_depth",
    "K",
    "plane_normal",
    "plane_offset",
    "caption",
    "depth_text",
    "has_depth",
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExampleTransform:
    """What happens to one example (picklable, so grain may run it in worker threads).

    Attributes: see `make_input_pipeline`.
    """

    train: bool
    crop: str | None
    crop_size: tuple[int, int] | None
    flip: bool
    color: bool
    derived: str
    keys: tuple[str, ...]
    max_depth: float
    postprocess: Callable[[dict[str, Any]], dict[str, Any]] | None = None

    def __call__(self, example: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        example = normalize_example(example)
        if self.derived == "on_the_fly" and "embodied_depth" not in example:
            example = add_derived_fields(example, max_depth=self.max_depth)
        elif self.derived == "cached" and "embodied_depth" in self.keys:
            if "embodied_depth" not in example and "labels" in example:
                raise InputError(
                    "derived='cached' but the example has no 'embodied_depth'; build the "
                    "dataset with it or use derived='on_the_fly'"
                )
        # One draw order for every example keeps the stream of random numbers aligned.
        crop_draw = rng.integers(0, 2**31)
        flip_draw = rng.random()
        color_rng = np.random.default_rng(rng.integers(0, 2**31))
        crop_rng = np.random.default_rng(crop_draw)
        if self.crop in ("kb", "kb+random"):
            example = augment.kb_crop(example)
        if self.crop in ("random", "kb+random"):
            if self.train:
                example = augment.random_crop(example, self.crop_size, crop_rng)
            else:
                example = augment.center_crop(example, self.crop_size)
        elif self.crop == "center":
            example = augment.center_crop(example, self.crop_size)
        if self.train and self.flip and flip_draw < 0.5:
            if "text_feature" in self.keys and "text_feature" in example:
                check_flippable_text(example)
            example = augment.horizontal_flip(example)
        image = augment.to_float_image(example["image"])
        if self.train and self.color:
            image = augment.photometric(image, color_rng)
        example["image"] = image
        out = {key: example[key] for key in self.keys if key in example}
        if self.postprocess is not None:
            # e.g. tokenised text: fields of fixed shape added to every batch.
            out.update(self.postprocess(example))
        for key, value in out.items():
            if isinstance(value, np.ndarray) and value.ndim:
                # Flipped or cropped views → contiguous copies (batching stacks them anyway).
                out[key] = np.ascontiguousarray(value)
        out["valid"] = np.bool_(True)
        return out


def check_flippable_text(example: dict[str, Any]) -> None:
    """Raises unless an example with a text feature also carries its mirrored counterpart.

    A text feature encodes "on the left" / "on the right": the mirrored image needs the
    feature of its own text (``text_feature_flipped``, which `augment.horizontal_flip` swaps
    in), never the original's.
    """
    if "text_feature_flipped" not in example:
        raise InputError(
            "example has a 'text_feature' but no 'text_feature_flipped': a horizontal flip "
            "would pair the mirrored image with text that says left for right; give the "
            "source the feature of the mirrored example's text, or flip=False"
        )


# Depth-like keys; stored as uint16 they are KITTI's encoding (metres × 256, 0 = invalid).
DEPTH_KEYS = ("depth", "sparse_depth", "embodied_depth")


def normalize_example(example: dict[str, Any]) -> dict[str, Any]:
    """TFDS output → the in-memory form.

    Text bytes → str; Python numbers → 0-d arrays; single-channel images [H, W, 1] of labels,
    instances and depths → [H, W]; uint16 depths → float32 metres (/ 256).
    """
    out = {}
    for key, value in example.items():
        if isinstance(value, bytes):
            value = value.decode("utf-8")
        elif isinstance(value, np.str_):
            value = str(value)
        elif isinstance(value, (bool, float, int, np.generic)):
            value = np.asarray(value)
        elif isinstance(value, dict):  # a TFDS Sequence of dicts: lists → arrays
            value = {name: np.asarray(column) for name, column in value.items()}
        elif isinstance(value, np.ndarray) and key in (*DEPTH_KEYS, "labels", "instances"):
            if value.ndim == 3 and value.shape[-1] == 1:
                value = value[..., 0]
            if key in DEPTH_KEYS and value.dtype == np.uint16:
                value = value.astype(np.float32) / np.float32(256.0)
        out[key] = value
    return out


class InputPipeline:
    """Iterator of fixed-shape batches with a JSON-serialisable state.

    Use `make_input_pipeline` to build one.
    """

    def __init__(self, dataset: grain.MapDataset, *, batch_size: int, pad: bool, read_options):
        self._dataset = dataset
        self._batch_size = batch_size
        self._pad = pad
        self._iterator = dataset.to_iter_dataset(read_options).__iter__()

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        batch = next(self._iterator)
        size = len(batch["valid"])
        if self._pad and size < self._batch_size:
            batch = _pad_batch(batch, self._batch_size)
        return batch

    def get_state(self) -> dict[str, Any]:
        """The position in the stream, as plain JSON types."""
        return json.loads(json.dumps(self._iterator.get_state()))

    def set_state(self, state: dict[str, Any]) -> None:
        """Restores a state from `get_state` (also after a JSON round trip)."""
        if not isinstance(state, dict):
            raise InputError(f"state must be a dict from get_state(), got {type(state).__name__}")
        self._iterator.set_state(state)


def _pad_batch(batch: dict[str, np.ndarray], batch_size: int) -> dict[str, np.ndarray]:
    """Pads a short final batch to `batch_size` with zeros (`valid` False on the padding)."""
    out = {}
    for key, value in batch.items():
        missing = batch_size - len(value)
        if value.dtype.kind in "US":
            padding = np.full((missing, *value.shape[1:]), "", value.dtype)
        else:
            padding = np.zeros((missing, *value.shape[1:]), value.dtype)
        out[key] = np.concatenate([value, padding])
    return out


def make_input_pipeline(
    source,
    *,
    batch_size: int,
    seed: int,
    train: bool,
    crop: str | None = None,
    crop_size: Sequence[int] | None = None,
    flip: bool = True,
    color: bool = True,
    derived: str = "cached",
    keys: Sequence[str] = DEFAULT_KEYS,
    num_epochs: int | None = None,
    drop_remainder: bool | None = None,
    shard_index: int = 0,
    shard_count: int = 1,
    num_threads: int = 2,
    max_depth: float = 80.0,
    postprocess: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
) -> InputPipeline:
    """Builds the deterministic, resumable grain pipeline.

    Args:
      source: random-access examples (`len`, `[i]`): TFDS data source, SyntheticSource, ...
      batch_size: examples per batch, >= 1.
      seed: shuffling and augmentation seed.
      train: shuffle (reshuffled every epoch), random crop, flip and colour augmentation;
        repeats forever unless `num_epochs` is given. Otherwise: source order, one pass,
        centre crops, no augmentation.
      crop: None (images must already share one size), "kb" (KITTI benchmark crop
        352 × 1216), "random" (random crop of crop_size when training, centre crop otherwise),
        "center", or "kb+random" (KB crop, then the random/centre crop; BTS's KITTI recipe).
      crop_size: (h, w) for the random and centre crops.
      flip: horizontal flip with probability 1/2 when training (mirrors depth, labels,
        embodied depth, the principal point and the plane normal's x, and swaps every field
        ``<key>_flipped`` with ``<key>``: a flipped example with a ``text_feature`` must carry
        ``text_feature_flipped``, the feature of the mirrored example's text).
      color: gamma, brightness and per-channel colour jitter when training.
      derived: "cached" (use the stored embodied depth / text), "on_the_fly" (compute them
        here with `ed_jax.embodied` / `ed_jax.text` where absent) or "none".
      keys: example keys kept in the batches (missing ones are skipped); a bool `valid` key
        is always added (False on padding).
      num_epochs: passes over the data; None = forever when training, 1 otherwise.
      drop_remainder: drop the last short batch (default: when training). Otherwise it is
        padded to batch_size, so every batch has the same shape.
      shard_index, shard_count: this process's share of the data (multi-host).
      num_threads: grain read threads (0 = in the calling thread).
      max_depth: metres, for the on-the-fly embodied depth.
      postprocess: optional function of the augmented example (all its keys) returning
        extra fixed-shape fields for the batch, e.g. `lambda e: {"tokens": tokenize(e)}`;
        it must be deterministic (it runs again after a resume).

    Returns:
      An InputPipeline (iterator of dict batches with get_state / set_state).
    """
    if batch_size < 1:
        raise InputError(f"batch_size must be >= 1, got {batch_size}")
    if crop not in CROP_MODES:
        raise InputError(f"crop must be one of {CROP_MODES}, got {crop!r}")
    if crop in ("random", "center", "kb+random"):
        if crop_size is None or len(crop_size) != 2 or min(crop_size) < 1:
            raise InputError(f"crop={crop!r} needs crop_size=(h, w) >= 1, got {crop_size!r}")
        crop_size = (int(crop_size[0]), int(crop_size[1]))
    if derived not in DERIVED_MODES:
        raise InputError(f"derived must be one of {DERIVED_MODES}, got {derived!r}")
    if not 0 <= shard_index < shard_count:
        raise InputError(
            f"shard_index must be in [0, shard_count={shard_count}), got {shard_index}"
        )
    if num_epochs is not None and num_epochs < 1:
        raise InputError(f"num_epochs must be >= 1 or None, got {num_epochs}")
    if len(source) < 1:
        raise InputError("source must hold at least one example")
    keys = tuple(keys)
    if train and crop in ("random", "kb+random") and "text_feature" in keys:
        # The text (and so its feature) describes the whole frame: a random crop can cut
        # the objects it names out of view. No source trains that way (docs/language.md).
        raise InputError(
            f"crop={crop!r} with 'text_feature' in keys: a random crop can cut out the "
            "objects the cached text describes; crop before computing the text (KITTI: "
            "KittiExamples) and use crop=None, 'kb' or 'center'"
        )
    if derived == "none":
        keys = tuple(k for k in keys if k not in ("embodied_depth", "caption", "depth_text"))
    transform = ExampleTransform(
        train=train,
        crop=crop,
        crop_size=crop_size,
        flip=flip,
        color=color,
        derived=derived,
        keys=keys,
        max_depth=float(max_depth),
        postprocess=postprocess,
    )
    dataset = grain.MapDataset.source(source)
    if shard_count > 1:
        dataset = dataset[shard_index::shard_count]
    if train:
        dataset = dataset.shuffle(seed=seed)
    epochs = num_epochs if num_epochs is not None else (None if train else 1)
    if epochs != 1:
        dataset = dataset.repeat(epochs)
    dataset = dataset.random_map(transform, seed=seed)
    if drop_remainder is None:
        drop_remainder = train
    dataset = dataset.batch(batch_size, drop_remainder=drop_remainder)
    read_options = grain.ReadOptions(num_threads=num_threads, prefetch_buffer_size=2 * batch_size)
    return InputPipeline(
        dataset, batch_size=batch_size, pad=not drop_remainder, read_options=read_options
    )
