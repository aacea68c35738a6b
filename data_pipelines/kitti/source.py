"""KITTI Eigen for training and evaluation: the TFDS ``kitti_eigen`` data set at the model's size.

The trainer reads a prepared ``kitti_eigen`` data set (``data_pipelines/kitti/eigen.py``, built
once from the manual download with the derived fields stored) through the grain input pipeline:

    TFDS source ─► KittiExamples (decode, model_inputs: KB crop 352×1216 at model.image_size
                   with its embodied depth; text feature attached by example index)
                ─► make_input_pipeline (shuffle, horizontal flip that mirrors cx and the
                   plane normal, colour jitter, fixed batches, JSON iterator state)
                ─► KittiBatches (the keys the train steps read; state checked on resume)

Input size: every frame is cut to the KITTI benchmark (KB) crop, the convention of BTS,
NeWCRFs and WorDepth, and the crop is resized to ``model.image_size`` by
``ed_jax.model_inputs.model_inputs`` (area averaging for the image, nearest for the labels,
K rescaled, and the embodied depth computed from the labels at that size); the sparse
ground truth takes the mean over the valid points of each cell. At the paper's 352×1216
nothing is resized; smaller sizes (the CPU presets) see the whole crop at a lower
resolution, in training and at evaluation alike, so the scale of the scene is the same in
both. Evaluation predicts at ``model.image_size``, resizes
the prediction back to the KB crop and lets the protocol paste it into the full-resolution
ground truth (``ed_jax.eval.protocols.prepare_pair``).

Text: as the paper does, the combined text of each example (its caption and depth sentences,
computed at the model's input size by :func:`model_resolution_texts`, switched by TD / DD,
``ed_jax.text.featurizer.combined_texts``) is encoded once with the frozen text encoder and
cached (``ed_jax.text.cache_text_features``); examples carry their feature by index. Text stays
true to the image under the training flip: each example also carries the feature of the
*mirrored* example's text (``text_feature_flipped``: caption and depth sentences rebuilt from
the mirrored labels and embodied depth, where "on the left" becomes "on the right"), which the
pipeline's flip swaps in (``data_pipelines.augment.horizontal_flip``).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import numpy as np
import tensorflow_datasets as tfds

from data_pipelines.input_pipeline import make_input_pipeline, normalize_example
from data_pipelines.kitti.eigen import KittiEigen  # importing it registers the builder
from ed_jax.atomic_file import atomic_file
from ed_jax.cache import cache_key, default_cache_dir
from ed_jax.errors import InputError, read_json_file
from ed_jax.eval import crops, protocols
from ed_jax.eval.metrics import MetricAverager
from ed_jax.geometry.kb_crop import kb_crop
from ed_jax.model_inputs import model_inputs, scene_text
from ed_jax.text.captions import SceneCaptioner, mirror_caption
from ed_jax.text.featurizer import combined_texts

#: Splits of the kitti_eigen builder (the Eigen lists: 23,158 train, 697 test lines).
KITTI_SPLITS = ("train", "test")

#: Stored field → the builder option (``KittiEigenConfig``) that adds it.
FIELD_OPTIONS = {
    "labels": "with_labels=True (the 'with_text' config has it)",
    "embodied_depth": "with_derived=True (with with_labels=True; the 'with_text' config has it)",
    "depth_text": "with_derived=True (with with_labels=True; the 'with_text' config has it)",
    "caption": "captions='captioner' or captions='files' (the 'with_text' config has 'captioner')",
}

# Encoded features a model without embodied depth never reads: left undecoded (a PNG decode
# each is the main cost).
_UNUSED_IMAGES = ("labels",)
# Image-like features skipped when only the texts are read.
_IMAGE_FEATURES = ("image", "depth", "labels", "embodied_depth")
# Records per batched read of the texts.
_READ_CHUNK = 512


def needed_fields(model_config) -> tuple[str, ...]:
    """Stored fields the model reads besides image and depth (ESD, TD, DD switches)."""
    fields = []
    if model_config.use_esd:
        fields.append("labels")  # the embodied depth is computed from them at the model's size
    if model_config.use_td:
        fields.append("caption")
    if model_config.use_dd:
        fields.append("depth_text")
    return tuple(fields)


def check_fields(available, model_config, *, name: str) -> None:
    """Raises one ValueError listing every needed field missing from the data set ``name``."""
    missing = [field for field in needed_fields(model_config) if field not in available]
    if missing:
        options = "; ".join(f"{field}: {FIELD_OPTIONS[field]}" for field in missing)
        raise InputError(
            f"data set {name} lacks the field(s) {missing} that the model reads (use_esd="
            f"{model_config.use_esd}, use_td={model_config.use_td}, use_dd={model_config.use_dd}); "
            f"rebuild it with {options}, e.g. --set data.tfds_config=with_text"
        )


def open_builder(data_dir: str, tfds_config: str):
    """The prepared ``kitti_eigen/<tfds_config>`` builder in ``data_dir`` ("" = TFDS default).

    Raises:
      ValueError: if that data set has not been built there.
    """
    name = f"kitti_eigen/{tfds_config}"
    where = data_dir or "the default TFDS data_dir"
    how = (
        "build it first: tfds.builder('kitti_eigen', config=..., data_dir=...)"
        ".download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=ROOT)); "
        "see README, KITTI Eigen"
    )
    try:
        builder = tfds.builder(name, data_dir=data_dir or None)
    except ValueError as error:  # a custom config name that was never built there
        raise InputError(
            f"data.tfds_config {tfds_config!r}: no data set {name} in {where} ({error}); {how}"
        ) from None
    # A data set of another version was built by another ed_jax (a custom configuration is
    # even opened at the version on disk): its embodied depth or fields may differ from what
    # this code writes, so it is never read (the release notes say what changed).
    current = str(KittiEigen.VERSION)
    if builder.is_prepared() and str(builder.version) == current:
        return builder
    versions = sorted(
        d.name
        for d in pathlib.Path(builder.data_dir).parent.glob("*")
        if d.is_dir() and d.name[:1].isdigit() and (d / "dataset_info.json").is_file()
    )
    if not versions:
        raise InputError(f"data set {name} is not prepared in {where} (data.data_dir); {how}")
    raise InputError(
        f"data set {name} in {where} was built at version(s) {versions}; this ed_jax reads "
        f"{current} ({KittiEigen.RELEASE_NOTES.get(current, 'see its RELEASE_NOTES')}): "
        f"rebuild it; {how}"
    )


def check_split_name(split: str) -> None:
    """Raises a ValueError unless ``split`` is one of :data:`KITTI_SPLITS`."""
    if split not in KITTI_SPLITS:
        raise InputError(
            f"split must be one of {', '.join(KITTI_SPLITS)} for dataset 'kitti_eigen', got "
            f"{split!r}"
            + (" (test_shifted exists only for synthetic_roads)" if split == "test_shifted" else "")
        )


def check_dataset(data_config, model_config, splits) -> object:
    """Opens the configured data set and checks its fields and ``splits`` (before any work).

    Returns:
      The prepared builder.

    Raises:
      ValueError: a split name that kitti_eigen does not have, the data set not built, a field
        the model needs missing (one error for all of them), or a split not built.
    """
    for split in splits:
        check_split_name(split)
    builder = open_builder(data_config.data_dir, data_config.tfds_config)
    label = f"kitti_eigen/{data_config.tfds_config}"
    check_fields(tuple(builder.info.features.keys()), model_config, name=label)
    for split in splits:
        if split not in builder.info.splits:
            raise InputError(
                f"split {split!r} is not in {label} (it has {sorted(builder.info.splits)}); "
                "build it with that split's list (KittiEigenConfig.split_files)"
            )
    return builder


def _text(value) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


@dataclasses.dataclass
class KittiSplit:
    """One split of a prepared ``kitti_eigen`` data set with its per-example text features.

    Attributes:
      name: "kitti_eigen/<config>:<split>" (for messages and cache keys).
      split: "train" or "test".
      source: TFDS data source (random access; label maps left encoded).
      fields: the stored feature names.
      image_paths: [N] example ids (the image path of each Eigen line).
      depth_sources: [N] where each depth map came from ("annotated", "velodyne_raw",
        "velodyne_projected" or "none"; the builder's ``depth_source``).
      texts: [N] combined texts (None for models without text).
      text_features: [N, F] float32 frozen-encoder features, or [N, T] int32 token ids for a
        trained text encoder (``ModelConfig.text_encoder``); None for models without text.
      texts_flipped, text_features_flipped: the same for each example mirrored left-right
        (what a training flip shows; rows equal to the unflipped ones where the text does not
        change, e.g. depth sentences alone).
    """

    name: str
    split: str
    source: object
    fields: tuple[str, ...]
    image_paths: list[str]
    depth_sources: list[str]
    texts: list[str] | None = None
    text_features: np.ndarray | None = None
    texts_flipped: list[str] | None = None
    text_features_flipped: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.source)


def load_kitti_split(
    data_config, model_config, split: str, *, featurizer=None, cache_dir=None
) -> KittiSplit:
    """Opens ``split`` of the configured ``kitti_eigen`` data set and encodes its texts once.

    Args:
      data_config: ``DataConfig`` (``data_dir``, ``tfds_config``).
      model_config: ``ModelConfig`` (the ESD / TD / DD switches decide the needed fields).
      split: "train" or "test".
      featurizer: the frozen ``TextFeaturizer`` (required for models with text).
      cache_dir: text-feature cache folder (None: ``ed_jax.cache.default_cache_dir()``).

    Raises:
      ValueError: unknown split, data set not built, a needed field missing (one error naming
        every missing field and the builder option that adds it), or no featurizer for text.
    """
    builder = check_dataset(data_config, model_config, (split,))
    label = f"kitti_eigen/{data_config.tfds_config}"
    fields = tuple(builder.info.features.keys())
    unused = () if model_config.use_esd else _UNUSED_IMAGES
    skip = {k: tfds.decode.SkipDecoding() for k in unused if k in fields}
    source = builder.as_data_source(split=split, decoders=skip or None)
    if len(source) < 1:
        raise InputError(f"split {split!r} of {label} holds no examples")
    # Texts and ids without decoding a single image (the TFDS features decode lazily per key).
    text_source = builder.as_data_source(
        split=split,
        decoders={k: tfds.decode.SkipDecoding() for k in _IMAGE_FEATURES if k in fields},
    )
    records = []
    for start in range(0, len(text_source), _READ_CHUNK):  # batched reads: one pass, no images
        stop = min(start + _READ_CHUNK, len(text_source))
        records.extend(text_source.__getitems__(list(range(start, stop))))
    image_paths = [_text(r["image_path"]) for r in records]
    out = KittiSplit(
        name=f"{label}:{split}",
        split=split,
        source=source,
        fields=fields,
        image_paths=image_paths,
        depth_sources=[_text(r["depth_source"]) for r in records],
    )
    if not model_config.uses_text:
        return out
    if featurizer is None:
        raise InputError(
            "featurizer is required for a model with text (use_td or use_dd), got None"
        )
    cache_dir = pathlib.Path(cache_dir) if cache_dir else default_cache_dir()
    arrays = model_resolution_texts(builder, split, records, model_config, cache_dir)
    switches = dict(
        use_caption=model_config.use_td,
        use_depth=model_config.use_dd,
        tokenizer=featurizer.tokenizer,
    )
    texts = combined_texts(arrays, **switches)
    texts_flipped = combined_texts(
        {"caption": arrays["caption_flipped"], "depth_text": arrays["depth_text_flipped"]},
        **switches,
    )
    digest = cache_key(
        {
            "dataset": label,
            "split": split,
            "texts": texts[:3],
            "n": len(texts),
            "td": model_config.use_td,
            "dd": model_config.use_dd,
            "preset": featurizer.settings.preset,
        }
    )
    keys = [f"{label}/{split}/{path}" for path in image_paths]
    out.texts = texts
    out.text_features = featurizer.features(keys, texts, cache_dir / f"text_kitti_{digest}.npz")
    out.texts_flipped = texts_flipped
    out.text_features_flipped = out.text_features.copy()
    # Only the texts a flip changes are encoded again (none for depth sentences alone).
    changed = [i for i, (a, b) in enumerate(zip(texts, texts_flipped, strict=True)) if a != b]
    if changed:
        out.text_features_flipped[changed] = featurizer.features(
            [f"{keys[i]}#flipped" for i in changed],
            [texts_flipped[i] for i in changed],
            cache_dir / f"text_kitti_{digest}_flipped.npz",
        )
    return out


def model_resolution_texts(builder, split: str, records, model_config, cache_dir) -> dict:
    """Caption and depth sentences of each example of ``split``, as the model reads them.

    The depth sentences describe the embodied depth the network sees, so they are computed
    by `ed_jax.model_inputs.model_inputs` at the model's input size (KB crop), as `predict`
    computes them; so is a caption the builder made with its label captioner, when its config
    says so. Other captions (from files: another captioner's) are taken as stored. Computed
    once per data set, split and input size, and cached as JSON (``kitti_texts_<key>.json``).

    The same texts of each example mirrored left-right (what the training flip shows) are
    rebuilt from the mirrored labels and embodied depth at the model's size with the same
    captioner, so they are exact by construction; a stored caption is rebuilt from the
    mirrored stored labels when the built-in captioner made it, and mirrored word by word
    otherwise (`mirrored_stored_caption`).

    Args:
      builder: the prepared kitti_eigen builder; split: its split.
      records: the split's records with the stored text fields (images undecoded).
      model_config: the run's `ModelConfig`.
      cache_dir: where the texts are cached.

    Returns:
      {"caption", "depth_text", "caption_flipped", "depth_text_flipped": [N] str each} (""
      for fields switched off and unstored).
    """
    fields = tuple(builder.info.features.keys())
    # Fields switched off need not be stored: they enter T_combined as "".
    stored = {
        key: [_text(r[key]) if key in r else "" for r in records]
        for key in ("caption", "depth_text")
    }
    # Depth sentences name no side (objects by depth rank), so the stored ones hold for the
    # mirrored image too; a stored caption is mirrored word by word.
    stored["caption_flipped"] = [mirror_caption(caption) for caption in stored["caption"]]
    stored["depth_text_flipped"] = list(stored["depth_text"])
    # A data set opened from disk under a custom config name has a generic BuilderConfig: its
    # captions are then taken as stored (they may be another captioner's).
    from_labels = getattr(builder.builder_config, "captions", None) == "captioner"
    # Without labels nothing can be recomputed (nor mirrored but by words).
    if "labels" not in fields:
        return stored
    key = cache_key(
        {
            "dataset": f"kitti_eigen/{builder.builder_config.name}:{builder.version}",
            "split": split,
            "n": len(records),
            "size": list(model_config.image_size),
            "max_depth": model_config.max_depth,
            "captions_from_labels": from_labels,
            "first": _text(records[0]["image_path"]),
        }
    )
    path = pathlib.Path(cache_dir) / f"kitti_texts_{key}.json"
    if path.is_file():
        try:
            cached = read_json_file(path, what="text cache")
            # A cache of an earlier version lacks the mirrored texts: computed again.
            if all(len(cached.get(k, ())) == len(records) for k in stored):
                return cached
        except InputError:
            pass  # unreadable (a kill mid-write by an old version): computed again
    keep = ("image", "K", "plane_normal", "plane_offset", "labels")
    source = builder.as_data_source(
        split=split,
        decoders={
            k: tfds.decode.SkipDecoding() for k in _IMAGE_FEATURES if k in fields and k not in keep
        },
    )
    texts = {key: [] for key in stored}
    for index in range(len(source)):
        example = normalize_example({k: v for k, v in source[index].items() if k in keep})
        inputs = model_inputs(
            example["image"],
            example["K"],
            example["plane_normal"],
            example["plane_offset"],
            example["labels"],
            dataclasses.replace(model_config, use_td=True, use_dd=True),
            crop="kb",
        )
        # The mirrored example's text from its own (mirrored) labels and embodied depth, as
        # the pipeline's flip mirrors them (the captioner is model_inputs' default one).
        mirrored = scene_text(inputs["embodied_depth"][:, ::-1], inputs["labels"][:, ::-1])
        texts["depth_text"].append(inputs["depth_text"])
        texts["depth_text_flipped"].append(mirrored["depth_text"])
        if from_labels:
            texts["caption"].append(inputs["caption"])
            texts["caption_flipped"].append(mirrored["caption"])
        else:
            caption = stored["caption"][index]
            texts["caption"].append(caption)
            texts["caption_flipped"].append(mirrored_stored_caption(caption, example["labels"]))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as file:
        file.write(json.dumps(texts).encode("utf-8"))
    return texts


def mirrored_stored_caption(caption: str, labels: np.ndarray) -> str:
    """The caption of the mirrored frame, for a caption taken as stored.

    A caption the built-in captioner made (it gives the same caption on the stored labels;
    a data set opened under a custom config name does not say) is rebuilt from the mirrored
    labels, exactly; any other (from files: another captioner's) is mirrored word by word.

    Args:
      caption: the stored caption; labels: uint8 [H, W] the stored (full-frame) label map.
    """
    captioner = SceneCaptioner()
    if caption and caption == captioner.caption(labels):
        return captioner.caption(np.asarray(labels)[:, ::-1])
    return mirror_caption(caption)


def resize_sparse_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Downsamples sparse depth: each output cell is the mean of the valid points it covers.

    Bilinear or area resizing would mix the zeros of missing LiDAR points into the depths, and
    nearest sampling would drop most points; a valid-mean keeps every value a real depth.

    Args:
      depth: [H, W] metres, 0 = invalid.
      size: (h, w) with h <= H and w <= W.

    Returns:
      [h, w] float32 metres, 0 where the cell holds no valid point.
    """
    depth = np.asarray(depth, np.float32)
    height, width = depth.shape
    h, w = size
    if (h, w) == (height, width):
        return depth
    if not (1 <= h <= height and 1 <= w <= width):
        raise InputError(f"size must be within the depth's {(height, width)}, got {size}")
    rows = (np.arange(h) * height) // h  # first source row of each output row
    cols = (np.arange(w) * width) // w
    valid = depth > 0
    total = np.add.reduceat(
        np.add.reduceat(np.where(valid, depth, 0).astype(np.float64), rows, 0), cols, 1
    )
    count = np.add.reduceat(np.add.reduceat(valid.astype(np.int32), rows, 0), cols, 1)
    return np.where(count > 0, total / np.maximum(count, 1), 0).astype(np.float32)


def model_input(example: dict, model_config) -> dict:
    """One normalised KITTI example → the model's inputs (KB crop at the model's size).

    The image, K, labels and embodied depth come from `ed_jax.model_inputs.model_inputs`
    (what evaluation and `predict` call too): the embodied depth is computed from the labels
    at the model's resolution, not downsampled from the builder's full-resolution one.

    Args:
      example: ``normalize_example`` output with image uint8 [H, W, 3], depth [H, W] metres,
        K [3, 3], plane_normal [3], plane_offset [] and, for models that read embodied depth,
        labels [H, W] (Cityscapes ids).
      model_config: the run's `ModelConfig` (``image_size`` (h, w), switches, ``max_depth``).

    Returns:
      {"image": uint8 [h, w, 3], "depth": float32 [h, w] metres (0 = invalid),
      "embodied_depth": float32 [h, w] metres (0 when the model does not read it), "K" [3, 3]
      of the resized crop, "plane_normal" [3], "plane_offset" []}.
    """
    h, w = model_config.image_size
    labels = example.get("labels") if model_config.use_esd else None
    # Text comes from the builder's stored caption and depth sentences (encoded once per
    # example), so only the embodied depth is computed here.
    config = dataclasses.replace(model_config, use_td=False, use_dd=False)
    if labels is None:
        config = dataclasses.replace(config, use_esd=False)
    inputs = model_inputs(
        example["image"],
        example["K"],
        example["plane_normal"],
        example["plane_offset"],
        labels,
        config,
        crop="kb",
    )
    depth = kb_crop(np.asarray(example["depth"], np.float32))
    if depth.shape != (h, w):
        depth = resize_sparse_depth(depth, (h, w))
    return {
        "image": inputs["image"],
        "depth": np.ascontiguousarray(depth, np.float32),
        "embodied_depth": inputs["embodied_depth"],
        "K": inputs["K"],
        "plane_normal": np.asarray(example["plane_normal"], np.float32),
        "plane_offset": np.asarray(example["plane_offset"], np.float32),
    }


class KittiExamples:
    """Random-access model inputs of a :class:`KittiSplit` (a grain source).

    ``examples[i]`` is :func:`model_input` of example i plus, for models with text,
    ``text_feature`` [F] (the cached feature of example i), ``text_feature_flipped`` [F] (that
    of the mirrored example, which the pipeline's flip swaps in) and, with ``full_depth``,
    ``depth_full`` [H, W] (the uncropped ground truth the protocols score against).
    """

    def __init__(self, split: KittiSplit, model_config, *, full_depth: bool = False):
        self.split = split
        self.model_config = model_config
        self.full_depth = full_depth
        # Label maps are decoded only for models that compute an embodied depth from them.
        self._skip = () if model_config.use_esd else ("labels",)

    def __len__(self) -> int:
        return len(self.split)

    def __getitem__(self, index: int) -> dict:

        index = int(index)
        raw = self.split.source[index]
        example = normalize_example({k: v for k, v in raw.items() if k not in self._skip})
        out = model_input(example, self.model_config)
        if self.split.text_features is not None:
            # Float features, or int32 token ids for a trained text encoder: kept as they are.
            out["text_feature"] = np.asarray(self.split.text_features[index])
        if self.split.text_features_flipped is not None:
            flipped = self.split.text_features_flipped[index]
            out["text_feature_flipped"] = np.asarray(flipped)
        if self.full_depth:
            out["depth_full"] = np.asarray(example["depth"], np.float32)
        return out


#: Batch keys the train steps read (``ed_jax.train.steps.BATCH_KEYS``).
TRAIN_BATCH_KEYS = ("image", "depth", "embodied_depth", "text_feature")


class KittiBatches:
    """The trainer's view of the grain pipeline: step keys only, a self-checking state.

    ``get_state()`` → {"pipeline": grain's state, "seed", "num_examples"}; ``set_state`` refuses
    a state of another seed or data set size (resuming on a rebuilt data set would silently
    visit other examples).
    """

    def __init__(self, pipeline, *, seed: int, num_examples: int, keys=TRAIN_BATCH_KEYS):
        self.pipeline = pipeline
        self.seed = int(seed)
        self.num_examples = int(num_examples)
        self.keys = tuple(keys)

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        batch = next(self.pipeline)
        return {k: batch[k] for k in self.keys if k in batch}

    def get_state(self) -> dict:
        return {
            "pipeline": self.pipeline.get_state(),
            "seed": self.seed,
            "num_examples": self.num_examples,
        }

    def set_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "pipeline" not in state:
            raise InputError(
                f"state must be a KittiBatches.get_state() dict, got {str(state)[:80]!r} (was the "
                "checkpoint written by a run on another data set?)"
            )
        if int(state["seed"]) != self.seed or int(state["num_examples"]) != self.num_examples:
            raise InputError(
                f"iterator state of seed {state['seed']} over {state['num_examples']} examples "
                f"cannot resume seed {self.seed} over {self.num_examples} examples (data set "
                "rebuilt?); use a new --workdir"
            )
        self.pipeline.set_state(state["pipeline"])


def make_train_batches(
    split: KittiSplit,
    *,
    model_config,
    batch_size: int,
    seed: int,
    shard_index: int = 0,
    shard_count: int = 1,
    num_threads: int = 2,
) -> KittiBatches:
    """Endless shuffled, augmented training batches of ``split`` at ``image_size``.

    Args:
      split: from :func:`load_kitti_split`.
      model_config: the run's `ModelConfig` (input size, switches).
      batch_size: examples per batch on this process.
      seed: shuffling and augmentation seed.
      shard_index, shard_count: this process's share (multi-host).
      num_threads: grain read threads.

    Returns:
      :class:`KittiBatches` yielding {"image": float32 [B, h, w, 3] in [0, 1],
      "depth", "embodied_depth": float32 [B, h, w] metres, "text_feature": [B, F] (text models)}.
    """
    if batch_size > len(split) // shard_count:
        raise InputError(
            f"batch_size {batch_size} exceeds the {len(split) // shard_count} training examples "
            f"of {split.name} on this process"
        )
    examples = KittiExamples(split, model_config)
    pipeline = make_input_pipeline(
        examples,
        batch_size=batch_size,
        seed=seed,
        train=True,
        crop=None,  # KittiExamples made every example image_size (KB crop, then resize)
        flip=True,
        color=True,
        # Stored fields only; model_input gives every example an embodied_depth (zeros where
        # the model does not read one), so the steps always find the key.
        derived="cached",
        keys=(*TRAIN_BATCH_KEYS, "K", "plane_normal", "plane_offset"),
        shard_index=shard_index,
        shard_count=shard_count,
        num_threads=num_threads,
    )
    return KittiBatches(pipeline, seed=seed, num_examples=len(split))


def scored_indices(split: KittiSplit) -> tuple[list[int], str]:
    """(indices of the examples a benchmark scores, the ground truth they use).

    The Eigen benchmark scores the frames with annotated ground truth (652 of the 697 test
    lines); the builder stores a raw LiDAR scan for the others (``depth_source="auto"``), which
    would mix two kinds of ground truth in one mean. So: the annotated frames when the split has
    any, otherwise (a data set built with ``depth_source="velodyne_raw"`` or
    ``"velodyne_projected"``, the older raw-LiDAR protocol) every frame with a depth map.
    """
    annotated = [i for i, s in enumerate(split.depth_sources) if s == "annotated"]
    if annotated:
        return annotated, "annotated"
    kinds = sorted({s for s in split.depth_sources if s != "none"})
    return [i for i, s in enumerate(split.depth_sources) if s != "none"], "+".join(kinds)


def evaluate_kitti(run, state, split: KittiSplit, *, figure_examples: int = 0):
    """Scores the image branch on a KITTI split with the run's protocol.

    Each scored frame (:func:`scored_indices`) is cut to the KB crop
    and resized to ``model.image_size`` as in training; the prediction [h, w] is resized
    bilinearly back to the 352×1216 crop, and the protocol pastes it into the full-resolution
    ground truth (Garg "full" variant) or cuts the ground truth to the crop ("kb" variant).

    Args:
      run, state: the trained run.
      split: a ``KittiSplit`` (:func:`load_kitti`).
      figure_examples: how many of the first scored frames to return for figures.

    Returns:
      (result dict with dataset, protocol, num_images, metrics, ground_truth and input, and
      "embodied_prior" (the embodied depth input scored the same way) for models with ESD;
      figure arrays {image uint8, depth, embodied_depth [k, h, w] (+ text_feature)},
      figure predictions [k, h, w] metres).
    """
    config = run.config
    protocol = protocols.get_protocol(config.data.eval_protocol)
    indices, gt_kind = scored_indices(split)
    if not indices:
        raise InputError(f"{split.name} has no frame with ground truth to score")
    examples = KittiExamples(split, config.model, full_depth=True)
    batch_size = min(8, len(indices))
    predictor = run.predictor(batch_size)
    keys = ["image", "depth", "embodied_depth"] + (
        ["text_feature"] if config.model.uses_text else []
    )
    averager = MetricAverager()
    # The embodied prior alone, scored like the prediction (resized to the KB crop, pasted
    # into the frame); only a model that reads it has one (otherwise the field is zeros).
    prior = MetricAverager() if config.model.use_esd else None
    figure_arrays: dict[str, list] = {k: [] for k in keys}
    figure_preds = []
    for start in range(0, len(indices), batch_size):
        items = [examples[i] for i in indices[start : start + batch_size]]
        arrays = {k: np.stack([item[k] for item in items]) for k in keys}
        preds = predictor.image_depth(state, arrays)  # [b, h, w] metres
        kb_preds = [protocols.resize_depth(p, *crops.KB_CROP_HW) for p in preds]
        gts = [item["depth_full"] for item in items]
        protocols.evaluate_batch(protocol, kb_preds, gts, averager)
        if prior is not None:
            kb_prior = [
                protocols.resize_depth(e, *crops.KB_CROP_HW) for e in arrays["embodied_depth"]
            ]
            protocols.evaluate_batch(protocol, kb_prior, gts, prior)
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
    if prior is not None:
        result["embodied_prior"] = prior.result()
    if not figure_preds:
        return result, {}, np.zeros((0, *config.model.image_size), np.float32)
    return result, {k: np.stack(v) for k, v in figure_arrays.items()}, np.stack(figure_preds)


class KittiSource:
    """A prepared ``kitti_eigen`` TFDS data set as a run's data source.

    Training streams augmented batches through the grain pipeline, sharded over processes;
    evaluation scores the annotated frames of a split with ``data.eval_protocol``.

    Args:
      config: the run's `ExperimentConfig` (``data.data_dir``, ``data.tfds_config``).
    """

    eval_splits = ("test",)

    def __init__(self, config):
        self.config = config
        # open_builder reads no other version, so this needs no second look at the data set.
        self.version = f"kitti_eigen/{config.data.tfds_config}:{KittiEigen.VERSION}"

    def check(self, splits) -> None:
        check_dataset(self.config.data, self.config.model, tuple(splits))

    def split(self, split: str, featurizer) -> KittiSplit:
        """``split`` of the configured data set with its text features."""
        return load_kitti_split(
            self.config.data,
            self.config.model,
            split,
            featurizer=featurizer,
            cache_dir=self.config.data.cache_dir or None,
        )

    def train_batches(self, featurizer, *, batch_size, shard_index=0, shard_count=1, log=print):
        began = time.perf_counter()
        train = self.split("train", featurizer)
        batches = make_train_batches(
            train,
            model_config=self.config.model,
            batch_size=batch_size,
            seed=self.config.seed,
            shard_index=shard_index,
            shard_count=shard_count,
        )
        log(
            f"data: {len(train)} training examples of {train.name} ready in "
            f"{time.perf_counter() - began:.1f} s"
        )
        return batches

    def evaluate(self, run, state, split, featurizer, *, figure_examples: int = 0):
        return evaluate_kitti(
            run, state, self.split(split, featurizer), figure_examples=figure_examples
        )
