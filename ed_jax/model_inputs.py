"""What the network reads, built in one place for training, evaluation and prediction.

A model sees the same inputs when it is trained and when it is used only if they are built
the same way. `model_inputs` takes an image at any resolution with its camera (K and ground
plane) and its Cityscapes labels, and returns the image, K and labels at the model's input
size with the embodied depth computed *there* (with the resized K), and the text (caption
and per-object depth sentences from that embodied depth). Computing the embodied depth at
the model's resolution, rather than downsampling a full-resolution one, keeps object edges
sharp: area-averaging depths across an edge gives values that exist nowhere.

`embodied_depth_and_text` is the core, for data rendered at the model's size already (the
synthetic roads) and for data-set builders that store these fields.
"""

from __future__ import annotations

import cv2
import numpy as np

from ed_jax.embodied.stages import embodied_depth_stages
from ed_jax.errors import InputError
from ed_jax.geometry.intrinsics import crop_intrinsics, resize_intrinsics
from ed_jax.geometry.kb_crop import KB_CROP_HEIGHT, KB_CROP_WIDTH, kb_crop_offsets
from ed_jax.text.captions import SceneCaptioner
from ed_jax.text.combined_text import combine_text, split_sentences
from ed_jax.text.depth_descriptions import depth_sentences, describe_objects

#: ``crop`` names `model_inputs` accepts: no crop, or KITTI's benchmark crop (352×1216).
CROPS = ("none", "kb")


def embodied_depth_and_text(
    K,
    plane_normal,
    plane_offset,
    labels: np.ndarray,
    *,
    instances: np.ndarray | None = None,
    max_depth: float = 80.0,
    fill: str = "fast",
    text: bool = True,
    captioner=None,
) -> dict:
    """Embodied scene depth (the paper's final stage) and the text of one labelled image.

    Args:
      K: [3, 3] intrinsics of the labelled image, pixels.
      plane_normal: [3] unit ground normal in the camera frame; plane_offset: camera height, m.
      labels: uint8 [H, W] Cityscapes label ids.
      instances: optional int [H, W] instance ids (0 = none).
      max_depth: metres; plane depths beyond are invalid before filling.
      fill: hole filling, "fast" or "telea" (`ed_jax.embodied.embodied_depth_stages`).
      text: also the caption and the depth sentences (the object depths come from the
        embodied depth, available at test time too, never from the ground truth).
      captioner: anything with ``.caption(labels, instances)``; default `SceneCaptioner()`.

    Returns:
      {"embodied_depth": float32 [H, W] metres (> 0 everywhere)} plus, with ``text``,
      "caption" and "depth_text" (the depth sentences joined by spaces, nearest first).
    """
    labels = np.asarray(labels)
    instances = None if instances is None else np.asarray(instances)
    stages = embodied_depth_stages(
        np.asarray(K),
        np.asarray(plane_normal),
        np.asarray(plane_offset),
        labels,
        instances=instances,
        max_depth=max_depth,
        fill=fill,
    )
    # A copy: the stages share one buffer, and a view would keep all five alive.
    embodied = np.array(stages.scene, np.float32, copy=True)
    out = {"embodied_depth": embodied}
    if text:
        out.update(scene_text(embodied, labels, instances, captioner=captioner))
    return out


def scene_text(embodied_depth, labels, instances=None, *, captioner=None) -> dict[str, str]:
    """Caption and per-object depth sentences of a labelled image and its embodied depth.

    Args:
      embodied_depth: [H, W] metres; labels: uint8 [H, W] Cityscapes ids; instances:
        optional int [H, W] (0 = none).
      captioner: anything with ``.caption(labels, instances)``; default `SceneCaptioner()`.

    Returns:
      {"caption": str, "depth_text": the depth sentences joined by spaces, nearest first}.
    """
    labels = np.asarray(labels)
    instances = None if instances is None else np.asarray(instances)
    captioner = captioner or SceneCaptioner()
    objects = describe_objects(np.asarray(embodied_depth), labels, instances)
    return {
        "caption": captioner.caption(labels, instances),
        "depth_text": " ".join(depth_sentences(objects)),
    }


def model_inputs(
    image: np.ndarray,
    K,
    plane_normal,
    plane_offset,
    labels: np.ndarray | None,
    model_config,
    *,
    crop: str = "none",
    tokenizer=None,
    fill: str = "fast",
) -> dict:
    """The inputs of one image at the model's resolution, as the network reads them.

    Args:
      image: uint8 [H, W, 3] RGB at any resolution.
      K: [3, 3] intrinsics of ``image``, pixels.
      plane_normal: [3] unit ground normal in the camera frame; plane_offset: camera height, m.
      labels: uint8 [H, W] Cityscapes label ids of ``image``; may be None only for a model
        that reads neither embodied depth nor text (the embodied depth is then all 0).
      model_config: the `ModelConfig` (``image_size`` (h, w), ``max_depth``, ``use_esd``,
        ``use_td``, ``use_dd``).
      crop: "kb" cuts KITTI's benchmark crop first (what a model trained on KITTI Eigen saw),
        "none" uses the whole image.
      tokenizer: the run's tokenizer: with it, "text" holds T_combined (caption and depth
        sentences by the TD / DD switches, fitted to the context); without, "text" is "".
      fill: hole filling of the embodied depth ("fast" or "telea").

    Returns:
      {"image": uint8 [h, w, 3] (cv2.INTER_AREA), "K": float32 [3, 3] of that image,
      "labels": uint8 [h, w] (nearest), "embodied_depth": float32 [h, w] metres (0 = not
      read), "caption", "depth_text", "text": str}.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"image must be uint8 RGB [H, W, 3], got {image.dtype} {image.shape}")
    if crop not in CROPS:
        raise InputError(f"crop must be one of {CROPS}, got {crop!r}")
    needs_labels = bool(model_config.use_esd or model_config.uses_text)
    if labels is None and needs_labels:
        raise InputError(
            "labels are required: the model reads embodied depth or text, which need them"
        )
    if labels is not None and np.shape(labels) != image.shape[:2]:
        raise InputError(
            f"labels shape {np.shape(labels)} differs from the image's {image.shape[:2]}"
        )
    K = np.asarray(K, np.float64)
    if crop == "kb":
        top, left = kb_crop_offsets(*image.shape[:2])
        image = image[top : top + KB_CROP_HEIGHT, left : left + KB_CROP_WIDTH]
        if labels is not None:
            labels = np.asarray(labels)[top : top + KB_CROP_HEIGHT, left : left + KB_CROP_WIDTH]
        K = np.asarray(crop_intrinsics(K, top, left), np.float64)
    source_hw = image.shape[:2]
    h, w = model_config.image_size
    if tuple(source_hw) != (h, w):
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        if labels is not None:
            labels = cv2.resize(
                np.asarray(labels, np.uint8), (w, h), interpolation=cv2.INTER_NEAREST
            )
        K = resize_intrinsics(K, tuple(source_hw), (h, w))
    out = {
        "image": np.ascontiguousarray(image),
        "K": np.asarray(K, np.float32),
        "labels": np.zeros((h, w), np.uint8) if labels is None else np.asarray(labels, np.uint8),
        "embodied_depth": np.zeros((h, w), np.float32),
        "caption": "",
        "depth_text": "",
        "text": "",
    }
    if not needs_labels:
        return out
    fields = embodied_depth_and_text(
        K,
        plane_normal,
        plane_offset,
        out["labels"],
        max_depth=model_config.max_depth,
        fill=fill,
        text=model_config.uses_text,
    )
    out.update(fields)
    if model_config.uses_text and tokenizer is not None:
        out["text"] = combine_text(
            out["caption"],
            split_sentences(out["depth_text"]),
            use_caption=model_config.use_td,
            use_depth=model_config.use_dd,
            tokenizer=tokenizer,
        )
    return out
