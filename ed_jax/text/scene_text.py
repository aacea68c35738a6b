"""All text of one frame in one call: caption, object depths, depth sentences, T_combined."""

from __future__ import annotations

import dataclasses

import numpy as np

from ed_jax.text.captions import SceneCaptioner
from ed_jax.text.combined_text import combine_text
from ed_jax.text.depth_descriptions import ObjectDepth, depth_sentences, describe_objects
from ed_jax.text.tokenizer import ClipTokenizer


@dataclasses.dataclass(frozen=True)
class SceneText:
    """The language prior of one frame.

    Attributes:
        caption: scene caption (from `caption` when given, else the `SceneCaptioner`'s).
        objects: objects with depths, nearest first.
        sentences: one depth sentence per object, nearest first.
        depth_text: the depth sentences joined with spaces (all of them, untruncated).
        combined: T_combined fitted to the tokenizer's context.
    """

    caption: str
    objects: list[ObjectDepth]
    sentences: list[str]
    depth_text: str
    combined: str


def describe_scene(
    depth,
    labels,
    instances=None,
    *,
    caption: str | None = None,
    captioner: SceneCaptioner | None = None,
    name_class: bool = False,
    decimals: int = 1,
    statistic: str = "median",
    max_depth: float | None = None,
    use_caption: bool = True,
    use_depth: bool = True,
    tokenizer: ClipTokenizer | None = None,
) -> SceneText:
    """Caption, depth sentences and T_combined of a frame, segmenting its objects once.

    Args:
        depth: [H, W] metres, 0 = invalid (the embodied scene depth in the paper).
        labels: [H, W] Cityscapes label ids.
        instances: optional [H, W] instance ids.
        caption: a caption from elsewhere (e.g. `CaptionFiles`); None = captioner's.
        captioner: the scene captioner (its object classes and minimum size also pick
            the objects that get depth sentences); default `SceneCaptioner()`.
        name_class: "The car seems ..." instead of "This object seems ...".
        decimals: digits of d_i.
        statistic: "median" or "mean" over the object's valid depths.
        max_depth: optional cap on d_i (metres).
        use_caption, use_depth: ablation switches for T_combined.
        tokenizer: tokenizer whose context T_combined must fit (default: bundled).

    Returns:
        The `SceneText`.
    """
    captioner = SceneCaptioner() if captioner is None else captioner
    labels = np.asarray(labels)
    segmentation = captioner.segment(labels, instances)
    objects = describe_objects(
        depth, labels, statistic=statistic, max_depth=max_depth, segmentation=segmentation
    )
    if caption is None:
        caption = captioner.caption(labels, segmentation=segmentation)
    sentences = depth_sentences(objects, name_class, decimals=decimals)
    combined = combine_text(caption, sentences, use_caption, use_depth, tokenizer=tokenizer)
    return SceneText(
        caption=caption,
        objects=objects,
        sentences=sentences,
        depth_text=" ".join(sentences),
        combined=combined,
    )
