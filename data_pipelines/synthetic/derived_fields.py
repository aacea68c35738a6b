"""Fields computed from an example's labels and camera: embodied depth, caption, depth text.

The paper computes them offline, once per image (§4.1); `add_derived_fields` does that when a
dataset is built, and the input pipeline can call it on the fly instead. The computation is
`ed_jax.model_inputs`' (the one place that builds what the network reads).

An example may say what a camera-only system would have seen: ``prior_labels`` (a segmenter's
labels), ``prior_plane_normal`` / ``prior_plane_offset`` (the plane it assumes) and, only when
its objects are known instances, ``prior_instances``. The derived fields then read those, and
the truth (``labels``, ``plane_*``, ``instances``) is left for evaluation; without them (real
data, whose labels and plane are already what the camera gives) they read the example's own.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ed_jax.model_inputs import embodied_depth_and_text, scene_text

DERIVED_KEYS = ("embodied_depth", "caption", "depth_text")


def prior_inputs(example: Mapping[str, Any]) -> dict[str, Any]:
    """The plane, labels and instances the embodied prior and the text of ``example`` read.

    Returns:
      {"plane_normal": [3], "plane_offset": [] (None when the example has no plane: the
      text needs none), "labels": [H, W], "instances": [H, W] or None}: the ``prior_*``
      fields where the example has them (``prior_labels`` without ``prior_instances`` means
      objects come from connected components), else its own.
    """
    if "prior_labels" in example:
        labels, instances = example["prior_labels"], example.get("prior_instances")
    else:
        labels, instances = example["labels"], example.get("instances")
    return {
        # The text needs no plane: an example with labels only (real frames) is fine.
        "plane_normal": example.get("prior_plane_normal", example.get("plane_normal")),
        "plane_offset": example.get("prior_plane_offset", example.get("plane_offset")),
        "labels": labels,
        "instances": instances,
    }


def compute_embodied_depth(
    example: Mapping[str, Any], *, max_depth: float = 80.0, fill: str = "fast"
) -> np.ndarray:
    """Embodied scene depth (the paper's final stage) of one example.

    Args:
      example: with `K` [3, 3], `plane_normal` [3], `plane_offset` [], `labels` [H, W] uint8
        and optionally `instances` [H, W], or their `prior_*` versions (`prior_inputs`).
      max_depth: metres; plane depths beyond are invalid before filling.
      fill: hole filling of `ed_jax.embodied.embodied_depth_stages` ("fast" or "telea").

    Returns:
      [H, W] float32 metres, > 0 everywhere.
    """
    prior = prior_inputs(example)
    return embodied_depth_and_text(
        example["K"],
        prior["plane_normal"],
        prior["plane_offset"],
        prior["labels"],
        instances=prior["instances"],
        max_depth=max_depth,
        fill=fill,
        text=False,
    )["embodied_depth"]


def compute_text_fields(
    example: Mapping[str, Any], embodied_depth: np.ndarray, *, captioner=None
) -> dict[str, str]:
    """Caption and per-object depth sentences of one example (`ed_jax.model_inputs`' text).

    The object depths come from the embodied depth (available at test time too), never from
    the ground truth.

    Args:
      example: with `labels` [H, W] and optionally `instances` [H, W], or their `prior_*`
        versions (`prior_inputs`).
      embodied_depth: [H, W] metres.
      captioner: anything with `.caption(labels, instances)`; default
        `ed_jax.text.SceneCaptioner()`.

    Returns:
      {"caption": str, "depth_text": the depth sentences joined by spaces, nearest first}.
    """
    prior = prior_inputs(example)
    return scene_text(embodied_depth, prior["labels"], prior["instances"], captioner=captioner)


def add_derived_fields(
    example: dict[str, Any],
    *,
    embodied: bool = True,
    text: bool = True,
    max_depth: float = 80.0,
    captioner=None,
) -> dict[str, Any]:
    """Returns `example` with `embodied_depth` and/or `caption`, `depth_text` added (a copy).

    Text needs the embodied depth, so `text=True` computes it too (stored only when
    `embodied` is also true).
    """
    out = dict(example)
    if not (embodied or text):
        return out
    embodied_depth = compute_embodied_depth(example, max_depth=max_depth)
    if embodied:
        out["embodied_depth"] = embodied_depth
    if text:
        out.update(compute_text_fields(example, embodied_depth, captioner=captioner))
    return out
