"""Plug-and-play semantic segmentation: label maps from files, or any Cityscapes ONNX model.

A real pre-trained model ships with the package: ESPNetv2 (Cityscapes, MIT licence, 3.4 MB;
``ed_jax/embodied/assets/NOTICE.md``), the segmenter spec ``"espnetv2"``. Its sha256 is
checked before it is loaded.

Every segmenter turns an RGB image (uint8 [H, W, 3]) into a Cityscapes label-id map
(uint8 [H, W]); the embodied stages need nothing else from it, which is what lets users swap
models (paper §5, "Error of Semantic Segmentation").
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pathlib
from typing import Protocol

import cv2
import numpy as np
from PIL import Image

from ed_jax.embodied.label_sets import TRAIN_ID_TO_LABEL_ID
from ed_jax.errors import InputError

#: The ESPNetv2 Cityscapes model shipped with the package, and its sha256.
BUNDLED_ESPNETV2 = pathlib.Path(__file__).resolve().parent / "assets" / "espnetv2_cityscapes.onnx"
ESPNETV2_SHA256 = "65ed95da5f8a6bba23dfeb6732105a33179de84dc1acb3527834f66b60c18148"
#: Segmenter specs (`make_segmenter`): the bundled model, an ONNX file, a folder of label maps.
SEGMENTER_SPECS = ("espnetv2", "onnx:PATH", "files:DIR")


def file_sha256(path: str | pathlib.Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@functools.cache
def bundled_espnetv2_path() -> pathlib.Path:
    """The bundled ESPNetv2 ONNX file, after checking its sha256 (once per process).

    Raises:
      InputError: the file is missing or its bytes are not the shipped model's (a truncated
        or altered install).
    """
    if not BUNDLED_ESPNETV2.is_file():
        raise InputError(f"the bundled segmenter {str(BUNDLED_ESPNETV2)!r} is missing: reinstall")
    found = file_sha256(BUNDLED_ESPNETV2)
    if found != ESPNETV2_SHA256:
        raise InputError(
            f"the bundled segmenter {str(BUNDLED_ESPNETV2)!r} has sha256 {found}, expected "
            f"{ESPNETV2_SHA256}: the file is damaged; reinstall"
        )
    return BUNDLED_ESPNETV2


class Segmenter(Protocol):
    """Anything that maps an image to Cityscapes label ids."""

    def segment(self, image: np.ndarray, *, image_path: str | None = None) -> np.ndarray:
        """Returns uint8 [H, W] label ids for ``image`` (uint8 RGB [H, W, 3])."""
        ...


def read_label_png(path: str | pathlib.Path) -> np.ndarray:
    """Reads a single-channel label-id PNG as uint8 [H, W]."""
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None:
        raise InputError(f"path {str(path)!r} is not a readable label image")
    if labels.ndim != 2:
        raise InputError(f"label image {str(path)!r} must have one channel, got {labels.shape}")
    if labels.dtype != np.uint8:
        if labels.max() > 255:
            raise InputError(f"label image {str(path)!r} holds ids above 255")
        labels = labels.astype(np.uint8)
    return labels


@dataclasses.dataclass(frozen=True)
class LabelFileSegmenter:
    """Reads label maps stored at the same relative path as the image under ``labels_root``.

    ``image_root/a/b/x.png`` -> ``labels_root/a/b/x.png`` (the layout of
    ``kitti_samples/labels_espnetv2``).

    Attributes:
        image_root: folder the image paths are relative to.
        labels_root: folder holding the label-id PNGs.
    """

    image_root: pathlib.Path
    labels_root: pathlib.Path

    def label_path(self, image_path: str | pathlib.Path) -> pathlib.Path:
        """Path of the label map that belongs to ``image_path``."""
        image_path = pathlib.Path(image_path).resolve()
        try:
            relative = image_path.relative_to(pathlib.Path(self.image_root).resolve())
        except ValueError:
            raise InputError(
                f"image_path {str(image_path)!r} is not under image_root {str(self.image_root)!r}"
            ) from None
        return pathlib.Path(self.labels_root) / relative.with_suffix(".png")

    def segment(self, image: np.ndarray, *, image_path: str | None = None) -> np.ndarray:
        if image_path is None:
            raise InputError("image_path is required by LabelFileSegmenter, got None")
        path = self.label_path(image_path)
        if not path.exists():
            raise InputError(f"no label map for image_path {image_path!r} (looked at {path})")
        labels = read_label_png(path)
        if image is not None and labels.shape != np.asarray(image).shape[:2]:
            raise InputError(
                f"label map {path} has shape {labels.shape}, image has {np.shape(image)[:2]}"
            )
        return labels


@dataclasses.dataclass(frozen=True, kw_only=True)
class OnnxSegmenterConfig:
    """Preprocessing and class mapping of a Cityscapes-trained ONNX model.

    Defaults are those of ``models/espnetv2_cityscapes`` (its README): Pillow-bilinear resize to
    1248x384, /255, ImageNet mean/std, NCHW; argmax at network resolution, nearest resize back,
    trainId -> label id.

    Attributes:
        input_size: (width, height) fed to the network.
        mean, std: per-channel RGB normalisation after scaling to [0, 1].
        class_to_label_id: label id of each output channel (extra channels map to 0).
        input_name: ONNX input name, None = the model's first input.
        resize: "pil_bilinear" (low-pass filters when shrinking) or "cv2_linear".
    """

    input_size: tuple[int, int] = (1248, 384)
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    class_to_label_id: tuple[int, ...] = TRAIN_ID_TO_LABEL_ID
    input_name: str | None = None
    resize: str = "pil_bilinear"

    def __post_init__(self):
        width, height = self.input_size
        if width <= 0 or height <= 0:
            raise InputError(f"input_size must be positive (width, height), got {self.input_size}")
        if any(s <= 0 for s in self.std):
            raise InputError(f"std must be positive, got {self.std}")
        if self.resize not in ("pil_bilinear", "cv2_linear"):
            raise InputError(f"resize must be 'pil_bilinear' or 'cv2_linear', got {self.resize!r}")


class OnnxSegmenter:
    """Runs an ONNX semantic-segmentation model with onnxruntime on the CPU.

    Args:
        model_path: path of the ``.onnx`` file (output: logits [N, C, h, w]).
        config: preprocessing and class mapping.
        threads: onnxruntime intra-op threads (None = onnxruntime's default).
    """

    def __init__(
        self,
        model_path: str | pathlib.Path,
        config: OnnxSegmenterConfig | None = None,
        *,
        threads: int | None = None,
    ):
        import onnxruntime

        model_path = pathlib.Path(model_path)
        if not model_path.is_file():
            raise InputError(f"model_path {str(model_path)!r} is not a file")
        self.config = config or OnnxSegmenterConfig()
        options = onnxruntime.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = int(threads)
        try:
            self.session = onnxruntime.InferenceSession(
                str(model_path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime's own types (InvalidProtobuf, Fail, ...)
            if "onnxruntime" not in type(error).__module__:
                raise
            reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error)
            raise InputError(
                f"model_path {str(model_path)!r} is not an ONNX model onnxruntime can load "
                f"({type(error).__name__}: {reason})"
            ) from None
        self.input_name = self.config.input_name or self.session.get_inputs()[0].name
        table = np.zeros(256, dtype=np.uint8)
        table[: len(self.config.class_to_label_id)] = self.config.class_to_label_id
        self._class_table = table

    def preprocess(self, image: np.ndarray) -> np.ndarray:
        """uint8 RGB [H, W, 3] -> float32 [1, 3, h, w] network input."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(f"image must be uint8 RGB [H, W, 3], got {image.dtype} {image.shape}")
        width, height = self.config.input_size
        if self.config.resize == "pil_bilinear":
            resized = np.asarray(Image.fromarray(image).resize((width, height), Image.BILINEAR))
        else:
            resized = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
        x = resized.astype(np.float32) / 255.0
        x = (x - np.asarray(self.config.mean, np.float32)) / np.asarray(self.config.std, np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])  # [1, 3, h, w]

    def logits(self, image: np.ndarray) -> np.ndarray:
        """Raw network output float32 [1, C, h, w]."""
        return self.session.run(None, {self.input_name: self.preprocess(image)})[0]

    def segment(self, image: np.ndarray, *, image_path: str | None = None) -> np.ndarray:
        del image_path  # The model needs only pixels.
        height, width = np.asarray(image).shape[:2]
        classes = self.logits(image)[0].argmax(axis=0).astype(np.uint8)  # [h, w]
        # Argmax first, then nearest resize: resizing logits would blur class boundaries.
        classes = cv2.resize(classes, (width, height), interpolation=cv2.INTER_NEAREST)
        return self._class_table[classes]


def make_segmenter(
    spec: str, *, image_root: str | pathlib.Path | None = None
) -> LabelFileSegmenter | OnnxSegmenter:
    """Builds a segmenter from a command-line spec.

    Args:
        spec: ``"espnetv2"`` for the bundled model (KITTI input size 1248×384), ``"onnx:PATH"``
            for an ONNX model, ``"files:DIR"`` (or a bare folder) for label maps.
        image_root: folder the image paths are relative to (needed for label files).

    Returns:
        A segmenter.
    """
    if spec == "espnetv2":
        return OnnxSegmenter(bundled_espnetv2_path())
    if spec.startswith("onnx:"):
        return OnnxSegmenter(spec[len("onnx:") :])
    folder = spec[len("files:") :] if spec.startswith("files:") else spec
    if not pathlib.Path(folder).is_dir():
        raise InputError(
            f"segmenter spec {spec!r} is neither 'espnetv2', 'onnx:PATH' nor a label folder"
        )
    if image_root is None:
        raise InputError("image_root is required for a label-file segmenter, got None")
    return LabelFileSegmenter(pathlib.Path(image_root), pathlib.Path(folder))
