"""Objects of a segmented image: instances, or connected components per object class.

Both the scene captioner (where objects are) and the depth descriptions (how far
they are) start from the same object list, so they always talk about the same
objects.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.text.cityscapes_classes import OBJECT_CLASSES, class_name


@dataclasses.dataclass(frozen=True)
class ObjectRegion:
    """One object in an image.

    Attributes:
        region_id: its value in the region map returned with it (1, 2, ...).
        class_id: Cityscapes label id (majority label of its pixels).
        class_name: Cityscapes class name.
        pixel_count: number of pixels.
        centroid: (u, v) mean pixel position, u = column, v = row.
        bbox: (left, top, width, height) in pixels.
        instance_id: its value in the instance map, or 0 for a connected component.
    """

    region_id: int
    class_id: int
    class_name: str
    pixel_count: int
    centroid: tuple[float, float]
    bbox: tuple[int, int, int, int]
    instance_id: int


def _check_map(name: str, array, shape=None) -> np.ndarray:
    array = np.asarray(array)
    if array.ndim != 2:
        raise InputError(
            f"{name} must be a single [H, W] map (loop over a batch), got shape {array.shape}"
        )
    if shape is not None and array.shape != shape:
        raise InputError(f"{name} must have the labels' shape {shape}, got {array.shape}")
    if not np.issubdtype(array.dtype, np.integer):
        raise InputError(f"{name} must hold integer ids, got dtype {array.dtype}")
    return array


def _region(region_id, class_id, mask, instance_id) -> ObjectRegion:
    rows, cols = np.nonzero(mask)
    top, left = int(rows.min()), int(cols.min())
    bbox = (left, top, int(cols.max()) - left + 1, int(rows.max()) - top + 1)
    return ObjectRegion(
        region_id=region_id,
        class_id=int(class_id),
        class_name=class_name(class_id),
        pixel_count=int(rows.size),
        centroid=(float(cols.mean()), float(rows.mean())),
        bbox=bbox,
        instance_id=int(instance_id),
    )


def segment_objects(
    labels,
    instances=None,
    *,
    object_classes: Sequence[int] = OBJECT_CLASSES,
    min_pixels: int = 16,
    min_fraction: float = 5e-4,
    connectivity: int = 8,
) -> tuple[np.ndarray, list[ObjectRegion]]:
    """Splits a segmentation into objects.

    With an instance map, every non-zero instance id whose majority label is an
    object class is one object. Object-class pixels without an instance id (0),
    and all of them when `instances` is None, are split into connected components
    per class (`cv2.connectedComponentsWithStats`). Objects smaller than
    max(`min_pixels`, `min_fraction` of the image) are dropped: segmentation speckle says
    nothing reliable, and as depth sentences go nearest first, a near speck would take
    the place of a real object in CLIP's 77 tokens.

    Args:
        labels: [H, W] Cityscapes label ids.
        instances: optional [H, W] integer instance ids, 0 = no instance.
        object_classes: label ids that count as objects.
        min_pixels: minimum object size in pixels (>= 1).
        min_fraction: minimum object size as a fraction of the image (the default,
            0.05 %, is 233 pixels at KITTI's 1242 x 375; a person 40 m away covers ~300).
        connectivity: 4 or 8, for connected components.

    Returns:
        region_map: [H, W] int32, 0 = no object, k = `regions[k - 1]`.
        regions: the objects, instances first (by id) then components (by class, then
            cv2's raster order).
    """
    labels = _check_map("labels", labels)
    if instances is not None:
        instances = _check_map("instances", instances, labels.shape)
    if int(min_pixels) < 1:
        raise InputError(f"min_pixels must be >= 1, got {min_pixels!r}")
    if not 0.0 <= min_fraction < 1.0:
        raise InputError(f"min_fraction must be in [0, 1), got {min_fraction!r}")
    min_pixels = max(int(min_pixels), math.ceil(min_fraction * labels.size))
    if connectivity not in (4, 8):
        raise InputError(f"connectivity must be 4 or 8, got {connectivity!r}")
    object_classes = tuple(int(c) for c in object_classes)
    for c in object_classes:
        class_name(c)  # validates the id

    region_map = np.zeros(labels.shape, np.int32)
    regions: list[ObjectRegion] = []
    is_object_class = np.isin(labels, object_classes)
    unassigned = is_object_class.copy()

    if instances is not None:
        for instance_id in np.unique(instances[instances != 0]):
            mask = instances == instance_id
            counts = np.bincount(labels[mask].astype(np.int64).ravel())
            majority = int(np.argmax(counts))
            if majority not in object_classes:
                continue
            unassigned &= ~mask
            mask &= labels == majority
            if mask.sum() < min_pixels:
                continue
            regions.append(_region(len(regions) + 1, majority, mask, instance_id))
            region_map[mask] = len(regions)

    for class_id in object_classes:
        mask = unassigned & (labels == class_id)
        if mask.sum() < min_pixels:
            continue
        count, components, stats, centroids = cv2.connectedComponentsWithStats(
            mask.astype(np.uint8), connectivity=connectivity
        )
        # cv2's statistics give size, box and centroid without one full-image mask per component.
        new_ids = np.zeros(count, np.int32)
        for component in range(1, count):  # 0 is the background
            area = int(stats[component, cv2.CC_STAT_AREA])
            if area < min_pixels:
                continue
            left, top, w, h = (int(v) for v in stats[component, :4])
            regions.append(
                ObjectRegion(
                    region_id=len(regions) + 1,
                    class_id=class_id,
                    class_name=class_name(class_id),
                    pixel_count=area,
                    centroid=(float(centroids[component, 0]), float(centroids[component, 1])),
                    bbox=(left, top, w, h),
                    instance_id=0,
                )
            )
            new_ids[component] = len(regions)
        # Components lie on still-unassigned pixels, where region_map is 0.
        region_map += new_ids[components]
    return region_map, regions
