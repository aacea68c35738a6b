"""Metric depth for your own images from a trained run, with the inputs built as in training.

`DepthEstimator` (``from ed_jax import DepthEstimator``) holds a restored run and predicts
images given as arrays with their camera; `predict_depth` does one image file. Both read the
camera (a CameraSpec / JSON camera file, a KITTI calibration), take the labels (a label map or
a segmenter: the bundled ESPNetv2 by default), build the model inputs with
`ed_jax.model_inputs.model_inputs` (the function training and evaluation use; the KB crop
first for a run trained on KITTI Eigen), and resize the prediction back to the image (pixels
outside the KB crop are 0, invalid).
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
import typing

import cv2
import jax
import numpy as np
from matplotlib.figure import Figure

from ed_jax import geometry
from ed_jax.embodied.plane_choice import nominal_plane, plane_description
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.embodied.segmenter import make_segmenter, read_label_png
from ed_jax.errors import InputError
from ed_jax.eval.inference import Predictor
from ed_jax.experiment.trained import load_trained
from ed_jax.geometry.kb_crop import KB_CROP_HW, uncrop_kb
from ed_jax.model_inputs import model_inputs
from ed_jax.text.featurizer import make_featurizer

#: Where a frame's ground plane comes from: the camera (its file or calibration: for KITTI
#: files the nominal mounting), or estimated from the frame's labels with the camera's plane
#: as the nominal one it corrects and falls back to (``ed_jax.embodied.plane_estimation``).
PREDICT_PLANES = ("camera", "estimated")

#: Segmenters built so far, by spec (an ONNX session costs ~0.1 s to create).
_SEGMENTERS: dict = {}


class Camera(typing.NamedTuple):
    """A camera as the model inputs need it.

    Attributes:
      K: [3, 3] intrinsics, pixels; plane_normal: [3] unit ground normal in the camera frame;
      plane_offset: camera height above that plane, metres; image_hw: (H, W) the intrinsics
      are for, or None when the source does not say.
    """

    K: np.ndarray
    plane_normal: np.ndarray
    plane_offset: float
    image_hw: tuple[int, int] | None


def read_camera(path: pathlib.Path, camera_height: float) -> Camera:
    """The `Camera` of a camera JSON file, a KITTI object calibration file or a raw date folder."""
    path = pathlib.Path(path)
    if path.is_dir():
        return camera_of(geometry.read_kitti_raw_calibration(path), camera_height)
    if path.suffix.lower() == ".json":
        return camera_of(geometry.read_camera_file(path), camera_height)
    return camera_of(geometry.read_kitti_object_calibration(path), camera_height)


def image_segmenter(spec: str = "espnetv2"):
    """The segmenter of ``spec`` (``"espnetv2"`` or ``"onnx:PATH"``), built once per spec."""
    if spec != "espnetv2" and not str(spec).startswith("onnx:"):
        raise InputError(f"--segmenter must be espnetv2 or onnx:PATH, got {spec!r}")
    if spec not in _SEGMENTERS:
        _SEGMENTERS[spec] = make_segmenter(spec)
    return _SEGMENTERS[spec]


def read_frame(
    image,
    camera,
    *,
    labels=None,
    segmenter: str = "espnetv2",
    camera_height: float = 1.65,
    plane: str = "camera",
) -> dict:
    """An image file with its camera and labels, every input checked (see :func:`make_frame`).

    Args:
      image, camera, labels, segmenter, camera_height, plane: as in :func:`predict_depth`.
    """
    if not camera_height > 0:
        raise InputError(f"camera height must be > 0, got {camera_height}")
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"--image {str(image)!r} is not a readable image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return make_frame(
        rgb,
        camera,
        labels=None if not labels else read_label_png(labels),
        segmenter=segmenter,
        camera_height=camera_height,
        plane=plane,
    )


def check_plane(plane: str) -> None:
    """InputError unless ``plane`` is one of `PREDICT_PLANES` (checked before any work)."""
    if plane not in PREDICT_PLANES:
        raise InputError(f"plane must be one of {PREDICT_PLANES}, got {plane!r}")


def frame_plane(plane: str, labels, K, normal, offset) -> tuple[np.ndarray, float, dict]:
    """The ground plane of one frame: the camera's, or estimated from its labels.

    Args:
      plane: one of `PREDICT_PLANES`.
      labels: uint8 [H, W] Cityscapes ids; K: [3, 3] intrinsics of that image.
      normal, offset: the camera's plane ([3] unit normal, metres), the nominal one the
        estimate corrects (and keeps where it is not confident).

    Returns:
      (normal [3], offset metres, description): the description is JSON-ready, with
      ``plane``, ``pitch_deg``, ``roll_deg``, ``height_m`` (the image's camera frame) and, for
      ``estimated``, ``fallback`` and (when it fell back) ``reason``.
    """
    check_plane(plane)
    if plane == "camera":
        summary = plane_description(normal, offset)
        description = {
            "plane": "camera",
            "pitch_deg": summary["pitch_deg"],
            "roll_deg": summary["roll_deg"],
            "height_m": summary["height"],
        }
        return np.asarray(normal), float(offset), description
    estimate = estimate_plane(labels, K, normal, offset)
    return estimate.normal, estimate.offset, {"plane": "estimated", **estimate.description()}


def make_frame(
    rgb: np.ndarray,
    camera,
    *,
    labels=None,
    segmenter: str = "espnetv2",
    camera_height=1.65,
    plane: str = "camera",
) -> dict:
    """An image array with its camera and labels (segmented when not given), checked.

    Args:
      rgb: uint8 [H, W, 3].
      camera: see :func:`camera_of`; its intrinsics are resized to the image when the camera
        states another image size.
      labels: uint8 [H, W] Cityscapes ids, or None to run ``segmenter``.
      segmenter: ``"espnetv2"`` or ``"onnx:PATH"``.
      camera_height: metres, for KITTI calibrations.
      plane: "camera" (the camera's plane) or "estimated" (from the labels, the camera's
        plane where not confident; :func:`frame_plane`).

    Returns:
      {"rgb": uint8 [H, W, 3], "K": [3, 3] of that image, "plane_normal": [3],
      "plane_offset": metres, "labels": uint8 [H, W] Cityscapes ids, "plane": the plane's
      JSON-ready description (:func:`frame_plane`)}.
    """
    check_plane(plane)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise InputError(f"rgb must be uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    hw = rgb.shape[:2]
    K, normal, offset, camera_hw = camera_of(camera, camera_height)
    if camera_hw is not None and tuple(camera_hw) != hw:
        K = np.asarray(geometry.resize_intrinsics(np.asarray(K), tuple(camera_hw), hw))
    if labels is None:
        labels = image_segmenter(segmenter).segment(rgb)
    if np.shape(labels) != hw:
        raise InputError(f"labels shape {np.shape(labels)} differs from the image's {hw}")
    normal, offset, description = frame_plane(plane, labels, K, normal, offset)
    return {
        "rgb": rgb,
        "K": K,
        "plane_normal": normal,
        "plane_offset": offset,
        "labels": labels,
        "plane": description,
    }


def crop_for(config) -> str:
    """The crop a run's model saw in training: "kb" for KITTI Eigen, else "none"."""
    return "kb" if config.data.dataset == "kitti_eigen" else "none"


def frame_inputs(frame: dict, config, *, tokenizer=None) -> dict:
    """The model inputs of a :func:`read_frame` frame for a run of ``config`` (as trained).

    Args:
      frame: from :func:`read_frame`.
      config: the run's `ExperimentConfig`.
      tokenizer: the run's tokenizer (for T_combined); None for models without text.
    """
    return model_inputs(
        frame["rgb"],
        frame["K"],
        frame["plane_normal"],
        frame["plane_offset"],
        frame["labels"],
        config.model,
        crop=crop_for(config),
        tokenizer=tokenizer,
    )


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One image's prediction at the image's own size.

    Attributes:
      depth: float32 [H, W] metres (0 = invalid: outside the KB crop of a KITTI-trained run).
      std: float32 [H, W] metres, the uncertainty map (std over latent samples).
      embodied_depth: float32 [H, W] metres, the network's embodied-depth input (nearest).
      inputs: the model inputs (`ed_jax.model_inputs.model_inputs`), text included.
    """

    depth: np.ndarray
    std: np.ndarray
    embodied_depth: np.ndarray
    inputs: dict


class DepthEstimator:
    """A trained run as a predictor of metric depth for your own images.

        est = DepthEstimator.from_checkpoint("runs/demo/row5")
        out = est.predict(rgb, camera)  # out.depth [H, W] m, out.std, out.embodied_depth

    ``rgb`` is uint8 [H, W, 3] or a batch [B, H, W, 3] (then a list of predictions);
    ``camera`` a `ed_jax.geometry.CameraSpec` (a camera JSON file), a `KittiCalibration`
    (the camera ``camera_height`` metres above a level road) or a path to either. Labels
    come from ``labels`` ([H, W] or [B, H, W] Cityscapes ids) or the segmenter. The model's
    programs compile once per batch size (the first call of a size says so on ``log``).

    Args:
      run, state, config: a restored run (`ed_jax.experiment.trained.load_trained`).
      segmenter: ``"espnetv2"`` (the bundled model) or ``"onnx:PATH"``.
      batch_size: images per compiled call.
      log: where progress lines go (None: silent).
      plane: ``"camera"`` or ``"estimated"`` (each image's plane from its labels; see
        :func:`frame_plane`).
    """

    def __init__(
        self,
        run,
        state,
        config,
        *,
        segmenter="espnetv2",
        batch_size=1,
        log=print,
        plane: str = "camera",
    ):
        if not isinstance(batch_size, int) or batch_size < 1:
            raise InputError(f"batch_size must be an int >= 1, got {batch_size!r}")
        check_plane(plane)
        self.plane = plane
        self.run, self.state, self.config = run, state, config
        self.segmenter = segmenter
        self.batch_size = batch_size
        self.log = log or (lambda *_: None)
        self.featurizer = make_featurizer(config)
        self.predictor = Predictor(run.graphdef, batch_size=batch_size)
        self.crop = crop_for(config)
        self._compiled = False
        self.compile_seconds = 0.0

    @classmethod
    def from_checkpoint(cls, workdir, **kwargs) -> DepthEstimator:
        """The newest checkpoint of a training work directory (``config.json``, checkpoints/)."""
        return cls(*load_trained(pathlib.Path(workdir)), **kwargs)

    def frame(self, rgb: np.ndarray, camera, *, labels=None, camera_height=1.65) -> dict:
        """:func:`make_frame` with this estimator's segmenter."""
        return make_frame(
            rgb,
            camera,
            labels=labels,
            segmenter=self.segmenter,
            camera_height=camera_height,
            plane=self.plane,
        )

    def predict(self, rgb, camera, *, labels=None, camera_height: float = 1.65):
        """Depth of one image [H, W, 3] (a `Prediction`) or of a batch [B, H, W, 3] (a list)."""
        rgb = np.asarray(rgb)
        if rgb.ndim == 4:
            labels = [None] * len(rgb) if labels is None else list(labels)
            frames = [
                self.frame(image, camera, labels=lab, camera_height=camera_height)
                for image, lab in zip(rgb, labels, strict=True)
            ]
            return self.predict_frames(frames)
        return self.predict_frames(
            [self.frame(rgb, camera, labels=labels, camera_height=camera_height)]
        )[0]

    def predict_frames(self, frames: list[dict]) -> list[Prediction]:
        """Predictions of :func:`make_frame` frames (any sizes; ``batch_size`` per call)."""
        tokenizer = None if self.featurizer is None else self.featurizer.tokenizer
        inputs = [frame_inputs(frame, self.config, tokenizer=tokenizer) for frame in frames]
        arrays = {
            "image": np.stack([x["image"] for x in inputs]),
            "embodied_depth": np.stack([x["embodied_depth"] for x in inputs]),
        }
        if self.featurizer is not None:
            # Features of the frozen encoder, or token ids for a trained one.
            arrays["text_feature"] = self.featurizer.encode(
                [x["text"] for x in inputs], batch_size=self.batch_size
            )
        first = not self._compiled
        if first:
            h, w = self.config.model.image_size
            self.log(f"compiling the model for batches of {self.batch_size} at {h}x{w} ...")
            self._compiled = True
        began = time.perf_counter()
        depth = self.predictor.image_depth(self.state, arrays)
        key = jax.random.key(0)
        _, std = self.predictor.uncertainty(
            self.state, arrays, key, self.config.uncertainty_samples
        )
        if first:
            self.compile_seconds = time.perf_counter() - began
            self.log(f"compiled and ran the first batch in {self.compile_seconds:.1f} s")
        return [
            self._at_image_size(frame, item, d, s)
            for frame, item, d, s in zip(frames, inputs, depth, std, strict=True)
        ]

    def _at_image_size(self, frame, inputs, depth, std) -> Prediction:
        height0, width0 = frame["rgb"].shape[:2]
        target_hw = KB_CROP_HW if self.crop == "kb" else (height0, width0)
        size = target_hw[::-1]
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_LINEAR)
        std = cv2.resize(std, size, interpolation=cv2.INTER_LINEAR)
        embodied = cv2.resize(inputs["embodied_depth"], size, interpolation=cv2.INTER_NEAREST)
        if self.crop == "kb":
            depth, std, embodied = (uncrop_kb(a, (height0, width0)) for a in (depth, std, embodied))
        return Prediction(depth=depth, std=std, embodied_depth=embodied, inputs=inputs)


def camera_of(camera, camera_height: float = 1.65) -> Camera:
    """The `Camera` of a `Camera` (returned as is), a CameraSpec, a KittiCalibration (the
    camera ``camera_height`` metres above a level road), or a path to a camera JSON / KITTI
    calibration file or date folder."""
    if not camera_height > 0:
        raise InputError(f"camera height must be > 0, got {camera_height}")
    if isinstance(camera, Camera):
        return camera
    if isinstance(camera, geometry.CameraSpec):
        n, h = camera.plane()
        return Camera(camera.K, n, h, (camera.image_height, camera.image_width))
    if isinstance(camera, geometry.KittiCalibration):
        # KITTI heights are given in the rectified camera-0 frame; the plane is moved into
        # image_02's frame (X2 = X0 + cam2_offset), as embodied_eval and the KITTI builder do.
        n, h = nominal_plane(camera.cam2_offset, height=camera_height)
        return Camera(np.asarray(camera.K), np.asarray(n), float(h), camera.image_size)
    if isinstance(camera, str | pathlib.Path):
        return read_camera(pathlib.Path(camera), camera_height)
    raise InputError(
        f"camera must be a CameraSpec, a KittiCalibration or a file path, got {type(camera)}"
    )


def predict_depth(
    image,
    camera,
    checkpoint,
    *,
    labels=None,
    segmenter: str = "espnetv2",
    camera_height: float = 1.65,
    plane: str = "camera",
) -> dict:
    """Depth of one image file from the run in ``checkpoint`` (through `DepthEstimator`).

    Args:
      image: path of the image (any format OpenCV reads).
      camera: camera JSON, KITTI object calibration file or KITTI raw date folder.
      checkpoint: the training work directory.
      labels: path of a Cityscapes label-id PNG of the image; without it,
      segmenter: ``"espnetv2"`` (the bundled model) or ``"onnx:PATH"`` of a Cityscapes model.
      camera_height: metres above the road, for KITTI calibrations (they hold no plane).
      plane: "camera" or "estimated" (from the labels; :func:`frame_plane`).

    Returns:
      {"depth": float32 [H, W] metres at the image's size (0 = invalid), "std": [H, W]
      uncertainty (std over latent samples), "embodied_depth": [H, W] the network's
      embodied-depth input resized to the image (nearest), "inputs": the model inputs,
      "rgb": uint8 [H, W, 3], "config": the run's config, "plane": the plane's description}.
    """
    # Every input is checked before the checkpoint is restored (seconds of compiling).
    frame = read_frame(
        image,
        camera,
        labels=labels,
        segmenter=segmenter,
        camera_height=camera_height,
        plane=plane,
    )
    estimator = DepthEstimator.from_checkpoint(checkpoint, segmenter=segmenter, log=None)
    out = estimator.predict_frames([frame])[0]
    return {
        "depth": out.depth,
        "std": out.std,
        "embodied_depth": out.embodied_depth,
        "inputs": out.inputs,
        "rgb": frame["rgb"],
        "config": estimator.config,
        "plane": frame["plane"],
    }


def write_depth_png(path, depth: np.ndarray) -> None:
    """KITTI's depth format: uint16 PNG of metres × 256 (0 = invalid)."""
    png = np.clip(np.round(depth * 256.0), 0, 65535).astype(np.uint16)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), png):
        raise InputError(f"--out {str(path)!r} could not be written (use a .png path)")


def save_figure(path, rgb, embodied, depth, std, max_depth: float, text: str):
    """RGB / embodied depth / depth / uncertainty in a 2×2 figure (PNG at ``path``)."""
    fig = Figure(figsize=(12, 12 * rgb.shape[0] / rgb.shape[1] * 2 + 0.6), layout="constrained")
    axes = fig.subplots(2, 2)
    panels = [
        ("RGB", rgb, None),
        ("embodied scene depth (m)", embodied, "depth"),
        ("predicted depth (m)", depth, "depth"),
        ("uncertainty: std of latent samples (m)", std, "std"),
    ]
    for ax, (name, value, kind) in zip(axes.ravel(), panels, strict=True):
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        if kind is None:
            ax.imshow(value)
            continue
        if kind == "depth":
            im = ax.imshow(
                np.ma.masked_less_equal(value, 0), cmap="turbo_r", vmin=0, vmax=max_depth
            )
        else:
            im = ax.imshow(value, cmap="viridis")
        fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)
    if text:
        fig.suptitle(text[:160] + ("…" if len(text) > 160 else ""), fontsize=7)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
