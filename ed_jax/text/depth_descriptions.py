"""Per-object depth descriptions (paper §4.1).

For objects O_1..O_N, d_i is a robust statistic (the median by default) of the
scene depth over the object's pixels and r_i its rank from nearest (1) to
farthest; each object gets the paper's sentence

    "This object seems to be {d_i} m away and ranks as the {r_i}-th farthest in distance."

(the paper's wording: rank 1 is the *nearest* object, "1st farthest" included).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ed_jax.errors import InputError
from ed_jax.text.cityscapes_classes import OBJECT_CLASSES
from ed_jax.text.objects import ObjectRegion, segment_objects

DEPTH_TEMPLATE = (
    "{subject} seems to be {depth} m away and ranks as the {rank} farthest in distance."
)
_STATISTICS = ("median", "mean")


@dataclasses.dataclass(frozen=True)
class ObjectDepth:
    """An object with its distance.

    Attributes:
        class_id: Cityscapes label id.
        class_name: Cityscapes class name ("car").
        depth: d_i, metres: the statistic of the valid depths over its pixels.
        rank: r_i, 1 = nearest, N = farthest.
        pixel_count: object size in pixels.
        valid_pixel_count: pixels of it with valid (> 0) depth.
        region: the object's region (centroid, bbox, instance id).
    """

    class_id: int
    class_name: str
    depth: float
    rank: int
    pixel_count: int
    valid_pixel_count: int
    region: ObjectRegion


def _region_statistics(depth, region_map, count: int, statistic: str):
    """Per-region statistic of the valid (> 0) depths, in one sort instead of one mask per object.

    Returns:
        values: [count + 1] float64, values[k] for region k (0 = background, unused).
        valid_counts: [count + 1] valid pixels per region.
    """
    valid = (region_map > 0) & (depth > 0)
    ids = region_map[valid].astype(np.int64)
    values = depth[valid].astype(np.float64)
    valid_counts = np.bincount(ids, minlength=count + 1)
    out = np.zeros(count + 1, np.float64)
    if statistic == "mean":
        sums = np.bincount(ids, weights=values, minlength=count + 1)
        np.divide(sums, valid_counts, out=out, where=valid_counts > 0)
        return out, valid_counts
    order = np.lexsort((values, ids))  # by region, then by depth
    ordered = values[order]
    starts = np.concatenate([[0], np.cumsum(valid_counts)[:-1]])
    present = valid_counts > 0
    low = starts[present] + (valid_counts[present] - 1) // 2
    high = starts[present] + valid_counts[present] // 2
    out[present] = 0.5 * (ordered[low] + ordered[high])  # the median, as np.median defines it
    return out, valid_counts


def ordinal(number: int) -> str:
    """English ordinal: 1st, 2nd, 3rd, 4th, 11th, 12th, 13th, 21st, 22nd, 101st, 111th."""
    if int(number) != number or number < 0:
        raise InputError(f"number must be a non-negative integer, got {number!r}")
    number = int(number)
    if number % 100 in (11, 12, 13):
        return f"{number}th"
    suffix = {1: "st", 2: "nd", 3: "rd"}.get(number % 10, "th")
    return f"{number}{suffix}"


def describe_objects(
    depth,
    labels,
    instances=None,
    *,
    object_classes: Sequence[int] = OBJECT_CLASSES,
    min_pixels: int = 16,
    min_fraction: float = 5e-4,
    statistic: str = "median",
    max_depth: float | None = None,
    segmentation: tuple[np.ndarray, Sequence[ObjectRegion]] | None = None,
) -> list[ObjectDepth]:
    """Objects of a scene with their depths, nearest first.

    Args:
        depth: [H, W] metres, 0 = invalid (embodied scene depth when available,
            any depth map otherwise); invalid pixels are left out of d_i.
        labels: [H, W] Cityscapes label ids.
        instances: optional [H, W] instance ids (0 = none); without them objects are
            connected components per object class.
        object_classes: label ids that count as objects.
        min_pixels, min_fraction: minimum object size, in pixels and as a fraction of
            the image (see `segment_objects`).
        statistic: "median" (robust to boundary pixels that hit the background) or "mean".
        max_depth: optional cap on d_i in metres (e.g. the model's max depth).
        segmentation: `segment_objects(labels, instances, ...)` when already computed
            (the captioner uses the same objects); then `instances`, `object_classes`
            and the minimum sizes are not used.

    Returns:
        One `ObjectDepth` per object with at least one valid depth pixel, sorted by
        (depth, larger first, class id); `rank` is the 1-based position in that order.
    """
    depth = np.asarray(depth)
    labels = np.asarray(labels)
    if depth.ndim != 2 or depth.shape != labels.shape:
        raise InputError(
            f"depth must be [H, W] with the labels' shape {labels.shape}, got {depth.shape}"
        )
    if not np.all(np.isfinite(depth)) or np.any(depth < 0):
        raise InputError("depth must be finite and >= 0 (0 = invalid); got NaN/inf/negative")
    if statistic not in _STATISTICS:
        raise InputError(f"statistic must be one of {sorted(_STATISTICS)}, got {statistic!r}")
    if max_depth is not None and not max_depth > 0:
        raise InputError(f"max_depth must be > 0, got {max_depth!r}")

    if segmentation is None:
        segmentation = segment_objects(
            labels,
            instances,
            object_classes=object_classes,
            min_pixels=min_pixels,
            min_fraction=min_fraction,
        )
    region_map, regions = segmentation
    if np.shape(region_map) != labels.shape:
        raise InputError(
            f"segmentation's region map must have the labels' shape {labels.shape}, "
            f"got {np.shape(region_map)}"
        )
    values, valid_counts = _region_statistics(depth, region_map, len(regions), statistic)
    measured = []
    for region in regions:
        valid = int(valid_counts[region.region_id])
        if valid == 0:
            continue
        d = float(values[region.region_id])
        if max_depth is not None:
            d = min(d, float(max_depth))
        measured.append((d, region, valid))
    measured.sort(key=lambda item: (item[0], -item[1].pixel_count, item[1].class_id))
    return [
        ObjectDepth(
            class_id=region.class_id,
            class_name=region.class_name,
            depth=d,
            rank=rank,
            pixel_count=region.pixel_count,
            valid_pixel_count=valid,
            region=region,
        )
        for rank, (d, region, valid) in enumerate(measured, start=1)
    ]


def depth_sentence(obj: ObjectDepth, *, name_class: bool = False, decimals: int = 1) -> str:
    """The paper's sentence for one object.

    Args:
        obj: the object.
        name_class: "The car seems to be ..." instead of "This object seems to be ...".
        decimals: digits after the decimal point of d_i.
    """
    subject = f"The {obj.class_name}" if name_class else "This object"
    return DEPTH_TEMPLATE.format(
        subject=subject, depth=f"{obj.depth:.{int(decimals)}f}", rank=ordinal(obj.rank)
    )


def depth_sentences(
    objects: Sequence[ObjectDepth], name_class: bool = False, *, decimals: int = 1
) -> list[str]:
    """One depth sentence per object, nearest first (the order truncation relies on)."""
    if decimals < 0:
        raise InputError(f"decimals must be >= 0, got {decimals!r}")
    ordered = sorted(objects, key=lambda obj: obj.rank)
    return [depth_sentence(obj, name_class=name_class, decimals=decimals) for obj in ordered]
