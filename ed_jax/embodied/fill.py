"""Filling the holes of a depth map: the paper's Telea inpainting and a fast pyramid fill.

Both take a depth map and a boolean mask of the pixels to fill and leave every other pixel
unchanged.

* ``telea``: ``cv2.inpaint(..., cv2.INPAINT_TELEA)`` (Telea 2004), what the paper uses for the
  scene stage. Its cost grows with the hole area: ~100-300 ms for a KITTI frame on 2 cores.
* ``fast``: push-pull pyramid interpolation (Gortler et al. 1996, "The Lumigraph", §3.4):
  average the known values into a pyramid of 2x2-block means weighted by how much of each block
  is known, then fill each level's holes from the bilinearly upsampled coarser level. Every hole
  gets a smooth blend of the nearby known depths, like Telea, in a fixed handful of
  whole-image resizes (~1 ms) whatever the hole size, because each level is a SIMD
  ``cv2.resize`` instead of a per-pixel marching front.
"""

from __future__ import annotations

import threading

import cv2
import numba
import numpy as np

from ed_jax.embodied.label_sets import SKY_BIT
from ed_jax.errors import InputError

FILL_METHODS = ("fast", "telea")
_TELEA_SCALE = 1000.0  # inpaint millimetres, see fill_telea


def _check(depth: np.ndarray, holes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth, dtype=np.float32)
    holes = np.asarray(holes, dtype=bool)
    if depth.ndim != 2:
        raise InputError(f"depth must have shape [H, W], got {depth.shape}")
    if holes.shape != depth.shape:
        raise InputError(f"holes must have the shape of depth {depth.shape}, got {holes.shape}")
    if not np.isfinite(depth).all():
        if not np.isfinite(depth[~holes]).all():
            raise InputError("depth must be finite outside the holes")
        depth = np.where(holes, np.float32(0), depth)
    return depth, holes


def fill_telea(depth: np.ndarray, holes: np.ndarray, *, radius: float = 5.0) -> np.ndarray:
    """Telea inpainting of ``depth`` inside ``holes``.

    Args:
        depth: [H, W] float metres.
        holes: [H, W] bool, True where to fill.
        radius: neighbourhood radius in pixels considered for each inpainted pixel.

    Returns:
        [H, W] float32; equal to ``depth`` outside the holes. If nothing is known, the holes
        are 0.
    """
    depth, holes = _check(depth, holes)
    if radius <= 0:
        raise InputError(f"radius must be > 0, got {radius}")
    if not holes.any() or holes.all():
        return np.where(holes, np.float32(0), depth)
    # OpenCV's Telea (written for 8-bit intensities) leaves a checkerboard of about ±1.5
    # *absolute* units on float input, i.e. ±1.5 m on metres (±12 % at 12.5 m); in
    # millimetres it is ±1.5 mm.
    source = np.where(holes, np.float32(0), depth) * np.float32(_TELEA_SCALE)
    filled = cv2.inpaint(source, holes.astype(np.uint8), float(radius), cv2.INPAINT_TELEA)
    return np.where(holes, filled / np.float32(_TELEA_SCALE), depth).astype(np.float32)


@numba.njit(cache=True, nogil=True, inline="always")
def _normalise(total_wv, total_w):
    """Sums -> (weighted mean value, known fraction) in place; 4 children per block (at an
    odd edge the missing children count as unknown, which keeps the loops branch-free)."""
    for i in range(total_w.shape[0]):
        for j in range(total_w.shape[1]):
            w = total_w[i, j]
            total_wv[i, j] = total_wv[i, j] / w if w > 0 else np.float32(0)
            total_w[i, j] = w * np.float32(0.25)


@numba.njit(cache=True, nogil=True)
def _push(value, weight, coarse_value, coarse_weight):
    """One pyramid level up over 2x2 blocks, into ``coarse_value`` / ``coarse_weight``."""
    coarse_value[:] = 0
    coarse_weight[:] = 0
    rows, cols = value.shape
    for r in range(rows):
        i = r // 2
        for c in range(cols):
            w = weight[r, c]
            coarse_weight[i, c // 2] += w
            coarse_value[i, c // 2] += w * value[r, c]
    _normalise(coarse_value, coarse_weight)


@numba.njit(cache=True, nogil=True, inline="always")
def _is_hole(depth, holes, r, c):
    """Whether level-0 pixel (r, c) is to be filled: ``holes[r, c]``, or, with ``holes`` None,
    ``depth[r, c]`` not > 0 (no mask is built: the embodied pipeline's 0 = no depth)."""
    if holes is None:
        return not depth[r, c] > 0
    return holes[r, c]


@numba.njit(cache=True, nogil=True)
def _push_level0(depth, holes, coarse_value, coarse_weight):
    """``_push`` of level 0, whose weight is 1 off the holes and 0 in them (no weight array
    is built: one read of each input)."""
    coarse_value[:] = 0
    coarse_weight[:] = 0
    rows, cols = depth.shape
    for r in range(rows):
        i = r // 2
        for c in range(cols):
            if not _is_hole(depth, holes, r, c):
                coarse_weight[i, c // 2] += np.float32(1)
                coarse_value[i, c // 2] += depth[r, c]
    _normalise(coarse_value, coarse_weight)


@numba.njit(cache=True, nogil=True)
def _bilinear_taps(fine, coarse):
    """Lower/upper coarse index and weight of the upper one for each fine index.

    Coarse cell i covers fine pixels 2i and 2i+1, so its centre is at fine coordinate 2i + 0.5.
    """
    low = np.empty(fine, np.int64)
    high = np.empty(fine, np.int64)
    frac = np.empty(fine, np.float32)
    for x in range(fine):
        t = min(max((x - 0.5) * 0.5, 0.0), coarse - 1.0)
        low[x] = int(t)
        high[x] = min(low[x] + 1, coarse - 1)
        frac[x] = t - low[x]
    return low, high, frac


@numba.njit(cache=True, nogil=True)
def _upsampling_taps(fine_shape, coarse_shape):
    """Row and column taps (``_bilinear_taps``) of upsampling a coarse level to ``fine_shape``."""
    return (
        _bilinear_taps(fine_shape[0], coarse_shape[0]),
        _bilinear_taps(fine_shape[1], coarse_shape[1]),
    )


@numba.njit(cache=True, nogil=True, inline="always")
def _upsampled(coarse, taps, r, c):
    """The bilinear sample of ``coarse`` at fine pixel (r, c); ``taps``: ``_upsampling_taps``."""
    (i0, i1, fy), (j0, j1, fx) = taps
    top, bottom, left, right, wx = i0[r], i1[r], j0[c], j1[c], fx[c]
    upper = coarse[top, left] + (coarse[top, right] - coarse[top, left]) * wx
    lower = coarse[bottom, left] + (coarse[bottom, right] - coarse[bottom, left]) * wx
    return upper + (lower - upper) * fy[r]


@numba.njit(cache=True, nogil=True)
def _pull(coarse, value, weight, estimate):
    """One level down into ``estimate``: keep ``value`` in proportion to the level's known
    fraction (a quarter known counts as fully known), take the rest from the bilinearly
    upsampled coarser estimate."""
    taps = _upsampling_taps(value.shape, coarse.shape)
    for r in range(value.shape[0]):
        for c in range(value.shape[1]):
            trust = min(weight[r, c] * 4, np.float32(1))
            if trust >= 1:
                estimate[r, c] = value[r, c]
                continue
            up = _upsampled(coarse, taps, r, c)
            estimate[r, c] = up + trust * (value[r, c] - up)


@numba.njit(cache=True, nogil=True)
def _pull_level0(coarse, depth, holes, out):
    """Level 0: ``out`` = ``depth`` off the holes, the upsampled estimate in them."""
    taps = _upsampling_taps(depth.shape, coarse.shape)
    for r in range(depth.shape[0]):
        for c in range(depth.shape[1]):
            out[r, c] = _upsampled(coarse, taps, r, c) if holes[r, c] else depth[r, c]


# The scene stage (stages.py) is the fill plus the sky and the depth cap. Its per-pixel rule
# sits here, beside the fill's last level that it is fused with, because numba's on-disk
# cache only notices edits to the file that holds a compiled function: a kernel in stages.py
# inlining this file's `_upsampled` would keep running the old one after an edit here.


@numba.njit(cache=True, nogil=True, inline="always")
def scene_depth(filled, code, max_depth, sky_depth):
    """Scene stage of one pixel: sky at ``sky_depth``; filled depths capped at ``max_depth``
    (Telea can overshoot a little); a pixel left at 0 (nothing known to fill from, e.g. no
    ground in view) gets ``sky_depth``, so the scene never has a hole."""
    depth = min(filled, max_depth)
    if code & SKY_BIT or not depth > 0:
        depth = sky_depth
    return depth


@numba.njit(cache=True, nogil=True)
def compose_scene(filled, codes, max_depth, sky_depth, scene):
    """Scene stage of a filled map (see ``scene_depth``): ``filled`` float32 [H, W] metres,
    ``codes`` uint8 [H, W] label-group bits (``label_sets``), into ``scene`` float32 [H, W]
    (which may be ``filled`` itself)."""
    rows, cols = filled.shape
    for r in range(rows):
        for c in range(cols):
            scene[r, c] = scene_depth(filled[r, c], codes[r, c], max_depth, sky_depth)


@numba.njit(cache=True, nogil=True)
def fill_and_compose_scene(coarse, extended, codes, max_depth, sky_depth, scene):
    """The fast fill's last level and ``compose_scene`` in one pass: each pixel of
    ``extended`` without depth takes the bilinear sample of ``coarse`` (the level-1 estimate
    of ``pyramid_estimate``), exactly as ``fill_pyramid`` does, and goes straight into
    the scene. Each pass over a KITTI frame moves ~4 MB, which on these machines costs about
    as much as the arithmetic; sky pixels skip the sample, which the scene overwrites.

    ``coarse``: float32 [ceil(H/2), ceil(W/2)]; ``extended``: float32 [H, W] metres, 0 = no
    depth; ``codes``: uint8 [H, W]; ``scene``: float32 [H, W], written."""
    taps = _upsampling_taps(extended.shape, coarse.shape)
    for r in range(extended.shape[0]):
        for c in range(extended.shape[1]):
            code = codes[r, c]
            if code & SKY_BIT:
                scene[r, c] = sky_depth
                continue
            depth = extended[r, c]
            if not depth > 0:
                depth = _upsampled(coarse, taps, r, c)
            scene[r, c] = scene_depth(depth, code, max_depth, sky_depth)


# Pyramid buffers are reused per thread and image size: freshly allocated arrays cost a page
# fault per 4 KiB on first write, which on a VM is more than the pyramid arithmetic itself.
_WORKSPACE = threading.local()


def _pyramid_workspace(rows: int, cols: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(value, weight, estimate) float32 buffers of every level above level 0."""
    cache = getattr(_WORKSPACE, "levels", None)
    if cache is None:
        cache = _WORKSPACE.levels = {}
    key = (rows, cols)
    if key not in cache:
        levels = []
        while rows > 1 or cols > 1:
            rows, cols = (rows + 1) // 2, (cols + 1) // 2
            levels.append(tuple(np.zeros((rows, cols), np.float32) for _ in range(3)))
        if len(cache) >= 4:  # a few image sizes per process at most; keeps memory bounded
            cache.clear()
        cache[key] = levels
    return cache[key]


def fill_pyramid(
    depth: np.ndarray, holes: np.ndarray, *, out: np.ndarray | None = None
) -> np.ndarray:
    """Push-pull pyramid fill of ``depth`` inside ``holes``.

    Args:
        depth: [H, W] float metres.
        holes: [H, W] bool, True where to fill.
        out: optional float32 [H, W] C-contiguous array to write the result into.

    Returns:
        [H, W] float32 (``out`` if given); equal to ``depth`` outside the holes. If nothing is
        known, the holes are 0.
    """
    depth, holes = _check(depth, holes)
    if out is None:
        out = np.empty(depth.shape, np.float32)
    elif out.shape != depth.shape or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise InputError(
            f"out must be C-contiguous float32 {depth.shape}, got {out.dtype} {out.shape}"
        )
    if not holes.any() or holes.all():
        np.copyto(out, np.where(holes, np.float32(0), depth))
        return out
    depth = np.ascontiguousarray(depth)
    holes = np.ascontiguousarray(holes)
    coarse = pyramid_estimate(depth, holes)
    _pull_level0(coarse, depth, holes, out)
    return out


def pyramid_estimate(depth: np.ndarray, holes: np.ndarray | None) -> np.ndarray:
    """Push-pull down to level 1: the estimate that level 0's holes are sampled from.

    Args:
        depth: C-contiguous float32 [H, W] metres, H * W > 1, finite (unchecked: the
            callers' job).
        holes: C-contiguous bool [H, W], or None for the pixels where ``depth`` is not > 0.

    Returns:
        float32 [ceil(H/2), ceil(W/2)] level-1 estimate, all 0 when no pixel is known. It is
        a per-thread buffer, overwritten by the thread's next call.
    """
    workspace = _pyramid_workspace(*depth.shape)
    # Push: halve until every cell of the coarsest level holds some known depth.
    _push_level0(depth, holes, workspace[0][0], workspace[0][1])
    top = 0
    while workspace[top][1].min() == 0 and top + 1 < len(workspace):
        _push(workspace[top][0], workspace[top][1], workspace[top + 1][0], workspace[top + 1][1])
        top += 1
    # Pull: from the coarsest estimate back down to level 1.
    estimate = workspace[top][0]
    for level in range(top - 1, -1, -1):
        value, weight, level_estimate = workspace[level]
        _pull(estimate, value, weight, level_estimate)
        estimate = level_estimate
    return estimate


def fill_holes(
    depth: np.ndarray, holes: np.ndarray, *, method: str = "fast", radius: float = 5.0
) -> np.ndarray:
    """Fills ``holes`` of a [H, W] or [B, H, W] depth map with ``method`` ("fast" or "telea")."""
    if method not in FILL_METHODS:
        raise InputError(f"fill method must be one of {FILL_METHODS}, got {method!r}")
    depth = np.asarray(depth, dtype=np.float32)
    holes = np.asarray(holes, dtype=bool)
    if depth.ndim == 3:
        if holes.shape != depth.shape:
            raise InputError(f"holes must have the shape of depth {depth.shape}, got {holes.shape}")
        return np.stack(
            [
                fill_holes(d, m, method=method, radius=radius)
                for d, m in zip(depth, holes, strict=True)
            ]
        )
    if method == "telea":
        return fill_telea(depth, holes, radius=radius)
    return fill_pyramid(depth, holes)
