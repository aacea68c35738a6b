"""The KITTI benchmark (KB) crop: the bottom 352 rows and the centred 1216 columns.

BTS, AdaBins, NeWCRFs and WorDepth train and predict on this crop (``--do_kb_crop``), which
fixes the size of KITTI's slightly varying frames (375×1242, 370×1224, ...). The one
definition of it in ed_jax: the data pipelines cut it, the intrinsics follow it
(``crop_intrinsics(K, *kb_crop_offsets(H, W))``) and evaluation pastes a prediction back.
"""

from __future__ import annotations

import numpy as np

from ed_jax.errors import InputError

KB_CROP_HEIGHT = 352
KB_CROP_WIDTH = 1216
#: (rows, cols) of the KB crop.
KB_CROP_HW = (KB_CROP_HEIGHT, KB_CROP_WIDTH)


def kb_crop_offsets(height: int, width: int) -> tuple[int, int]:
    """(top, left) of the KB crop in a ``height`` × ``width`` frame (pixels)."""
    if int(height) < 1 or int(width) < 1:
        raise InputError(f"image size must be positive, got {height}x{width}")
    if height < KB_CROP_HEIGHT or width < KB_CROP_WIDTH:
        raise InputError(
            f"image size must be at least {KB_CROP_HEIGHT}x{KB_CROP_WIDTH} for the KB crop, "
            f"got {height}x{width}"
        )
    return int(height) - KB_CROP_HEIGHT, (int(width) - KB_CROP_WIDTH) // 2


def kb_crop(array: np.ndarray) -> np.ndarray:
    """The KB crop of ``array`` [H, W, ...] (a view): [352, 1216, ...]."""
    top, left = kb_crop_offsets(*np.shape(array)[:2])
    return array[top : top + KB_CROP_HEIGHT, left : left + KB_CROP_WIDTH]


def uncrop_kb(pred: np.ndarray, full_hw: tuple[int, int]) -> np.ndarray:
    """Pastes a [352, 1216, ...] prediction into a zero [H, W, ...] canvas (the reference's
    uncropping: pixels outside the crop are 0, i.e. invalid)."""
    if tuple(pred.shape[:2]) != KB_CROP_HW:
        raise InputError(f"pred must be {KB_CROP_HW}, got {pred.shape[:2]}")
    top, left = kb_crop_offsets(*full_hw)
    canvas = np.zeros(tuple(full_hw) + pred.shape[2:], dtype=pred.dtype)
    canvas[top : top + KB_CROP_HEIGHT, left : left + KB_CROP_WIDTH] = pred
    return canvas
