"""Evaluation crops for KITTI: Garg (ECCV 2016) and Eigen (NIPS 2014).

The fractions are those of the BTS / NeWCRFs / WorDepth evaluation code
(DESIGN.md §4). Two Garg variants appear in the literature and give different
numbers, so callers must say which one a result uses:

- ``"full"``: the fractions are applied to the full-resolution ground truth
  (e.g. 375×1242); a prediction on the 352×1216 KB crop is first pasted back
  into a zero canvas of that size (BTS/WorDepth with ``--do_kb_crop``).
- ``"kb"``: the ground truth is first cut to the KB crop (352×1216) and the
  fractions are applied to that crop.
"""

from __future__ import annotations

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.kb_crop import KB_CROP_HW, kb_crop, uncrop_kb  # noqa: F401  (re-exported)

#: Garg crop as fractions (row start, row end, col start, col end) of the image size.
GARG_FRACTIONS = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
#: Eigen crop fractions for KITTI.
EIGEN_FRACTIONS = (0.3324324, 0.91351351, 0.0359477, 0.96405229)

CROP_NAMES = ("none", "garg", "eigen")
GARG_VARIANTS = ("full", "kb")


def _check_size(height: int, width: int) -> None:
    if int(height) <= 0 or int(width) <= 0:
        raise InputError(f"height and width must be > 0, got height={height} width={width}")


def fraction_crop_mask(height: int, width: int, fractions: tuple[float, float, float, float]):
    """Boolean [H, W] mask that is True inside rows [f0·H, f1·H) and cols [f2·W, f3·W).

    The bounds are truncated to integers exactly like the reference code's ``int(...)``.
    """
    _check_size(height, width)
    top, bottom, left, right = fractions
    mask = np.zeros((height, width), dtype=bool)
    mask[int(top * height) : int(bottom * height), int(left * width) : int(right * width)] = True
    return mask


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """Garg crop as a boolean [H, W] mask (apply to the image it is sized for)."""
    return fraction_crop_mask(height, width, GARG_FRACTIONS)


def eigen_crop_mask(height: int, width: int) -> np.ndarray:
    """Eigen crop (KITTI) as a boolean [H, W] mask."""
    return fraction_crop_mask(height, width, EIGEN_FRACTIONS)


def crop_mask(name: str, height: int, width: int) -> np.ndarray:
    """Mask for crop ``name`` in {"none", "garg", "eigen"} on an [H, W] image."""
    if name == "none":
        _check_size(height, width)
        return np.ones((height, width), dtype=bool)
    if name == "garg":
        return garg_crop_mask(height, width)
    if name == "eigen":
        return eigen_crop_mask(height, width)
    raise InputError(f"crop must be one of {CROP_NAMES}, got {name!r}")
