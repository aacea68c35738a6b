"""Per-example transforms of the input pipeline: crops, horizontal flip, photometric jitter.

Each takes and returns an example dict. "Spatial" arrays are those whose first two dimensions
equal the image's (image, depth, sparse_depth, labels, instances, embodied_depth, ...); the
camera keys (K, plane_normal) are updated so that geometry stays consistent with the pixels.

Text stays true to the pixels too: a field ``<key>_flipped`` holds what ``<key>`` is for the
mirrored image (the text feature of the caption of the mirrored labels, for instance, where
"on the left" has become "on the right"), and `horizontal_flip` swaps the two.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.kb_crop import KB_CROP_HEIGHT, KB_CROP_WIDTH, kb_crop_offsets

#: Suffix of a field holding the mirrored example's counterpart of another field.
FLIPPED_SUFFIX = "_flipped"


def image_size(example: dict[str, Any]) -> tuple[int, int]:
    """(H, W) of the example's image."""
    image = example.get("image")
    if image is None or np.ndim(image) != 3:
        raise InputError("example must hold an 'image' [H, W, 3]")
    return int(image.shape[0]), int(image.shape[1])


def spatial_keys(example: dict[str, Any]) -> list[str]:
    """Keys of the arrays laid out like the image ([H, W, ...])."""
    height, width = image_size(example)
    return [
        key
        for key, value in example.items()
        if isinstance(value, np.ndarray) and value.ndim >= 2 and value.shape[:2] == (height, width)
    ]


def crop(example: dict[str, Any], top: int, left: int, height: int, width: int) -> dict:
    """Crops every spatial array to rows [top, top+height), cols [left, left+width); shifts K."""
    full_height, full_width = image_size(example)
    if not (0 <= top and top + height <= full_height and 0 <= left and left + width <= full_width):
        raise InputError(
            f"crop (top={top}, left={left}, height={height}, width={width}) does not fit in "
            f"the image of size {full_height}x{full_width}"
        )
    out = dict(example)
    for key in spatial_keys(example):
        out[key] = example[key][top : top + height, left : left + width]
    if "K" in example:
        K = np.array(example["K"], np.float32)
        K[0, 2] -= left
        K[1, 2] -= top
        out["K"] = K
    return out


def kb_crop(example: dict[str, Any]) -> dict:
    """The KITTI benchmark crop 352 × 1216 (fixes the size of KITTI's varying frames)."""
    top, left = kb_crop_offsets(*image_size(example))
    return crop(example, top, left, KB_CROP_HEIGHT, KB_CROP_WIDTH)


def random_crop(example: dict, size: tuple[int, int], rng: np.random.Generator) -> dict:
    """A crop of `size` = (h, w) at a uniformly random position."""
    height, width = image_size(example)
    crop_height, crop_width = size
    if crop_height > height or crop_width > width:
        raise InputError(f"crop_size {size} is larger than the image {height}x{width}")
    top = int(rng.integers(0, height - crop_height + 1))
    left = int(rng.integers(0, width - crop_width + 1))
    return crop(example, top, left, crop_height, crop_width)


def center_crop(example: dict, size: tuple[int, int]) -> dict:
    """A crop of `size` = (h, w) at the centre (bottom-aligned rows would drop the road)."""
    height, width = image_size(example)
    crop_height, crop_width = size
    if crop_height > height or crop_width > width:
        raise InputError(f"crop_size {size} is larger than the image {height}x{width}")
    return crop(
        example, (height - crop_height) // 2, (width - crop_width) // 2, crop_height, crop_width
    )


def horizontal_flip(example: dict[str, Any]) -> dict:
    """Mirrors every spatial array left-right and the camera with it.

    Under the integer-pixel-centre convention column u maps to W − 1 − u, so the principal
    point becomes cx' = W − 1 − cx; the camera's x axis flips, so the ground normal's x
    component changes sign (the roll flips, height and pitch stay).

    A field with a counterpart ``<key>_flipped`` (see the module docstring) is swapped with
    it, so the flip is its own inverse and the text describes the mirrored scene.
    """
    _, width = image_size(example)
    out = dict(example)
    for key in spatial_keys(example):
        out[key] = example[key][:, ::-1]
    for key in example:
        base = key.removesuffix(FLIPPED_SUFFIX)
        if key.endswith(FLIPPED_SUFFIX) and base in example:
            out[base], out[key] = example[key], example[base]
    if "K" in example:
        K = np.array(example["K"], np.float32)
        K[0, 2] = (width - 1) - K[0, 2]
        out["K"] = K
    for key in ("plane_normal", "prior_plane_normal"):  # the true plane and the prior's
        if key in example:
            normal = np.array(example[key], np.float32)
            normal[0] = -normal[0]
            out[key] = normal
    return out


def to_float_image(image: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] → float32 in [0, 1] (float input is returned as float32)."""
    if image.dtype == np.uint8:
        return image.astype(np.float32) / np.float32(255.0)
    return np.asarray(image, np.float32)


def photometric(
    image: np.ndarray,
    rng: np.random.Generator,
    *,
    gamma_range: tuple[float, float] = (0.9, 1.1),
    brightness_range: tuple[float, float] = (0.9, 1.1),
    color_range: tuple[float, float] = (0.9, 1.1),
) -> np.ndarray:
    """BTS-style colour augmentation of a float image in [0, 1] (same ranges as BTS's KITTI).

    Args:
      image: [H, W, 3] float32 in [0, 1].
      rng: the example's generator.
      gamma_range, brightness_range, color_range: uniform ranges of the global gamma, the
        global brightness factor and one factor per channel.

    Returns:
      [H, W, 3] float32 clipped to [0, 1].
    """
    gamma = np.float32(rng.uniform(*gamma_range))
    brightness = np.float32(rng.uniform(*brightness_range))
    colors = rng.uniform(*color_range, size=3).astype(np.float32)
    out = np.power(image, gamma) * brightness * colors
    return np.clip(out, 0.0, 1.0).astype(np.float32)
