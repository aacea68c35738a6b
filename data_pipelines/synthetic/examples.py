"""Synthetic road-scene examples: one by index, or many straight into NumPy arrays.

`generate_example(index, split=..., seed=...)` is a pure function of its arguments: the same
(seed, split, index, config) always gives identical bytes, whatever order examples are made in.
`SyntheticSource` wraps it as a random-access source for `make_input_pipeline` (generating on
the fly), and `generate_arrays` fills stacked arrays without TFDS for fast in-memory training.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from data_pipelines.synthetic.derived_fields import add_derived_fields
from data_pipelines.synthetic.label_noise import apply_label_noise
from data_pipelines.synthetic.prior_camera import prior_plane
from data_pipelines.synthetic.render import render_scene
from data_pipelines.synthetic.scene import (
    SceneConfig,
    sample_scene,
    split_config,
    split_seed,
)
from ed_jax.errors import InputError
from ed_jax.experiment.config import check_prior_settings

# Keys whose arrays have the same shape in every example of a config (stackable).
DENSE_KEYS = (
    "image",
    "depth",
    "sparse_depth",
    "labels",
    "instances",
    "K",
    "plane_normal",
    "plane_offset",
    "camera_height",
    "camera_pitch",
    "camera_roll",
    "prior_labels",
    "prior_plane_normal",
    "prior_plane_offset",
)
OBJECT_KEYS = ("label", "instance", "shape", "position", "size", "yaw", "pixel_count")


def generate_example(
    index: int,
    *,
    split: str = "train",
    seed: int = 0,
    config: SceneConfig | None = None,
    embodied: bool = False,
    text: bool = False,
    prior_camera: str = "nominal",
    label_noise: str = "espnetv2",
) -> dict[str, Any]:
    """Renders example `index` of `split`.

    Args:
      index: >= 0.
      split: "train", "val", "test" or "test_shifted" (cameras outside the training range).
      seed: dataset seed; the splits draw independent streams from it.
      config: scene distribution before the split's overrides (default: SceneConfig()).
      embodied: also compute `embodied_depth` (needs `ed_jax.embodied`).
      text: also compute `caption` and `depth_text` (needs `ed_jax.text`).
      prior_camera: the plane the embodied depth and text assume, one of
        `data_pipelines.synthetic.prior_camera.PRIOR_CAMERAS` ("nominal": 1.65 m, level).
      label_noise: the labels they read, one of `label_noise.LABEL_NOISE_MODES`
        ("espnetv2": the renderer's labels through the fitted segmenter-noise model, objects
        from their connected components; "none": the exact labels and instances).

    Returns:
      dict with
        image [H, W, 3] uint8 RGB; depth [H, W] float32 z-depth metres (0 = sky);
        sparse_depth [H, W] float32 (LiDAR-like scan lines, 0 = none); labels [H, W] uint8
        Cityscapes ids; instances [H, W] int32 (label*1000+k on things, else 0);
        K [3, 3] float32; plane_normal [3] float32 (camera frame, towards the ground);
        plane_offset [] float32 (camera height, metres); camera_height, camera_pitch,
        camera_roll [] float32 (metres, radians; pitch > 0 looks down);
        objects: dict of [N] / [N, 3] arrays, one row per visible primitive: label, instance,
        shape (0 box, 1 vertical cylinder), position (camera-frame centre, metres), size
        (width, height, length, metres), yaw (radians about the road vertical), pixel_count;
        prior_labels [H, W] uint8 (the labels the embodied prior and the text read),
        prior_plane_normal [3] float32 and prior_plane_offset [] float32 metres (the plane
        they assume; `labels`, `plane_normal` and `plane_offset` stay the truth);
        and, when asked for, embodied_depth [H, W] float32, caption str, depth_text str.
    """
    check_prior_settings(prior_camera, label_noise)
    scene_config = split_config(split, config)
    rng = np.random.default_rng(split_seed(split, seed, index))
    scene = sample_scene(rng, scene_config)
    rendered = render_scene(
        scene,
        rng,
        lidar_beams=scene_config.lidar_beams,
        lidar_dropout=scene_config.lidar_dropout,
        lidar_max_range=scene_config.lidar_max_range,
    )
    example = {
        "image": rendered.image,
        "depth": rendered.depth,
        "sparse_depth": rendered.sparse_depth,
        "labels": rendered.labels,
        "instances": rendered.instances,
        "K": scene.K.astype(np.float32),
        "plane_normal": scene.plane_normal.astype(np.float32),
        "plane_offset": np.float32(scene.plane_offset),
        "camera_height": np.float32(scene.camera_height),
        "camera_pitch": np.float32(scene.camera_pitch),
        "camera_roll": np.float32(scene.camera_roll),
        "objects": object_table(scene, rendered.owner),
    }
    example.update(
        prior_fields(
            example,
            split=split,
            seed=seed,
            index=index,
            prior_camera=prior_camera,
            label_noise=label_noise,
            instances=rendered.instances,
        )
    )
    return add_derived_fields(example, embodied=embodied, text=text)


def prior_fields(
    truth: dict[str, Any],
    *,
    split: str,
    seed: int,
    index: int,
    prior_camera: str,
    label_noise: str,
    instances: np.ndarray | None = None,
) -> dict[str, Any]:
    """What a camera-only system would see of example `index`: its segmenter's labels and the
    plane it assumes (the `prior_*` fields of `generate_example`).

    Args:
      truth: the rendered example's `labels`, `plane_normal` and `plane_offset` (and, for
        the ``estimated`` prior camera, its `image` and `K`).
      split, seed, index: the example (its random streams).
      prior_camera, label_noise: as in `generate_example`.
      instances: the renderer's instance map, kept as `prior_instances` only when
        `label_noise` is "none".

    Returns:
      {"prior_plane_normal", "prior_plane_offset", "prior_labels"[, "prior_instances"]}.
    """
    # Streams of their own (children of the example's seed), so the render does not depend on
    # the prior settings and the camera errors do not depend on the label noise.
    noise_seed, camera_seed = split_seed(split, seed, index).spawn(2)
    out = {}
    if label_noise == "none":
        out["prior_labels"] = truth["labels"]
        if instances is not None:
            out["prior_instances"] = instances
    else:
        out["prior_labels"] = apply_label_noise(truth["labels"], np.random.default_rng(noise_seed))
    # The estimated plane reads what the prior reads: the image and the segmenter's labels.
    out["prior_plane_normal"], out["prior_plane_offset"] = prior_plane(
        prior_camera,
        truth["plane_normal"],
        truth["plane_offset"],
        np.random.default_rng(camera_seed),
        image=truth.get("image"),
        labels=out["prior_labels"],
        K=truth.get("K"),
    )
    return out


def object_table(scene, owner: np.ndarray) -> dict[str, np.ndarray]:
    """The visible primitives of `scene` as arrays (see `generate_example`)."""
    counts = np.bincount(owner[owner >= 0].ravel(), minlength=len(scene.primitives))
    visible = [i for i in range(len(scene.primitives)) if counts[i] > 0]
    rows = [scene.primitives[i] for i in visible]
    centres = np.array([p.centre for p in rows]).reshape(-1, 3)
    camera_centres = (centres - scene.camera_position) @ scene.rotation.T
    return {
        "label": np.array([p.label for p in rows], np.int32),
        "instance": np.array([p.instance for p in rows], np.int32),
        "shape": np.array([0 if p.shape == "box" else 1 for p in rows], np.int32),
        "position": camera_centres.astype(np.float32).reshape(-1, 3),
        "size": (np.array([p.half_size for p in rows]).reshape(-1, 3) * 2).astype(np.float32),
        "yaw": np.array([p.yaw for p in rows], np.float32),
        "pixel_count": counts[visible].astype(np.int32),
    }


@dataclasses.dataclass(frozen=True)
class SyntheticSource:
    """Random-access source of synthetic examples, rendered when indexed (grain-compatible).

    Attributes:
      num_examples: length of the source.
      split, seed, config, embodied, text, prior_camera, label_noise: as in
        `generate_example`.
    """

    num_examples: int
    split: str = "train"
    seed: int = 0
    config: SceneConfig | None = None
    embodied: bool = False
    text: bool = False
    prior_camera: str = "nominal"
    label_noise: str = "espnetv2"

    def __post_init__(self):
        if self.num_examples < 1:
            raise InputError(f"num_examples must be >= 1, got {self.num_examples}")
        split_config(self.split, self.config)  # validates the split name
        check_prior_settings(self.prior_camera, self.label_noise)

    def __len__(self) -> int:
        return self.num_examples

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < self.num_examples:
            raise IndexError(f"index {index} out of range for {self.num_examples} examples")
        return generate_example(
            index,
            split=self.split,
            seed=self.seed,
            config=self.config,
            embodied=self.embodied,
            text=self.text,
            prior_camera=self.prior_camera,
            label_noise=self.label_noise,
        )


@dataclasses.dataclass(frozen=True)
class ArraySource:
    """Random-access source over stacked arrays (from `generate_arrays`), grain-compatible.

    Attributes:
      arrays: key -> [N, ...] array (string fields as [N] str arrays).
    """

    arrays: dict[str, np.ndarray]

    def __post_init__(self):
        lengths = {key: len(value) for key, value in self.arrays.items()}
        if not lengths or len(set(lengths.values())) != 1:
            raise InputError(f"arrays must be non-empty and of one length, got {lengths}")

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} examples")
        return {key: value[index] for key, value in self.arrays.items()}


def generate_arrays(
    num_examples: int,
    *,
    split: str = "train",
    seed: int = 0,
    config: SceneConfig | None = None,
    start: int = 0,
    embodied: bool = False,
    text: bool = False,
    num_workers: int = 1,
    prior_camera: str = "nominal",
    label_noise: str = "espnetv2",
) -> dict[str, np.ndarray]:
    """Examples start .. start + num_examples − 1 stacked into arrays (no TFDS, no files).

    Args:
      num_examples: >= 1.
      split, seed, config, embodied, text, prior_camera, label_noise: as in
        `generate_example`.
      start: index of the first example.
      num_workers: processes rendering in parallel (each example depends only on its index,
        so the arrays are identical for any number of workers).

    Returns:
      key -> [N, ...] array for the dense keys (and embodied_depth, caption, depth_text when
      asked for; captions as a [N] str array). The variable-length object lists are left out.
    """
    if num_examples < 1:
        raise InputError(f"num_examples must be >= 1, got {num_examples}")
    if num_workers < 1:
        raise InputError(f"num_workers must be >= 1, got {num_workers}")
    options = {
        "split": split,
        "seed": seed,
        "config": config,
        "embodied": embodied,
        "text": text,
        "prior_camera": prior_camera,
        "label_noise": label_noise,
    }
    if num_workers == 1 or num_examples < 2 * num_workers:
        return _generate_chunk(start, num_examples, options)
    import concurrent.futures
    import multiprocessing

    # A few chunks per worker balance scenes of unequal cost; "spawn" is safe after JAX has
    # started threads in this process (fork is not).
    chunks = min(num_examples, num_workers * 4)
    bounds = np.linspace(0, num_examples, chunks + 1).astype(int)
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(num_workers, mp_context=context) as pool:
        futures = [
            pool.submit(_generate_chunk, start + lo, hi - lo, options)
            for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)
            if hi > lo
        ]
        parts = [future.result() for future in futures]
    return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}


def _generate_chunk(start: int, count: int, options: dict) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for offset in range(count):
        example = generate_example(start + offset, **options)
        keys = [k for k in (*DENSE_KEYS, "embodied_depth") if k in example]
        if not arrays:
            for key in keys:
                value = np.asarray(example[key])
                arrays[key] = np.empty((count, *value.shape), value.dtype)
        for key in keys:
            arrays[key][offset] = example[key]
        for key in ("caption", "depth_text"):
            if key in example:
                arrays.setdefault(key, np.empty(count, object))[offset] = example[key]
    for key in ("caption", "depth_text"):
        if key in arrays:
            arrays[key] = arrays[key].astype(str)
    return arrays
