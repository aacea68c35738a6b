"""Fields computed from an example's labels and camera: embodied depth, caption, depth text.

The paper computes them offline, once per image (§4.1); `add_derived_fields` does that when a
dataset is built, and the input pipeline can call it on the fly instead. `ed_jax.embodied` and
`ed_jax.text` are imported lazily so that reading a dataset does not load them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

DERIVED_KEYS = ("embodied_depth", "caption", "depth_text")


def compute_embodied_depth(
    example: Mapping[str, Any], *, max_depth: float = 80.0, fill: str = "fast"
) -> np.ndarray:
    """Embodied scene depth (the paper's final stage) of one example.

    Args:
      example: with `K` [3, 3], `plane_normal` [3], `plane_offset` [], `labels` [H, W] uint8
        and optionally `instances` [H, W].
      max_depth: metres; plane depths beyond are invalid before filling.
      fill: hole filling of `ed_jax.embodied.embodied_depth_stages` ("fast" or "telea").

    Returns:
      [H, W] float32 metres, > 0 everywhere.
    """
    try:
        from ed_jax.embodied import embodied_depth_stages
    except ImportError:  # package exports not written yet; the module is the same function
        from ed_jax.embodied.stages import embodied_depth_stages

    stages = embodied_depth_stages(
        np.asarray(example["K"]),
        np.asarray(example["plane_normal"]),
        np.asarray(example["plane_offset"]),
        np.asarray(example["labels"]),
        instances=None if example.get("instances") is None else np.asarray(example["instances"]),
        max_depth=max_depth,
        fill=fill,
    )
    # A copy: the stages share one buffer, and a view would keep all five alive.
    return np.array(stages.scene, np.float32, copy=True)


def compute_text_fields(
    example: Mapping[str, Any], embodied_depth: np.ndarray, *, captioner=None
) -> dict[str, str]:
    """Caption and per-object depth sentences of one example.

    The object depths come from the embodied depth (available at test time too), never from
    the ground truth.

    Args:
      example: with `labels` [H, W] and optionally `instances` [H, W].
      embodied_depth: [H, W] metres.
      captioner: anything with `.caption(labels, instances)`; default
        `ed_jax.text.SceneCaptioner()`.

    Returns:
      {"caption": str, "depth_text": the depth sentences joined by spaces, nearest first}.
    """
    from ed_jax.text import SceneCaptioner, depth_sentences, describe_objects

    labels = np.asarray(example["labels"])
    instances = example.get("instances")
    instances = None if instances is None else np.asarray(instances)
    captioner = captioner or SceneCaptioner()
    objects = describe_objects(np.asarray(embodied_depth), labels, instances)
    return {
        "caption": captioner.caption(labels, instances),
        "depth_text": " ".join(depth_sentences(objects)),
    }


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
