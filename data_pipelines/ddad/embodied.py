"""Embodied depth on DDAD: the KITTI recipe with each camera's plane from its extrinsics.

Nothing here is DDAD-specific maths: the plane comes from
:mod:`data_pipelines.ddad.camera_plane`, the labels from any
:class:`ed_jax.embodied.segmenter.Segmenter` and the five stages from
:func:`ed_jax.embodied.embodied_depth_stages`. This module fixes the DDAD choices:
the segmenter's input size and the depth cap.
"""

from __future__ import annotations

import cv2
import numpy as np

from data_pipelines.ddad.frames import DdadFrame
from ed_jax.embodied import OnnxSegmenter, OnnxSegmenterConfig, embodied_depth_stages
from ed_jax.embodied.segmenter import Segmenter, bundled_espnetv2_path, make_segmenter

#: ESPNetv2 needs multiples of 32; 1024×640 (W×H) keeps DDAD's 1936:1216 aspect (1.59)
#: within 0.5 % and is close to the 1024×512 the Cityscapes weights were trained at.
DDAD_SEGMENTER_INPUT_SIZE = (1024, 640)
#: The DDAD benchmark's depth cap (metres): far ground and sky are clipped to it.
DDAD_MAX_DEPTH = 200.0


def make_ddad_segmenter(model_path, *, threads: int | None = None) -> OnnxSegmenter:
    """A Cityscapes ONNX segmenter (e.g. ESPNetv2) configured for DDAD images."""
    return OnnxSegmenter(
        model_path, OnnxSegmenterConfig(input_size=DDAD_SEGMENTER_INPUT_SIZE), threads=threads
    )


def ddad_segmenter_from_spec(spec: str, image_root) -> Segmenter:
    """A segmenter for DDAD images from a spec: ``"espnetv2"`` (the bundled model),
    ``"onnx:PATH"`` (both at DDAD's 1024×640 input) or ``"files:DIR"`` of label maps at each
    image's path relative to ``image_root``."""
    if spec == "espnetv2":
        return make_ddad_segmenter(bundled_espnetv2_path())
    if spec.startswith("onnx:"):
        return make_ddad_segmenter(spec[len("onnx:") :])
    return make_segmenter(spec, image_root=image_root)


def resize_labels(labels, image_size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a label-id map [H, W] to (height, width). uint8."""
    labels = np.asarray(labels, np.uint8)
    if labels.shape == tuple(image_size):
        return labels
    return cv2.resize(labels, (image_size[1], image_size[0]), interpolation=cv2.INTER_NEAREST)


def frame_embodied_stages(
    frame: DdadFrame,
    labels,
    image_size: tuple[int, int] | None = None,
    *,
    max_depth: float = DDAD_MAX_DEPTH,
    fill: str = "fast",
):
    """The five embodied depth stages of a DDAD frame.

    Args:
      frame: the frame (gives K and the road plane from the extrinsics).
      labels: uint8 Cityscapes label ids at any resolution (resized, nearest, to image_size).
      image_size: (height, width) to compute at, K resized to match; default full size.
      max_depth: depth cap, metres.
      fill: hole-filling method of the scene stage ("fast" or "telea").

    Returns:
      ``EmbodiedStages`` (surface, road, ground, extended_ground, scene; float32 metres,
      0 = invalid; ``masks``) at ``image_size``.
    """
    image_size = tuple(image_size or frame.image_size)
    return embodied_depth_stages(
        frame.intrinsics(image_size).astype(np.float32),
        frame.plane_normal,
        np.float32(frame.plane_offset),
        resize_labels(labels, image_size),
        max_depth=max_depth,
        fill=fill,
    )
