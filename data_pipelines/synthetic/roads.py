"""TFDS builder `synthetic_roads`: the synthetic road scenes stored as array_record (no TF).

    import data_pipelines  # registers the builders
    source = tfds.data_source("synthetic_roads", split="train", data_dir=DIR)

builds the default configuration on first use (well under a minute on 2 cores) and returns a
random-access source for `make_input_pipeline`. Other sizes: `synthetic_roads/tiny` (tests),
`synthetic_roads/kitti_resolution` (375 × 1242), or any `SyntheticRoadsConfig` passed as
`tfds.builder("synthetic_roads", config=SyntheticRoadsConfig(...), data_dir=DIR)`.

Embodied depth and text are computed once per example while building (as the paper does
offline) when the config asks for them.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import tensorflow_datasets as tfds

from data_pipelines.synthetic.examples import generate_example
from data_pipelines.synthetic.scene import SPLITS, SceneConfig
from ed_jax.errors import InputError


@dataclasses.dataclass
class SyntheticRoadsConfig(tfds.core.BuilderConfig):
    """One configuration of the synthetic dataset.

    Attributes:
      image_size: (H, W) of every example.
      split_sizes: examples per split (train, val, test, test_shifted).
      seed: dataset seed.
      with_derived: store embodied_depth, caption and depth_text (computed while building).
      max_depth: metres, passed to the embodied depth.
    """

    image_size: tuple[int, int] = (96, 320)
    split_sizes: dict = dataclasses.field(
        default_factory=lambda: {"train": 256, "val": 32, "test": 64, "test_shifted": 64}
    )
    seed: int = 0
    with_derived: bool = True
    max_depth: float = 80.0


class SyntheticRoads(tfds.core.GeneratorBasedBuilder):
    """Procedural road scenes with exact depth, labels, instances, camera and ground plane."""

    VERSION = tfds.core.Version("1.3.0")
    RELEASE_NOTES = {
        "1.0.0": "First release.",
        "1.1.0": "Cars parked in the camera's own lane stand >= 7 m ahead (they could surround"
        " the camera).",
        "1.2.0": "embodied depth: upright objects cut by the bottom border take the bottom"
        " row's plane depth (their contact lies below the image), not an inpainted one.",
        "1.3.0": "prior_labels, prior_plane_normal, prior_plane_offset: what the embodied depth"
        " and text read (ESPNetv2-like labels, nominal camera); KITTI-calibrated camera spread;"
        " ground only nearly a plane (kerbs, camber, vertical curves, rising terrain).",
    }
    BUILDER_CONFIGS = [
        SyntheticRoadsConfig(name="default", description="96 x 320, the CPU training size."),
        SyntheticRoadsConfig(
            name="tiny",
            description="48 x 160, a handful of examples (tests).",
            image_size=(48, 160),
            split_sizes={"train": 8, "val": 4, "test": 4, "test_shifted": 4},
        ),
        SyntheticRoadsConfig(
            name="kitti_resolution",
            description="375 x 1242 like KITTI, few examples.",
            image_size=(375, 1242),
            split_sizes={"train": 64, "val": 16, "test": 32, "test_shifted": 32},
        ),
    ]
    DEFAULT_CONFIG_NAME = "default"

    def __init__(self, **kwargs):
        # Random access (grain, tfds.data_source) needs array_record; no TensorFlow involved.
        kwargs.setdefault("file_format", "array_record")
        super().__init__(**kwargs)

    def _info(self) -> tfds.core.DatasetInfo:
        height, width = self.builder_config.image_size

        def image_tensor(dtype):
            # Raw bytes: TFDS's default proto float lists cost ~11 ms per 96 × 320 map.
            return tfds.features.Tensor(
                shape=(height, width), dtype=dtype, encoding=tfds.features.Encoding.BYTES
            )

        features = {
            "index": tfds.features.Scalar(dtype=np.int64),
            "image": tfds.features.Image(shape=(height, width, 3), encoding_format="png"),
            "depth": image_tensor(np.float32),
            "sparse_depth": image_tensor(np.float32),
            "labels": image_tensor(np.uint8),
            "instances": image_tensor(np.int32),
            "K": tfds.features.Tensor(shape=(3, 3), dtype=np.float32),
            "plane_normal": tfds.features.Tensor(shape=(3,), dtype=np.float32),
            "plane_offset": tfds.features.Scalar(dtype=np.float32),
            "camera_height": tfds.features.Scalar(dtype=np.float32),
            "camera_pitch": tfds.features.Scalar(dtype=np.float32),
            "camera_roll": tfds.features.Scalar(dtype=np.float32),
            "prior_labels": image_tensor(np.uint8),
            "prior_plane_normal": tfds.features.Tensor(shape=(3,), dtype=np.float32),
            "prior_plane_offset": tfds.features.Scalar(dtype=np.float32),
            "objects": tfds.features.Sequence(
                {
                    "label": tfds.features.Scalar(dtype=np.int32),
                    "instance": tfds.features.Scalar(dtype=np.int32),
                    "shape": tfds.features.Scalar(dtype=np.int32),
                    "position": tfds.features.Tensor(shape=(3,), dtype=np.float32),
                    "size": tfds.features.Tensor(shape=(3,), dtype=np.float32),
                    "yaw": tfds.features.Scalar(dtype=np.float32),
                    "pixel_count": tfds.features.Scalar(dtype=np.int32),
                }
            ),
        }
        if self.builder_config.with_derived:
            features["embodied_depth"] = image_tensor(np.float32)
            features["caption"] = tfds.features.Text()
            features["depth_text"] = tfds.features.Text()
        return tfds.core.DatasetInfo(
            builder=self,
            description=__doc__,
            features=tfds.features.FeaturesDict(features),
            homepage="https://github.com/ed_jax/ed_jax",
            citation="Synthetic data of ed_jax; no external source.",
            # Keep record i = example i (TFDS would otherwise shuffle by key hash on writing).
            disable_shuffling=True,
        )

    def _split_generators(self, dl_manager):
        del dl_manager
        sizes = self.builder_config.split_sizes
        unknown = set(sizes) - set(SPLITS)
        if unknown:
            raise InputError(f"split_sizes has unknown splits {sorted(unknown)}")
        return {split: self._generate_examples(split, int(n)) for split, n in sizes.items()}

    def _generate_examples(self, split: str, num_examples: int):
        config = self.builder_config
        scene_config = SceneConfig(image_size=tuple(config.image_size))
        for index in range(num_examples):
            example = generate_example(
                index,
                split=split,
                seed=config.seed,
                config=scene_config,
                embodied=config.with_derived,
                text=config.with_derived,
            )
            yield index, encode_for_tfds(example, index)


def encode_for_tfds(example: dict, index: int) -> dict:
    """An example from `generate_example` in the form the TFDS features encode without TF."""
    ok, png = cv2.imencode(".png", np.ascontiguousarray(example["image"][..., ::-1]))
    if not ok:
        raise InputError("PNG encoding of the image failed")
    out = {key: value for key, value in example.items() if key != "image"}
    out["image"] = png.tobytes()
    out["index"] = np.int64(index)
    return out
