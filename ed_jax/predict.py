"""Metric depth for one image from a trained run, with the inputs built as in training.

`predict_depth` reads the camera (a JSON camera file, a KITTI object calibration file or a
KITTI raw date folder), the labels (a label PNG or a segmenter), restores the run's newest
checkpoint, builds the model inputs with `ed_jax.model_inputs.model_inputs` (the same
function training and evaluation use; the KB crop first for a run trained on KITTI Eigen),
and resizes the prediction back to the image (pixels outside the KB crop are 0, invalid).
"""

from __future__ import annotations

import pathlib

import cv2
import jax
import numpy as np
from matplotlib.figure import Figure

from ed_jax import geometry
from ed_jax.embodied.plane_choice import nominal_plane
from ed_jax.embodied.segmenter import OnnxSegmenter, read_label_png
from ed_jax.errors import InputError
from ed_jax.eval.inference import Predictor
from ed_jax.experiment.trained import load_trained
from ed_jax.geometry.kb_crop import KB_CROP_HW, uncrop_kb
from ed_jax.model_inputs import model_inputs
from ed_jax.text.featurizer import make_featurizer
from ed_jax.text.text_features import encode_texts


def read_camera(path: pathlib.Path, camera_height: float):
    """(K [3,3], plane normal [3], offset, (H, W) or None) from a camera or calibration file."""
    path = pathlib.Path(path)
    # KITTI heights are given in the rectified camera-0 frame; the plane is moved into
    # image_02's frame (X2 = X0 + cam2_offset), as embodied_eval and the KITTI builder do.
    if path.is_dir():
        calib = geometry.read_kitti_raw_calibration(path)
        n, h = nominal_plane(calib.cam2_offset, height=camera_height)
        return np.asarray(calib.K), np.asarray(n), float(h), calib.image_size
    if path.suffix.lower() == ".json":
        spec = geometry.read_camera_file(path)
        n, h = spec.plane()
        return spec.K, n, h, (spec.image_height, spec.image_width)
    calib = geometry.read_kitti_object_calibration(path)
    n, h = nominal_plane(calib.cam2_offset, height=camera_height)
    return np.asarray(calib.K), np.asarray(n), float(h), calib.image_size


def read_labels(rgb: np.ndarray, *, labels=None, segmenter: str | None = None) -> np.ndarray:
    """Cityscapes label ids [H, W] of ``rgb``: a label PNG, or an ``onnx:PATH`` segmenter."""
    if labels:
        out = read_label_png(labels)
    elif segmenter:
        if not segmenter.startswith("onnx:"):
            raise InputError(f"--segmenter must be onnx:PATH, got {segmenter!r}")
        out = OnnxSegmenter(segmenter[len("onnx:") :]).segment(rgb)
    else:
        raise InputError("give --labels PNG or --segmenter onnx:PATH")
    if out.shape != rgb.shape[:2]:
        raise InputError(f"labels shape {out.shape} differs from the image's {rgb.shape[:2]}")
    return out


def crop_for(config) -> str:
    """The crop a run's model saw in training: "kb" for KITTI Eigen, else "none"."""
    return "kb" if config.data.dataset == "kitti_eigen" else "none"


def read_frame(
    image, camera, *, labels=None, segmenter: str | None = None, camera_height: float = 1.65
) -> dict:
    """An image file with its camera and labels, every input checked.

    Args:
      image, camera, labels, segmenter, camera_height: as in :func:`predict_depth`.

    Returns:
      {"rgb": uint8 [H, W, 3], "K": [3, 3] of that image, "plane_normal": [3],
      "plane_offset": metres, "labels": uint8 [H, W] Cityscapes ids}.
    """
    if not camera_height > 0:
        raise InputError(f"camera height must be > 0, got {camera_height}")
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"--image {str(image)!r} is not a readable image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    K, normal, offset, camera_hw = read_camera(pathlib.Path(camera), camera_height)
    if camera_hw is not None and tuple(camera_hw) != rgb.shape[:2]:
        K = np.asarray(geometry.resize_intrinsics(np.asarray(K), tuple(camera_hw), rgb.shape[:2]))
    label_map = read_labels(rgb, labels=labels, segmenter=segmenter)
    return {"rgb": rgb, "K": K, "plane_normal": normal, "plane_offset": offset, "labels": label_map}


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


def predict_depth(
    image,
    camera,
    checkpoint,
    *,
    labels=None,
    segmenter: str | None = None,
    camera_height: float = 1.65,
) -> dict:
    """Depth of one image file from the run in ``checkpoint``.

    Args:
      image: path of the image (any format OpenCV reads).
      camera: camera JSON, KITTI object calibration file or KITTI raw date folder.
      checkpoint: the training work directory.
      labels: path of a Cityscapes label-id PNG of the image; or
      segmenter: ``onnx:PATH`` of a Cityscapes segmenter.
      camera_height: metres above the road, for KITTI calibrations (they hold no plane).

    Returns:
      {"depth": float32 [H, W] metres at the image's size (0 = invalid), "std": [H, W]
      uncertainty (std over latent samples), "embodied_depth": [H, W] the network's
      embodied-depth input resized to the image (nearest), "inputs": the model inputs,
      "rgb": uint8 [H, W, 3], "config": the run's config}.
    """
    # Every input is checked before the checkpoint is restored (seconds of compiling).
    frame = read_frame(
        image, camera, labels=labels, segmenter=segmenter, camera_height=camera_height
    )
    run, state, config = load_trained(pathlib.Path(checkpoint))
    featurizer = make_featurizer(config)
    inputs = frame_inputs(
        frame, config, tokenizer=None if featurizer is None else featurizer.tokenizer
    )
    rgb = frame["rgb"]
    height0, width0 = rgb.shape[:2]
    crop = crop_for(config)
    arrays = {"image": inputs["image"][None], "embodied_depth": inputs["embodied_depth"][None]}
    if featurizer is not None:
        arrays["text_feature"] = encode_texts(
            featurizer.encoder, featurizer.tokenizer, [inputs["text"]], batch_size=1
        )
    predictor = Predictor(run.graphdef, batch_size=1)
    depth = predictor.image_depth(state, arrays)[0]
    _, std = predictor.uncertainty(state, arrays, jax.random.key(0), config.uncertainty_samples)
    target_hw = KB_CROP_HW if crop == "kb" else (height0, width0)
    depth_full = cv2.resize(depth, target_hw[::-1], interpolation=cv2.INTER_LINEAR)
    std_full = cv2.resize(std[0], target_hw[::-1], interpolation=cv2.INTER_LINEAR)
    embodied_full = cv2.resize(
        inputs["embodied_depth"], target_hw[::-1], interpolation=cv2.INTER_NEAREST
    )
    if crop == "kb":
        depth_full = uncrop_kb(depth_full, (height0, width0))
        std_full = uncrop_kb(std_full, (height0, width0))
        embodied_full = uncrop_kb(embodied_full, (height0, width0))
    return {
        "depth": depth_full,
        "std": std_full,
        "embodied_depth": embodied_full,
        "inputs": inputs,
        "rgb": rgb,
        "config": config,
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
