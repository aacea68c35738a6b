"""Extended ground: upright objects take the depth of the ground they stand on (paper §3.2).

An upright object (a car, a pole, a wall) touches the road at its lowest pixels; under the
planar-ground assumption its visible surface is, column by column, about as far as that
contact point. So the contact depth is propagated upward along each column through the
object. One bottom-up sweep over the rows applies, to each row, in this order:

0. **Contact below the image** (bottom row only): an upright pixel in the bottom row (a
   pole, a pedestrian or a car cut by the image border) stands on ground hidden below the
   image, nearer than the ground the bottom row would see; it takes that row's plane depth,
   the upper bound of its depth. Without this rule such objects inherit nothing and are
   inpainted from whatever surrounds them, often the far background (on the synthetic roads'
   `test` split: poles abs_rel 0.55 → 0.31, persons 0.12 → 0.05, the scene 0.128 → 0.122).

1. **Contact / same object below**: an upright pixel directly above a ground pixel with
   valid depth takes that depth (its contact point); one directly above a pixel of its own
   segment takes that pixel's depth (the contact propagates up the column).
2. **Along the object**: upright pixels still without depth (e.g. a wall above a parked car,
   whose own contact is hidden in that column) take the linear interpolation of the nearest
   pixels of the same segment to the left and right in the row that have depth (the nearer
   one only at the ends of the run).
3. **Through the supporting object**: a run that got nothing from 1-2 (a traffic sign on a
   pole, a tree crown over a wall: objects that touch no ground) takes the depth of the
   upright pixel directly below it, whatever its segment (paper: "for objects not in contact
   with the ground, we extend the depth from intermediary objects to the ground"); then
   rule 2 spreads it along the run.

Segments are instance ids where an instance map is given, else the semantic class: a
run of one class counts as one object.

The sweep is compiled with numba: each row is finished before the row above reads it, which
is inherently sequential in the row direction; vectorised NumPy needs a dozen whole-image
cumulative scans for the same rules (~10x slower).
"""

from __future__ import annotations

import numba
import numpy as np

from ed_jax.embodied.label_sets import GROUND_BIT, VERTICAL_BIT
from ed_jax.errors import InputError


@numba.njit(cache=True, nogil=True, inline="always")
def _interpolate_run(r, start, stop, out):
    """Fills the zeros of ``out[r, start:stop]`` linearly between the nearest non-zero
    values to the left and right (the nearer one only, past the last / before the first)."""
    left = -1
    for k in range(start, stop):
        if out[r, k] > 0:
            if left < 0:
                for j in range(start, k):
                    out[r, j] = out[r, k]
            elif k - left > 1:
                a = out[r, left]
                step = (out[r, k] - a) / (k - left)
                for j in range(left + 1, k):
                    out[r, j] = a + step * (j - left)
            left = k
    if left >= 0:
        for j in range(left + 1, stop):
            out[r, j] = out[r, left]


@numba.njit(cache=True, nogil=True, inline="always")
def _interpolate_runs(r, lo, hi, vertical, segment, out):
    """Rule 2 on row ``r``: interpolation inside each same-segment run of upright pixels that
    has a pixel without depth in columns [lo, hi] (runs without one are left alone, so rows
    cost little when only a few pixels are missing)."""
    cols = out.shape[1]
    c = lo
    while c <= hi:
        if not vertical[r, c] or out[r, c] > 0:
            c += 1
            continue
        seg = segment[r, c]
        start = c
        while start > 0 and vertical[r, start - 1] and segment[r, start - 1] == seg:
            start -= 1
        stop = c + 1
        while stop < cols and vertical[r, stop] and segment[r, stop] == seg:
            stop += 1
        _interpolate_run(r, start, stop, out)  # the run is [start, stop)
        c = stop


@numba.njit(cache=True, nogil=True, inline="always")
def extend_row(r, vertical, segment, out):
    """Rules 1-3 on row ``r`` (< H - 1), reading the finished row ``r + 1`` below it."""
    cols = out.shape[1]
    lo, hi = cols, -1  # columns of the upright pixels still without depth
    for c in range(cols):
        if vertical[r, c]:
            below = out[r + 1, c]
            if vertical[r + 1, c] and segment[r + 1, c] != segment[r, c]:
                below = 0.0  # another object: only rule 3 may use it
            out[r, c] = below
            if below == 0:
                lo = min(lo, c)
                hi = c
    if hi < 0:
        return
    _interpolate_runs(r, lo, hi, vertical, segment, out)
    supported = False
    for c in range(lo, hi + 1):
        if vertical[r, c] and out[r, c] == 0 and vertical[r + 1, c] and out[r + 1, c] > 0:
            out[r, c] = out[r + 1, c]
            supported = True
    if supported:
        _interpolate_runs(r, lo, hi, vertical, segment, out)


@numba.njit(cache=True, nogil=True, inline="always")
def contact_below_image(surface, vertical, out):
    """Rule 0: upright pixels of the bottom row take the bottom row's plane depth."""
    r = out.shape[0] - 1
    for c in range(out.shape[1]):
        if vertical[r, c]:
            out[r, c] = surface[r, c]


@numba.njit(cache=True, nogil=True)
def extend_ground_kernel(vertical, segment, out):
    """Applies rules 1-3 in place, bottom row first.

    Args:
        vertical: bool [H, W] upright-object pixels.
        segment: integer [H, W] object ids.
        out: float32 [H, W]: on entry the ground depth (0 off the ground and on every upright
            pixel, except bottom-row upright pixels given their plane depth by rule 0), on exit
            also the depth of every upright pixel that inherits one.
    """
    for r in range(out.shape[0] - 2, -1, -1):
        extend_row(r, vertical, segment, out)


@numba.njit(cache=True, nogil=True, inline="always")
def split_row(r, labels, table, surface, codes, vertical, extended):
    """Row ``r``: group codes and the vertical mask; ``extended`` initialised to the ground
    stage (the surface depth on flat-ground labels, 0 elsewhere)."""
    for c in range(labels.shape[1]):
        code = table[labels[r, c]]
        codes[r, c] = code
        vertical[r, c] = (code & VERTICAL_BIT) != 0
        extended[r, c] = surface[r, c] * np.float32((code & GROUND_BIT) >> 1)


@numba.njit(cache=True, nogil=True)
def extend_frame(labels, table, surface, segment, codes, vertical, extended):
    """Ground and extended ground of one frame in a single bottom-up sweep: each row is split
    by labels (group codes from ``table``, see ``label_sets.group_codes``) and then extended
    while it and the row below are still in cache.

    Kept in this file with ``extend_row``: numba's on-disk cache only notices edits to the
    file that holds a compiled function."""
    rows = labels.shape[0]
    split_row(rows - 1, labels, table, surface, codes, vertical, extended)
    contact_below_image(surface, vertical, extended)
    for r in range(rows - 2, -1, -1):
        split_row(r, labels, table, surface, codes, vertical, extended)
        extend_row(r, vertical, segment, extended)


def segments_from(labels: np.ndarray, instances: np.ndarray | None) -> np.ndarray:
    """Segment ids: the labels themselves, or instance ids (offset past 255) where > 0."""
    labels = np.asarray(labels)
    if instances is None:
        return labels
    instances = np.asarray(instances)
    if instances.shape != labels.shape:
        raise InputError(
            f"instances must have the shape of labels {labels.shape}, got {instances.shape}"
        )
    # Instance ids live above 255 so that they never collide with a bare label id.
    return np.where(instances > 0, instances.astype(np.int64) + 256, labels).astype(np.int64)


def extend_ground(
    ground_depth: np.ndarray,
    vertical: np.ndarray,
    segments: np.ndarray,
    *,
    surface: np.ndarray | None = None,
) -> np.ndarray:
    """Ground depth extended to upright objects.

    Args:
        ground_depth: [H, W] or [B, H, W] float metres, > 0 on flat ground with plane depth,
            0 elsewhere.
        vertical: bool, shape of ``ground_depth``: upright-object pixels.
        segments: integers, shape of ``ground_depth``: object id per pixel (see
            :func:`segments_from`).
        surface: None, or float metres of the shape of ``ground_depth``: the plane depth of
            every pixel (0 = the ray misses the plane). Given, upright pixels of the bottom
            row take it (rule 0: their contact lies below the image); None skips rule 0.

    Returns:
        float32, shape of ``ground_depth``: the ground depth plus the depth each upright pixel
        inherits (0 where it inherits nothing).
    """
    ground_depth = np.asarray(ground_depth, dtype=np.float32)
    vertical = np.asarray(vertical, dtype=bool)
    segments = np.asarray(segments)
    if ground_depth.ndim not in (2, 3):
        raise InputError(f"ground_depth must be [H, W] or [B, H, W], got {ground_depth.shape}")
    checked = [("vertical", vertical), ("segments", segments)]
    if surface is not None:
        surface = np.asarray(surface, dtype=np.float32)
        checked.append(("surface", surface))
    for name, array in checked:
        if array.shape != ground_depth.shape:
            raise InputError(
                f"{name} must have the shape of ground_depth {ground_depth.shape}, "
                f"got {array.shape}"
            )
    if not np.issubdtype(segments.dtype, np.integer):
        raise InputError(f"segments must be integers, got dtype {segments.dtype}")
    if ground_depth.ndim == 3:
        surfaces = [None] * len(ground_depth) if surface is None else surface
        return np.stack(
            [
                extend_ground(g, v, s, surface=p)
                for g, v, s, p in zip(ground_depth, vertical, segments, surfaces, strict=True)
            ]
        )
    extended = np.where(vertical, np.float32(0), ground_depth)
    if surface is not None:
        contact_below_image(surface, vertical, extended)
    extend_ground_kernel(np.ascontiguousarray(vertical), np.ascontiguousarray(segments), extended)
    return extended
