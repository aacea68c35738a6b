"""Cityscapes label ids, trainIds, names and colours, and the class groups the stages use.

The table follows the official Cityscapes ``labels.py`` (cityscapesScripts): label id, name,
trainId (255 = ignored in training) and the colour of the official colour palette. Label maps in
this library are always *label ids* (``uint8``), the format of Cityscapes' ``*_labelIds.png`` and
of KITTI semantics' ``semantic/`` folder; segmenters that predict trainIds map them through
:data:`TRAIN_ID_TO_LABEL_ID`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ed_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class CityscapesLabel:
    """One Cityscapes class.

    Attributes:
        label_id: id stored in label-id maps (0..33).
        name: official class name.
        train_id: id used by models trained on the 19 evaluated classes (255 = not trained).
        color: (R, G, B) colour of the official palette.
    """

    label_id: int
    name: str
    train_id: int
    color: tuple[int, int, int]


CITYSCAPES_LABELS: tuple[CityscapesLabel, ...] = (
    CityscapesLabel(0, "unlabeled", 255, (0, 0, 0)),
    CityscapesLabel(1, "ego vehicle", 255, (0, 0, 0)),
    CityscapesLabel(2, "rectification border", 255, (0, 0, 0)),
    CityscapesLabel(3, "out of roi", 255, (0, 0, 0)),
    CityscapesLabel(4, "static", 255, (0, 0, 0)),
    CityscapesLabel(5, "dynamic", 255, (111, 74, 0)),
    CityscapesLabel(6, "ground", 255, (81, 0, 81)),
    CityscapesLabel(7, "road", 0, (128, 64, 128)),
    CityscapesLabel(8, "sidewalk", 1, (244, 35, 232)),
    CityscapesLabel(9, "parking", 255, (250, 170, 160)),
    CityscapesLabel(10, "rail track", 255, (230, 150, 140)),
    CityscapesLabel(11, "building", 2, (70, 70, 70)),
    CityscapesLabel(12, "wall", 3, (102, 102, 156)),
    CityscapesLabel(13, "fence", 4, (190, 153, 153)),
    CityscapesLabel(14, "guard rail", 255, (180, 165, 180)),
    CityscapesLabel(15, "bridge", 255, (150, 100, 100)),
    CityscapesLabel(16, "tunnel", 255, (150, 120, 90)),
    CityscapesLabel(17, "pole", 5, (153, 153, 153)),
    CityscapesLabel(18, "polegroup", 255, (153, 153, 153)),
    CityscapesLabel(19, "traffic light", 6, (250, 170, 30)),
    CityscapesLabel(20, "traffic sign", 7, (220, 220, 0)),
    CityscapesLabel(21, "vegetation", 8, (107, 142, 35)),
    CityscapesLabel(22, "terrain", 9, (152, 251, 152)),
    CityscapesLabel(23, "sky", 10, (70, 130, 180)),
    CityscapesLabel(24, "person", 11, (220, 20, 60)),
    CityscapesLabel(25, "rider", 12, (255, 0, 0)),
    CityscapesLabel(26, "car", 13, (0, 0, 142)),
    CityscapesLabel(27, "truck", 14, (0, 0, 70)),
    CityscapesLabel(28, "bus", 15, (0, 60, 100)),
    CityscapesLabel(29, "caravan", 255, (0, 0, 90)),
    CityscapesLabel(30, "trailer", 255, (0, 0, 110)),
    CityscapesLabel(31, "train", 16, (0, 80, 100)),
    CityscapesLabel(32, "motorcycle", 17, (0, 0, 230)),
    CityscapesLabel(33, "bicycle", 18, (119, 11, 32)),
)

LABEL_BY_ID: dict[int, CityscapesLabel] = {label.label_id: label for label in CITYSCAPES_LABELS}
LABEL_BY_NAME: dict[str, CityscapesLabel] = {label.name: label for label in CITYSCAPES_LABELS}

# trainId (0..18) -> label id, the order of every Cityscapes-trained 19-class model.
TRAIN_ID_TO_LABEL_ID: tuple[int, ...] = tuple(
    label.label_id
    for label in sorted(
        (label for label in CITYSCAPES_LABELS if label.train_id != 255), key=lambda x: x.train_id
    )
)

ROAD_IDS: frozenset[int] = frozenset({7})
FLAT_GROUND_IDS: frozenset[int] = frozenset({6, 7, 8, 9, 10, 22})
SKY_IDS: frozenset[int] = frozenset({23})
# Things that stand upright on the ground: constructions, objects, vegetation, humans and
# vehicles (Cityscapes categories construction, object, nature minus terrain, human, vehicle),
# plus "static"/"dynamic" clutter. Void ids 0-3 (unlabeled, ego vehicle, borders) stay holes.
VERTICAL_IDS: frozenset[int] = frozenset(
    {4, 5, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 24, 25, 26, 27, 28, 29, 30, 31, 32, 33}
)


def _check_ids(name: str, ids: frozenset[int]) -> frozenset[int]:
    ids = frozenset(int(i) for i in ids)
    bad = sorted(i for i in ids if not 0 <= i <= 255)
    if bad:
        raise InputError(f"{name} must hold label ids in 0..255, got {bad}")
    return ids


@dataclasses.dataclass(frozen=True, kw_only=True)
class LabelGroups:
    """Which label ids count as road, flat ground, sky and vertical objects.

    Defaults are the paper's Cityscapes groups; pass other sets for other label spaces
    (e.g. a segmenter with a "curb" class that should count as ground).

    Attributes:
        road: ids of the road surface (stage "road").
        flat_ground: ids of every near-planar surface (stage "ground"); should contain ``road``.
        sky: ids set to the far value in the scene stage.
        vertical: ids of upright objects that inherit the depth of the ground they stand on.
    """

    road: frozenset[int] = ROAD_IDS
    flat_ground: frozenset[int] = FLAT_GROUND_IDS
    sky: frozenset[int] = SKY_IDS
    vertical: frozenset[int] = VERTICAL_IDS

    def __post_init__(self):
        for field in ("road", "flat_ground", "sky", "vertical"):
            object.__setattr__(self, field, _check_ids(field, getattr(self, field)))
        overlap = sorted(self.vertical & (self.flat_ground | self.sky))
        if overlap:
            raise InputError(f"vertical ids overlap flat_ground/sky ids: {overlap}")


# Bit codes of the label groups, one uint8 per pixel (a pixel can be road and flat ground).
ROAD_BIT, GROUND_BIT, SKY_BIT, VERTICAL_BIT = 1, 2, 4, 8


def group_codes(groups: LabelGroups) -> np.ndarray:
    """uint8 [256] lookup: the bit code (ROAD_BIT | GROUND_BIT | ...) of every label id."""
    table = np.zeros(256, dtype=np.uint8)
    for bit, ids in (
        (ROAD_BIT, groups.road),
        (GROUND_BIT, groups.flat_ground),
        (SKY_BIT, groups.sky),
        (VERTICAL_BIT, groups.vertical),
    ):
        table[list(ids)] |= bit
    return table


def membership_table(ids: frozenset[int]) -> np.ndarray:
    """Boolean lookup table [256]: ``table[label]`` is True for labels in ``ids``.

    Indexing a table with a uint8 label map is several times faster than ``np.isin``.
    """
    table = np.zeros(256, dtype=bool)
    table[list(ids)] = True
    return table


def label_mask(labels: np.ndarray, ids: frozenset[int]) -> np.ndarray:
    """Boolean mask (shape of ``labels``) of the pixels whose label id is in ``ids``."""
    labels = np.asarray(labels)
    if labels.dtype != np.uint8:
        if labels.size and (labels.min() < 0 or labels.max() > 255):
            raise InputError(
                f"labels must be label ids in 0..255, got range [{labels.min()}, {labels.max()}]"
            )
        labels = labels.astype(np.uint8)
    return membership_table(ids)[labels]


def train_ids_to_label_ids(train_ids: np.ndarray) -> np.ndarray:
    """Maps a trainId map (0..18; anything else -> 0 "unlabeled") to uint8 label ids."""
    table = np.zeros(256, dtype=np.uint8)
    table[: len(TRAIN_ID_TO_LABEL_ID)] = TRAIN_ID_TO_LABEL_ID
    train_ids = np.asarray(train_ids)
    return table[np.clip(train_ids, 0, 255).astype(np.uint8)]


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """Cityscapes palette colours uint8 [..., 3] for a label-id map [...]."""
    palette = np.zeros((256, 3), dtype=np.uint8)
    for label in CITYSCAPES_LABELS:
        palette[label.label_id] = label.color
    return palette[np.asarray(labels).astype(np.uint8)]
