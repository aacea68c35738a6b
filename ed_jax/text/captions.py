"""Scene captions: from caption files, or built from the segmentation.

The paper captions images with ExpansionNet-v2; its KITTI captions were
published as one `.txt` per image in a tree mirroring the image tree, which
`CaptionFiles` reads (and writes). `SceneCaptioner` needs no captioning model:
it says which classes are present, how many objects and where, e.g.

    "A road with three cars on the left, a truck ahead and trees on the right."

Both implement the `Captioner` protocol (`caption_example(example) -> str`) so a
data pipeline can take either.
"""

from __future__ import annotations

import os
import pathlib
import re
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from ed_jax.errors import InputError
from ed_jax.text.cityscapes_classes import OBJECT_CLASSES, caption_word
from ed_jax.text.objects import segment_objects

# Flat classes that can be the caption's subject ("A road with ..."), by preference on ties.
GROUND_SUBJECTS: dict[int, str] = {
    7: "A road",
    8: "A sidewalk",
    9: "A parking lot",
    6: "Open ground",
    10: "A rail track",
    22: "A grassy field",
}
# Background classes a caption mentions, with the phrase used for them.
STUFF_PHRASES: dict[int, str] = {
    8: "a sidewalk",
    9: "a parking lot",
    11: "buildings",
    12: "a wall",
    13: "a fence",
    14: "a guard rail",
    15: "a bridge",
    16: "a tunnel",
    17: "poles",
    19: "traffic lights",
    20: "traffic signs",
    21: "trees",
    22: "grass",
}
_NUMBER_WORDS = "zero one two three four five six seven eight nine ten eleven twelve".split()
_POSITION_ORDER = ("on the left", "ahead", "on the right")


_LEFT_RIGHT = re.compile(r"\b(left|right)\b", re.IGNORECASE)


def mirror_caption(caption: str) -> str:
    """The caption of the mirrored image, for captions that cannot be rebuilt: left <-> right.

    For captions from files (another captioner's). A caption `SceneCaptioner` made is
    rebuilt from the mirrored labels instead, which is exact: the swap alone would keep
    the left-to-right order of its phrases and the tie of an object on a third's boundary.
    The case of the first letter is kept ("Left" -> "Right").
    """

    def swap(match: re.Match) -> str:
        word = match.group(0)
        other = "right" if word.lower() == "left" else "left"
        return other.capitalize() if word[0].isupper() else other

    return _LEFT_RIGHT.sub(swap, caption)


class Captioner(Protocol):
    """Anything that captions a dataset example (a mapping of arrays and metadata)."""

    def caption_example(self, example: Mapping[str, Any]) -> str: ...


def count_phrase(count: int, word_singular: str, word_plural: str) -> str:
    """Counted noun phrase: "a car", "three cars", "13 cars"."""
    if count == 1:
        article = "an" if word_singular[0] in "aeiou" else "a"
        return f"{article} {word_singular}"
    number = _NUMBER_WORDS[count] if count < len(_NUMBER_WORDS) else str(count)
    return f"{number} {word_plural}"


def join_phrases(phrases: Sequence[str]) -> str:
    """Joins phrases as "a, b and c"."""
    if len(phrases) <= 1:
        return "".join(phrases)
    return ", ".join(phrases[:-1]) + " and " + phrases[-1]


def horizontal_position(u: float, width: int) -> str:
    """Where column u lies in an image `width` wide: "on the left", "ahead" or "on the right"."""
    third = width / 3.0
    if u < third:
        return "on the left"
    if u >= 2 * third:
        return "on the right"
    return "ahead"


class SceneCaptioner:
    """Captions a scene from its Cityscapes segmentation (and instances).

    Args:
        object_classes: countable classes (counted per instance or component).
        min_pixels, min_fraction: minimum object size, in pixels and as a fraction of the
            image (see `segment_objects`).
        min_stuff_fraction: background classes covering less of the image are not mentioned.
        max_object_phrases: at most this many object phrases ("three cars on the left"),
            most numerous classes first.
        max_stuff_phrases: at most this many background phrases ("trees on the right"),
            largest first. Both limits keep captions short: CLIP sees 77 tokens and the
            depth sentences (about 21 tokens each) follow the caption.
    """

    def __init__(
        self,
        *,
        object_classes: Sequence[int] = OBJECT_CLASSES,
        min_pixels: int = 16,
        min_fraction: float = 5e-4,
        min_stuff_fraction: float = 0.02,
        max_object_phrases: int = 3,
        max_stuff_phrases: int = 2,
    ):
        if not 0.0 <= min_stuff_fraction < 1.0:
            raise InputError(f"min_stuff_fraction must be in [0, 1), got {min_stuff_fraction!r}")
        if max_object_phrases < 0 or max_stuff_phrases < 0:
            raise InputError(
                f"max_object_phrases and max_stuff_phrases must be >= 0, got "
                f"{max_object_phrases!r} and {max_stuff_phrases!r}"
            )
        self.object_classes = tuple(object_classes)
        self.min_pixels = int(min_pixels)
        self.min_fraction = float(min_fraction)
        self.min_stuff_fraction = float(min_stuff_fraction)
        self.max_object_phrases = int(max_object_phrases)
        self.max_stuff_phrases = int(max_stuff_phrases)

    def segment(self, labels, instances=None):
        """`segment_objects` with this captioner's object classes and minimum size."""
        return segment_objects(
            labels,
            instances,
            object_classes=self.object_classes,
            min_pixels=self.min_pixels,
            min_fraction=self.min_fraction,
        )

    def _object_phrases(self, labels, regions) -> list[str]:
        width = labels.shape[1]
        counts: dict[int, dict[str, int]] = {}
        for region in regions:
            position = horizontal_position(region.centroid[0], width)
            by_position = counts.setdefault(region.class_id, {})
            by_position[position] = by_position.get(position, 0) + 1
        # Most numerous classes first; within a class, left to right.
        classes = sorted(counts, key=lambda c: (-sum(counts[c].values()), c))
        phrases = []
        for class_id in classes:
            for position in _POSITION_ORDER:
                n = counts[class_id].get(position, 0)
                if n:
                    words = caption_word(class_id, 1), caption_word(class_id, 2)
                    phrases.append(f"{count_phrase(n, *words)} {position}")
        return phrases

    def _stuff_phrases(self, labels, ground_class) -> list[str]:
        height, width = labels.shape
        columns = np.arange(width)
        thirds = np.minimum((3 * columns) // width, 2)  # 0 left, 1 centre, 2 right
        found = []
        for class_id, phrase in STUFF_PHRASES.items():
            if class_id == ground_class:
                continue
            mask = labels == class_id
            area = int(mask.sum())
            if area < max(1, self.min_stuff_fraction * height * width):
                continue
            shares = np.bincount(thirds, weights=mask.sum(axis=0), minlength=3) / area
            if shares[0] >= 0.25 and shares[2] >= 0.25:
                position = "on both sides"
            else:
                position = _POSITION_ORDER[int(np.argmax(shares))]
            found.append((-area, f"{phrase} {position}"))
        return [phrase for _, phrase in sorted(found)]

    def caption(self, labels, instances=None, *, segmentation=None) -> str:
        """Caption of one segmented image.

        Args:
            labels: [H, W] Cityscapes label ids.
            instances: optional [H, W] instance ids (0 = none).
            segmentation: `self.segment(labels, instances)` when already computed.

        Returns:
            One sentence, e.g. "A road with three cars on the left and trees on the right."
        """
        labels = np.asarray(labels)
        if labels.ndim != 2:
            raise InputError(f"labels must be one [H, W] map, got shape {labels.shape}")
        ground_areas = {c: int((labels == c).sum()) for c in GROUND_SUBJECTS}
        ground_class = max(GROUND_SUBJECTS, key=lambda c: ground_areas[c])
        if ground_areas[ground_class] == 0:
            ground_class, subject = None, "A scene"
        else:
            subject = GROUND_SUBJECTS[ground_class]
        _, regions = self.segment(labels, instances) if segmentation is None else segmentation
        phrases = self._object_phrases(labels, regions)[: self.max_object_phrases]
        phrases += self._stuff_phrases(labels, ground_class)[: self.max_stuff_phrases]
        if not phrases:
            return f"{subject}."
        return f"{subject} with {join_phrases(phrases)}."

    def caption_example(self, example: Mapping[str, Any]) -> str:
        """Caption of an example with `labels` (and optionally `instances`)."""
        if "labels" not in example:
            raise InputError(f"example must have 'labels', got keys {sorted(example)}")
        return self.caption(example["labels"], example.get("instances"))


class CaptionFiles:
    """Captions stored as one text file per image, in a tree mirroring the images.

    `image_root/a/b/0000000005.png` has its caption in `caption_root/a/b/0000000005.txt`
    (the layout of the published ExpansionNet-v2 KITTI captions). A file with several
    lines is read as several sentences.

    Args:
        caption_root: root folder of the caption tree.
        image_root: root of the image tree; image paths given relative to it may also be
            given as absolute paths under it.
        suffix: caption file extension.
    """

    def __init__(
        self,
        caption_root: str | os.PathLike,
        image_root: str | os.PathLike | None = None,
        *,
        suffix: str = ".txt",
    ):
        if not suffix.startswith("."):
            raise InputError(f"suffix must start with '.', got {suffix!r}")
        self.caption_root = pathlib.Path(caption_root)
        self.image_root = pathlib.Path(image_root) if image_root is not None else None
        self.suffix = suffix

    def caption_path(self, image_path: str | os.PathLike) -> pathlib.Path:
        """Caption file of an image (relative to `image_root`, or absolute under it)."""
        image_path = pathlib.Path(image_path)
        if image_path.is_absolute():
            if self.image_root is None:
                raise InputError(
                    f"image_path {str(image_path)!r} is absolute but no image_root was given"
                )
            try:
                image_path = image_path.relative_to(self.image_root)
            except ValueError:
                raise InputError(
                    f"image_path {str(image_path)!r} is not under image_root "
                    f"{str(self.image_root)!r}"
                ) from None
        if ".." in image_path.parts:
            raise InputError(f"image_path must not leave the tree, got {str(image_path)!r}")
        return self.caption_root / image_path.with_suffix(self.suffix)

    def caption(self, image_path: str | os.PathLike) -> str:
        """The caption of an image; `FileNotFoundError` naming the file when it is missing."""
        path = self.caption_path(image_path)
        if not path.is_file():
            raise InputError(f"no caption file {str(path)!r} for image {str(image_path)!r}")
        lines = [re.sub(r"\s+", " ", line).strip() for line in path.read_text("utf-8").split("\n")]
        sentences = []
        for line in filter(None, lines):
            sentences.append(line if line[-1] in ".!?" else line + ".")
        return " ".join(sentences)

    def write(self, image_path: str | os.PathLike, caption: str) -> pathlib.Path:
        """Writes an image's caption file (creating folders); returns its path."""
        path = self.caption_path(image_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(caption.strip() + "\n", encoding="utf-8")
        return path

    def caption_example(self, example: Mapping[str, Any]) -> str:
        """Caption of an example with an `image_path` (str or bytes)."""
        if "image_path" not in example:
            raise InputError(f"example must have 'image_path', got keys {sorted(example)}")
        image_path = example["image_path"]
        if isinstance(image_path, bytes):
            image_path = image_path.decode("utf-8")
        return self.caption(str(image_path))
