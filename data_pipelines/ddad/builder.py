"""TFDS builder ``ddad``: DDAD camera frames with ground truth, camera, embodied depth, text.

Each example is one camera image of one DDAD sample:

========================  =====================================================================
feature                   meaning
========================  =====================================================================
image                     RGB uint8 [h, w, 3] resized to ``config.image_size`` (384×640), PNG
depth                     LiDAR z-depth float32 [h, w] metres (0 = none), rendered at the input
                          size with the resized K, self-occlusion masked
depth_full                the benchmark ground truth float32 [1216, 1936] at full resolution:
                          the evaluation resizes predictions to it
labels                    Cityscapes label ids uint8 [h, w] (zeros without embodied)
embodied_depth            embodied scene depth float32 [h, w] metres (zeros without embodied)
K, K_full                 [3, 3] float32 intrinsics at the input and the full size
plane_normal              [3] float32, road normal in the camera frame (towards the road)
plane_offset              float32, camera height above the road (m), from the extrinsics
camera_to_vehicle         [4, 4] float32 extrinsics
caption, depth_text       scene caption and per-object depth sentences ("" when disabled)
camera, scene, timestamp  strings; sample_index int32
========================  =====================================================================

Depth maps and labels are stored exactly, as zlib-compressed tensors (the sparse LiDAR maps
shrink to ~30–40 kB, as small as 16-bit PNGs; the dense embodied map is ~400 kB), so decoded
examples have the dtypes and shapes of the synthetic data set's. Read with
``builder.as_data_source(split)``; no TensorFlow is needed.
"""

from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np
import tensorflow_datasets as tfds

from data_pipelines.ddad.embodied import (
    DDAD_MAX_DEPTH,
    ddad_segmenter_from_spec,
    frame_embodied_stages,
    resize_labels,
)
from data_pipelines.ddad.frames import (
    DDAD_FULL_SIZE,
    DDAD_INPUT_SIZE,
    DdadFrame,
    find_scene_dataset,
    iter_ddad_frames,
    resize_rgb,
)
from ed_jax.errors import InputError
from ed_jax.eval.ddad_protocol import DDAD_CAMERAS
from ed_jax.model_inputs import scene_text

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
DDAD cannot be downloaded automatically (licence CC BY-NC-SA 4.0, Toyota Research Institute).
1. Download `DDAD.tar` from https://github.com/TRI-ML/DDAD (the "train+val" archive, ~257 GB)
   and extract it into the manual directory (by default ~/tensorflow_datasets/downloads/manual/).
2. Optionally add the self-occlusion masks of TRI-ML/vidar (`data/masks/ddad/01.png` ...) as
   `masks/` so the ego car is removed from the ground truth (the benchmark does).
The manual directory must then look like this:

    <manual_dir>/
      ddad_train_val/
        ddad.json                          # scene dataset: splits "0" (train), "1" (val)
        000000/
          scene_<sha1>.json
          calibration/<sha1>.json
          rgb/CAMERA_01/<timestamp>.png    # also CAMERA_05, 06, 07, 08, 09
          point_cloud/LIDAR/<timestamp>.npz
          ...
        ...
        000199/
      masks/                               # optional
        01.png 05.png 06.png 07.png 08.png 09.png

Embodied depth needs a Cityscapes segmenter: the bundled ESPNetv2 by default
(`segmenter="espnetv2"`), or pass `segmenter="onnx:PATH"` (or "files:DIR" for label PNGs at each
image's path relative to ddad_train_val/) to the builder, or use the config `ddad/no_embodied`.
"""


@dataclasses.dataclass(eq=False)
class DdadConfig(tfds.core.BuilderConfig):
    """What a DDAD build contains.

    Attributes:
      cameras: camera names to include (a camera missing from a sample is skipped).
      image_size: (height, width) of ``image``, ``depth``, ``labels`` and ``embodied_depth``.
      embodied: compute labels and embodied depth (needs a segmenter).
      captions: compute ``caption`` and ``depth_text`` (needs ``embodied``).
      max_depth: cap of the embodied depth, metres.
      fill: hole filling of the embodied scene stage ("fast" or "telea").
    """

    cameras: tuple[str, ...] = DDAD_CAMERAS
    image_size: tuple[int, int] = DDAD_INPUT_SIZE
    embodied: bool = True
    captions: bool = True
    max_depth: float = DDAD_MAX_DEPTH
    fill: str = "fast"

    def __post_init__(self):
        if not self.cameras:
            raise InputError(f"cameras must name at least one camera, got {self.cameras!r}")
        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            raise InputError(f"image_size must be (height, width) > 0, got {self.image_size!r}")
        if self.captions and not self.embodied:
            raise InputError("captions need embodied=True (they describe the embodied depth)")


def _png(array: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", array)
    if not ok:
        raise InputError(f"could not PNG-encode an array of {array.dtype} {array.shape}")
    return encoded.tobytes()


def _resolve_segmenter(segmenter, root: pathlib.Path):
    """A Segmenter from an object, "espnetv2", "onnx:PATH" or "files:DIR" (DIR mirrors the
    image tree)."""
    if segmenter is None or hasattr(segmenter, "segment"):
        return segmenter
    if not isinstance(segmenter, str):
        raise InputError(f"segmenter must be a Segmenter or a spec string, got {segmenter!r}")
    return ddad_segmenter_from_spec(segmenter, root)


class Ddad(tfds.core.GeneratorBasedBuilder):
    """DDAD (Dense Depth for Automated Driving) frames for depth training and evaluation.

    Args:
      segmenter: a ``Segmenter`` or spec ("espnetv2", the default; "onnx:PATH"; "files:DIR")
        for the embodied depth.
      **kwargs: ``tfds.core.GeneratorBasedBuilder`` arguments (config, data_dir, ...).
    """

    VERSION = tfds.core.Version("1.1.0")
    RELEASE_NOTES = {
        "1.0.0": "DGP reader, LiDAR ground truth, embodied depth, captions.",
        "1.1.0": "embodied depth: upright objects cut by the bottom border take the bottom"
        " row's plane depth (their contact lies below the image), not an inpainted one.",
    }
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        DdadConfig(name="default", description="Cameras 01/05/06/09, 384×640, embodied, text."),
        DdadConfig(
            name="no_embodied",
            description="Cameras 01/05/06/09, 384×640, RGB + ground truth only.",
            embodied=False,
            captions=False,
        ),
    ]
    DEFAULT_CONFIG_NAME = "default"

    def __init__(self, *, segmenter="espnetv2", **kwargs):
        self._segmenter_spec = segmenter
        # array_record is written and read without TensorFlow (tfrecord needs it).
        kwargs.setdefault("file_format", "array_record")
        super().__init__(**kwargs)

    def _info(self) -> tfds.core.DatasetInfo:
        height, width = self.builder_config.image_size
        zlib = tfds.features.Encoding.ZLIB

        def depth_map(shape):
            return tfds.features.Tensor(shape=shape, dtype=np.float32, encoding=zlib)

        features = tfds.features.FeaturesDict(
            {
                "image": tfds.features.Image(shape=(height, width, 3), encoding_format="png"),
                "depth": depth_map((height, width)),
                "depth_full": depth_map(DDAD_FULL_SIZE),
                "labels": tfds.features.Tensor(
                    shape=(height, width), dtype=np.uint8, encoding=zlib
                ),
                "embodied_depth": depth_map((height, width)),
                "K": tfds.features.Tensor(shape=(3, 3), dtype=np.float32),
                "K_full": tfds.features.Tensor(shape=(3, 3), dtype=np.float32),
                "plane_normal": tfds.features.Tensor(shape=(3,), dtype=np.float32),
                "plane_offset": tfds.features.Scalar(dtype=np.float32),
                "camera_to_vehicle": tfds.features.Tensor(shape=(4, 4), dtype=np.float32),
                "caption": tfds.features.Text(),
                "depth_text": tfds.features.Text(),
                "camera": tfds.features.Text(),
                "scene": tfds.features.Text(),
                "timestamp": tfds.features.Text(),
                "sample_index": tfds.features.Scalar(dtype=np.int32),
            }
        )
        # DatasetInfo directly: dataset_info_from_configs needs the builder's package
        # metadata files, which this in-repo builder does not ship.
        return tfds.core.DatasetInfo(
            builder=self,
            description=__doc__,
            features=features,
            homepage="https://github.com/TRI-ML/DDAD",
            citation=(
                "@inproceedings{packnet, author = {Vitor Guizilini and Rares Ambrus and "
                "Sudeep Pillai and Allan Raventos and Adrien Gaidon}, title = {3D Packing for "
                "Self-Supervised Monocular Depth Estimation}, booktitle = {CVPR}, year = {2020}}"
            ),
            license="CC BY-NC-SA 4.0",
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        manual_dir = pathlib.Path(dl_manager.manual_dir)
        root = manual_dir / "ddad_train_val"
        scene_dataset = find_scene_dataset(root if root.is_dir() else manual_dir)
        masks_dir = manual_dir / "masks"
        masks_dir = masks_dir if masks_dir.is_dir() else None
        segmenter = None
        if self.builder_config.embodied:
            segmenter = _resolve_segmenter(self._segmenter_spec, scene_dataset.parent)
            if segmenter is None:
                raise InputError(
                    "segmenter is required for the embodied config, got None; pass "
                    "segmenter='onnx:PATH' or use the 'no_embodied' config"
                )
        splits = {"train": tfds.Split.TRAIN, "val": tfds.Split.VALIDATION}
        return {
            tfds_split: self._generate_examples(scene_dataset, split, masks_dir, segmenter)
            for split, tfds_split in splits.items()
        }

    def _generate_examples(self, scene_dataset, split, masks_dir, segmenter):
        config = self.builder_config
        frames = iter_ddad_frames(scene_dataset, split, config.cameras, masks_dir=masks_dir)
        for frame in frames:
            yield f"{split}/{frame.key}", self._example(frame, segmenter)

    def _example(self, frame: DdadFrame, segmenter) -> dict:
        config = self.builder_config
        height, width = config.image_size
        if tuple(frame.image_size) != DDAD_FULL_SIZE:
            raise InputError(
                f"image size of {frame.key} must be {DDAD_FULL_SIZE} (DDAD), got {frame.image_size}"
            )
        full = frame.load_image()
        image = resize_rgb(full, (height, width))
        labels = np.zeros((height, width), np.uint8)
        embodied = np.zeros((height, width), np.float32)
        caption = depth_text = ""
        if config.embodied:
            labels = resize_labels(
                segmenter.segment(full, image_path=str(frame.image_path)), (height, width)
            )
            stages = frame_embodied_stages(
                frame, labels, (height, width), max_depth=config.max_depth, fill=config.fill
            )
            embodied = np.asarray(stages.scene, np.float32)
            if config.captions:
                text = scene_text(embodied, labels)
                caption, depth_text = text["caption"], text["depth_text"]
        return {
            "image": _png(cv2.cvtColor(image, cv2.COLOR_RGB2BGR)),
            "depth": frame.ground_truth((height, width)),
            "depth_full": frame.ground_truth(),
            "labels": labels,
            "embodied_depth": embodied,
            "K": frame.intrinsics((height, width)).astype(np.float32),
            "K_full": frame.K.astype(np.float32),
            "plane_normal": np.asarray(frame.plane_normal, np.float32),
            "plane_offset": np.float32(frame.plane_offset),
            "camera_to_vehicle": frame.camera_to_vehicle.astype(np.float32),
            "caption": caption,
            "depth_text": depth_text,
            "camera": frame.camera,
            "scene": frame.scene.name,
            "timestamp": frame.timestamp,
            "sample_index": np.int32(frame.sample_index),
        }
