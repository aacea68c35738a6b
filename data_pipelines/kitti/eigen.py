"""TFDS builder `kitti_eigen`: KITTI raw frames of the Eigen split with depth, camera and text.

    import data_pipelines
    builder = tfds.builder("kitti_eigen", data_dir=DIR)
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(manual_dir=KITTI_ROOT))
    source = builder.as_data_source(split="test")

The manual folder is described in `MANUAL_DOWNLOAD_INSTRUCTIONS` (and checked by
`python -m data_pipelines.kitti.validate --root KITTI_ROOT`). Every example holds the image,
the depth (annotated ground truth; where a frame has none, the projected raw scan, see
`depth_source`), the camera K of image_02 from the per-date calibration and a nominal ground
plane (camera 1.65 m above a level road, moved into image_02's frame; with ``plane="estimated"``
that plane corrected per frame from the frame's labels, see `KittiEigenConfig`), and optionally
label maps, captions, the embodied depth and the depth sentences.

Depth maps are stored in KITTI's own encoding (uint16 PNG, metres × 256, 0 = invalid);
`data_pipelines.input_pipeline.normalize_example` turns them into float32 metres.
"""

from __future__ import annotations

import dataclasses
import pathlib

import cv2
import numpy as np
import tensorflow_datasets as tfds

from data_pipelines.kitti.layout import (
    DEPTH_SOURCES,
    SPLIT_FILES,
    KittiLayout,
    packaged_split_file,
    read_split_file,
)
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.embodied.segmenter import make_segmenter, read_label_png
from ed_jax.errors import InputError
from ed_jax.geometry import (
    plane_from_height_pitch_roll,
    project_velodyne,
    read_kitti_raw_calibration,
    read_velodyne_bin,
    translate_plane,
)
from ed_jax.model_inputs import embodied_depth_and_text

MANUAL_DOWNLOAD_INSTRUCTIONS = """
KITTI cannot be downloaded automatically (registration at https://www.cvlibs.net/datasets/kitti/
and the CC BY-NC-SA 3.0 licence). Download and unzip into one folder, <root>:

  1. the raw data of the Eigen drives and the per-date calibrations: the 66 archives listed in
     data_pipelines/splits/kitti_archives_to_download.txt, unzipped into <root>/raw/
     (giving raw/2011_09_26/calib_cam_to_cam.txt, raw/2011_09_26/2011_09_26_drive_0002_sync/
     image_02/data/0000000069.png, ...);
  2. the annotated depth, data_depth_annotated.zip
     (https://s3.eu-central-1.amazonaws.com/avg-kitti/data_depth_annotated.zip), unzipped into
     <root>/data_depth_annotated/ (giving data_depth_annotated/train/<drive>/proj_depth/
     groundtruth/image_02/<frame>.png and data_depth_annotated/val/...);
  3. optional: label maps (uint8 Cityscapes label ids) as <root>/labels/<same path as the
     image>, captions as <root>/captions/<image path with .txt> (one caption a file, the
     format of the published ExpansionNet-v2 captions for KITTI).

Then check the folder with `python -m data_pipelines.kitti.validate --root <root>` and pass it
as the manual_dir: tfds.download.DownloadConfig(manual_dir="<root>").
"""

NOMINAL_CAMERA_HEIGHT = 1.65
#: Ground planes the builder can store per frame (`KittiEigenConfig.plane`).
BUILDER_PLANES = ("nominal", "estimated")


@dataclasses.dataclass
class KittiEigenConfig(tfds.core.BuilderConfig):
    """A configuration of the KITTI Eigen builder.

    Attributes:
      split_files: split name → Eigen list (default: the shipped train and test lists).
      depth_source: "auto" (annotated, else the raw scan PNG, else the projected .bin),
        or one of "annotated", "velodyne_raw", "velodyne_projected".
      camera_height: metres of the nominal ground plane (level road, camera-0 frame).
      plane: the ground plane stored with each frame, which its embodied depth and depth
        sentences use (here and when a model's inputs are built from the stored plane):
        "nominal" (the paper's fixed mounting) or "estimated" (the nominal plane corrected from
        the frame's labels, as ``experiments.embodied_eval --plane estimated`` does, falling
        back to the nominal one when unsure; needs ``with_labels``; adds the feature
        ``plane_estimated``, False where it fell back).
      with_labels: store label maps (from <root>/labels, else computed by `segmenter`).
      segmenter: for frames without a label file: "espnetv2" (the bundled model, default),
        "onnx:PATH" of a Cityscapes ONNX model, or None (a missing label file is an error).
      captions: None, "files" (<root>/captions) or "captioner" (the built-in captioner).
      with_derived: store the embodied depth and depth sentences (needs labels).
      skip_missing: leave out listed frames whose image is missing (otherwise an error).
      max_depth: metres, for the embodied depth.
    """

    split_files: dict | None = None
    depth_source: str = "auto"
    camera_height: float = NOMINAL_CAMERA_HEIGHT
    plane: str = "nominal"
    with_labels: bool = False
    segmenter: str | None = "espnetv2"
    captions: str | None = None
    with_derived: bool = False
    skip_missing: bool = False
    max_depth: float = 80.0


class KittiEigen(tfds.core.GeneratorBasedBuilder):
    """KITTI raw, Eigen split (23,158 train / 697 test lines, 652 with ground truth)."""

    VERSION = tfds.core.Version("1.1.0")
    RELEASE_NOTES = {
        "1.0.0": "First release.",
        "1.1.0": "embodied depth: upright objects cut by the bottom border take the bottom"
        " row's plane depth (their contact lies below the image), not an inpainted one.",
    }
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        KittiEigenConfig(name="default", description="Images, depth and camera."),
        KittiEigenConfig(
            name="with_text",
            description="Plus label maps, built-in captions, embodied depth and depth text.",
            with_labels=True,
            captions="captioner",
            with_derived=True,
        ),
    ]
    DEFAULT_CONFIG_NAME = "default"

    def __init__(self, **kwargs):
        kwargs.setdefault("file_format", "array_record")
        super().__init__(**kwargs)
        config = self.builder_config
        if config.depth_source not in DEPTH_SOURCES:
            raise InputError(
                f"depth_source must be one of {DEPTH_SOURCES}, got {config.depth_source!r}"
            )
        if config.captions not in (None, "files", "captioner"):
            raise InputError(
                f"captions must be None, 'files' or 'captioner', got {config.captions!r}"
            )
        if (config.with_derived or config.captions == "captioner") and not config.with_labels:
            raise InputError("with_derived and captions='captioner' need with_labels=True")
        if config.plane not in BUILDER_PLANES:
            raise InputError(f"plane must be one of {BUILDER_PLANES}, got {config.plane!r}")
        if config.plane == "estimated" and not config.with_labels:
            raise InputError("plane='estimated' needs with_labels=True (it reads the labels)")

    def _info(self) -> tfds.core.DatasetInfo:
        config = self.builder_config
        features = {
            "image_path": tfds.features.Text(),
            "image": tfds.features.Image(shape=(None, None, 3), encoding_format="png"),
            "depth": tfds.features.Image(
                shape=(None, None, 1), dtype=np.uint16, encoding_format="png"
            ),
            "has_depth": tfds.features.Scalar(dtype=np.bool_),
            "depth_source": tfds.features.Text(),
            "focal": tfds.features.Scalar(dtype=np.float32),
            "K": tfds.features.Tensor(shape=(3, 3), dtype=np.float32),
            "plane_normal": tfds.features.Tensor(shape=(3,), dtype=np.float32),
            "plane_offset": tfds.features.Scalar(dtype=np.float32),
        }
        if config.plane == "estimated":
            features["plane_estimated"] = tfds.features.Scalar(dtype=np.bool_)
        if config.with_labels:
            features["labels"] = tfds.features.Image(
                shape=(None, None, 1), dtype=np.uint8, encoding_format="png"
            )
        if config.captions:
            features["caption"] = tfds.features.Text()
        if config.with_derived:
            features["embodied_depth"] = tfds.features.Image(
                shape=(None, None, 1), dtype=np.uint16, encoding_format="png"
            )
            features["depth_text"] = tfds.features.Text()
        return tfds.core.DatasetInfo(
            builder=self,
            description=__doc__,
            features=tfds.features.FeaturesDict(features),
            homepage="https://www.cvlibs.net/datasets/kitti/eval_depth_all.php",
            citation=(
                "Geiger, Lenz, Stiller, Urtasun. Vision meets Robotics: The KITTI Dataset. "
                "IJRR 2013. Uhrig et al. Sparsity Invariant CNNs. 3DV 2017."
            ),
            disable_shuffling=True,
        )

    def _split_generators(self, dl_manager):
        layout = KittiLayout(dl_manager.manual_dir)
        split_files = self.builder_config.split_files or {
            split: str(packaged_split_file(split)) for split in SPLIT_FILES
        }
        return {
            split: self._generate_examples(layout, read_split_file(path))
            for split, path in split_files.items()
        }

    def _generate_examples(self, layout: KittiLayout, entries):
        reader = KittiFrameReader(layout, self.builder_config)
        for index, entry in enumerate(entries):
            if self.builder_config.skip_missing and not layout.image(entry).is_file():
                continue
            yield index, reader.read(entry)


class KittiFrameReader:
    """Reads one Eigen frame into the builder's encoded features (calibrations cached)."""

    def __init__(self, layout: KittiLayout, config: KittiEigenConfig):
        self.layout = layout
        self.config = config
        self._calibrations: dict[str, tuple] = {}
        self._segmenter = None

    def camera(self, entry) -> tuple[np.ndarray, np.ndarray, float, object]:
        """(K [3, 3], plane normal [3], plane offset, calibration) of image_02 on that date."""
        if entry.date not in self._calibrations:
            directory = self.layout.calibration_dir(entry)
            if not (directory / "calib_cam_to_cam.txt").is_file():
                raise InputError(
                    f"calibration of {entry.date} missing: expected {directory}/"
                    f"calib_cam_to_cam.txt (from {entry.date}_calib.zip)"
                )
            calibration = read_kitti_raw_calibration(directory)
            # The nominal plane is level in the rectified camera-0 frame; image_02 sits
            # cam2_offset away from camera 0.
            normal, offset = plane_from_height_pitch_roll(self.config.camera_height)
            normal, offset = translate_plane(normal, offset, calibration.cam2_offset)
            self._calibrations[entry.date] = (
                np.asarray(calibration.K, np.float32),
                np.asarray(normal, np.float32),
                float(offset),
                calibration,
            )
        return self._calibrations[entry.date]

    def read(self, entry) -> dict:
        image_path = self.layout.image(entry)
        if not image_path.is_file():
            raise InputError(
                f"image {image_path} listed in the split is missing; run "
                f"`python -m data_pipelines.kitti.validate --root {self.layout.root}`"
            )
        image_bytes = image_path.read_bytes()
        image = cv2.imdecode(np.frombuffer(image_bytes, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"image {image_path} is not a readable PNG")
        height, width = image.shape[:2]
        K, normal, offset, calibration = self.camera(entry)
        kind, depth_path = self.layout.depth(entry, self.config.depth_source)
        if kind in ("annotated", "velodyne_raw"):
            depth_png = depth_path.read_bytes()
        elif kind == "velodyne_projected":
            depth = project_velodyne(
                read_velodyne_bin(depth_path), calibration.velo_to_image, height, width
            )
            depth_png = encode_depth_png(depth)
        else:
            depth_png = encode_depth_png(np.zeros((height, width), np.float32))
        out = {
            "image_path": entry.image,
            "image": image_bytes,
            "depth": depth_png,
            "has_depth": kind != "none",
            "depth_source": kind,
            "focal": np.float32(entry.focal),
            "K": K,
        }
        labels = None
        if self.config.with_labels:
            labels = self.labels(entry, image[..., ::-1])
            if labels.shape != (height, width):
                raise InputError(
                    f"labels of {entry.image} have shape {labels.shape}, image {(height, width)}"
                )
            out["labels"] = encode_png(labels)
        if self.config.plane == "estimated":
            estimate = estimate_plane(labels, K, normal, offset)
            normal, offset = estimate.normal.astype(np.float32), estimate.offset
            out["plane_estimated"] = not estimate.fallback
        out["plane_normal"] = normal
        out["plane_offset"] = np.float32(offset)
        if self.config.with_derived or self.config.captions == "captioner":
            # The same computation as every model input (ed_jax.model_inputs).
            text = embodied_depth_and_text(
                K, normal, offset, labels, max_depth=self.config.max_depth
            )
            embodied = text["embodied_depth"]
            if self.config.with_derived:
                out["embodied_depth"] = encode_depth_png(embodied)
                out["depth_text"] = text["depth_text"]
            if self.config.captions == "captioner":
                out["caption"] = text["caption"]
        if self.config.captions == "files":
            path = self.layout.caption(entry)
            if path is None:
                raise InputError(
                    f"caption file for {entry.image} missing under {self.layout.root}/captions"
                )
            out["caption"] = path.read_text().strip()
        return out

    def labels(self, entry, image_rgb: np.ndarray) -> np.ndarray:
        path = self.layout.labels(entry)
        if path is not None:
            return read_label_png(path)
        if self.config.segmenter is None:
            raise InputError(
                f"label map for {entry.image} missing under {self.layout.root}/labels and no "
                "segmenter configured (segmenter='espnetv2' or 'onnx:PATH')"
            )
        if self._segmenter is None:
            self._segmenter = make_segmenter(self.config.segmenter)
        return self._segmenter.segment(np.ascontiguousarray(image_rgb))


def encode_png(array: np.ndarray) -> bytes:
    """A single-channel uint8/uint16 [H, W] array as PNG bytes (TFDS encodes numpy only with TF)."""
    ok, png = cv2.imencode(".png", np.ascontiguousarray(array))
    if not ok:
        raise InputError(f"PNG encoding failed for an array of {array.shape} {array.dtype}")
    return png.tobytes()


def encode_depth_png(depth: np.ndarray) -> bytes:
    """float metres [H, W] → KITTI's uint16 PNG (metres × 256, 0 = invalid, ≤ 255.99 m)."""
    scaled = np.clip(np.rint(np.asarray(depth, np.float64) * 256.0), 0, 65535).astype(np.uint16)
    return encode_png(scaled)


def decode_depth_png(path_or_bytes) -> np.ndarray:
    """KITTI uint16 depth PNG → float32 metres [H, W] (0 = invalid)."""
    if isinstance(path_or_bytes, (str, pathlib.Path)):
        data = cv2.imread(str(path_or_bytes), cv2.IMREAD_UNCHANGED)
    else:
        data = cv2.imdecode(np.frombuffer(path_or_bytes, np.uint8), cv2.IMREAD_UNCHANGED)
    if data is None or data.dtype != np.uint16 or data.ndim != 2:
        raise InputError("depth PNG must be a single-channel uint16 image")
    return data.astype(np.float32) / np.float32(256.0)
