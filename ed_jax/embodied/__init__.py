"""Camera-model embodied depth (paper §3): plane depth extended to the whole scene.

Public API:
  * :func:`embodied_depth_stages` -> :class:`EmbodiedStages` (surface, road, ground,
    extended_ground, scene + masks), batched, NumPy in/out.
  * Label sets: :class:`LabelGroups`, :data:`CITYSCAPES_LABELS`, :func:`label_mask`.
  * Fills: :func:`fill_holes` ("fast" push-pull pyramid, "telea").
  * Segmenters: :class:`LabelFileSegmenter`, :class:`OnnxSegmenter`, :func:`make_segmenter`.
  * Planes: :func:`nominal_plane`, :func:`calib_plane`, :func:`lidar_plane`.
"""

from ed_jax.embodied.fill import FILL_METHODS, fill_holes, fill_pyramid, fill_telea
from ed_jax.embodied.label_sets import (
    CITYSCAPES_LABELS,
    FLAT_GROUND_IDS,
    ROAD_IDS,
    SKY_IDS,
    TRAIN_ID_TO_LABEL_ID,
    VERTICAL_IDS,
    CityscapesLabel,
    LabelGroups,
    colorize_labels,
    group_codes,
    label_mask,
    train_ids_to_label_ids,
)
from ed_jax.embodied.plane_choice import (
    PLANE_CHOICES,
    calib_plane,
    lidar_plane,
    nominal_plane,
    plane_description,
)
from ed_jax.embodied.segmenter import (
    LabelFileSegmenter,
    OnnxSegmenter,
    OnnxSegmenterConfig,
    Segmenter,
    make_segmenter,
)
from ed_jax.embodied.stages import STAGES, EmbodiedStages, embodied_depth_stages

__all__ = [
    "CITYSCAPES_LABELS",
    "FILL_METHODS",
    "FLAT_GROUND_IDS",
    "PLANE_CHOICES",
    "ROAD_IDS",
    "SKY_IDS",
    "STAGES",
    "TRAIN_ID_TO_LABEL_ID",
    "VERTICAL_IDS",
    "CityscapesLabel",
    "EmbodiedStages",
    "LabelFileSegmenter",
    "LabelGroups",
    "OnnxSegmenter",
    "OnnxSegmenterConfig",
    "Segmenter",
    "calib_plane",
    "colorize_labels",
    "embodied_depth_stages",
    "fill_holes",
    "fill_pyramid",
    "fill_telea",
    "group_codes",
    "label_mask",
    "lidar_plane",
    "make_segmenter",
    "nominal_plane",
    "plane_description",
    "train_ids_to_label_ids",
]
