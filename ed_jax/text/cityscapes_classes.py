"""Cityscapes label ids as words: names, plurals, and which classes count as objects.

Label ids are Cityscapes' `labelId`s (0-33), the values of the segmentation maps
used throughout ed_jax (road 7, car 26, sky 23, ...).
"""

from __future__ import annotations

from ed_jax.errors import InputError

CLASS_NAMES: dict[int, str] = {
    0: "unlabeled",
    1: "ego vehicle",
    2: "rectification border",
    3: "out of roi",
    4: "static",
    5: "dynamic",
    6: "ground",
    7: "road",
    8: "sidewalk",
    9: "parking",
    10: "rail track",
    11: "building",
    12: "wall",
    13: "fence",
    14: "guard rail",
    15: "bridge",
    16: "tunnel",
    17: "pole",
    18: "polegroup",
    19: "traffic light",
    20: "traffic sign",
    21: "vegetation",
    22: "terrain",
    23: "sky",
    24: "person",
    25: "rider",
    26: "car",
    27: "truck",
    28: "bus",
    29: "caravan",
    30: "trailer",
    31: "train",
    32: "motorcycle",
    33: "bicycle",
}

# Cityscapes' "thing" classes (those with instance ids): countable objects standing on the
# ground. Traffic lights and signs are left out on purpose: they hang above the ground, and
# embodied depth (which extends the ground contact point up vertical objects) puts them far
# too near (on KITTI drive 0023: 6 m where the LiDAR says 23 m).
OBJECT_CLASSES: tuple[int, ...] = (24, 25, 26, 27, 28, 29, 30, 31, 32, 33)

# Words a caption uses for a class; the plural is used for counts above one.
_CAPTION_WORDS: dict[int, tuple[str, str]] = {
    6: ("ground", "ground"),
    7: ("road", "road"),
    8: ("sidewalk", "sidewalks"),
    9: ("parking lot", "parking lots"),
    10: ("rail track", "rail tracks"),
    11: ("building", "buildings"),
    12: ("wall", "walls"),
    13: ("fence", "fences"),
    14: ("guard rail", "guard rails"),
    15: ("bridge", "bridges"),
    16: ("tunnel", "tunnels"),
    17: ("pole", "poles"),
    19: ("traffic light", "traffic lights"),
    20: ("traffic sign", "traffic signs"),
    21: ("tree", "trees"),
    22: ("grass", "grass"),
    23: ("sky", "sky"),
    24: ("person", "people"),
    25: ("rider", "riders"),
    26: ("car", "cars"),
    27: ("truck", "trucks"),
    28: ("bus", "buses"),
    29: ("caravan", "caravans"),
    30: ("trailer", "trailers"),
    31: ("train", "trains"),
    32: ("motorcycle", "motorcycles"),
    33: ("bicycle", "bicycles"),
}


def class_name(label_id: int) -> str:
    """Cityscapes name of a label id ("car" for 26); `ValueError` for unknown ids."""
    if int(label_id) not in CLASS_NAMES:
        raise InputError(f"label_id must be a Cityscapes label id 0-33, got {label_id!r}")
    return CLASS_NAMES[int(label_id)]


def caption_word(label_id: int, count: int = 1) -> str:
    """Word a caption uses for `count` objects of a class ("car", "cars", "people")."""
    singular, plural = _CAPTION_WORDS.get(int(label_id), (class_name(label_id),) * 2)
    return singular if count == 1 else plural
