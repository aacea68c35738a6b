"""The ground plane of one frame from its road labels (and optionally its image): the
vanishing point of the road's direction.

A straight road's left and right edges are parallel lines on the ground; in the image they
meet at the vanishing point v of the road's direction d = K⁻¹v, and d lies in the ground
plane (n·d = 0). One direction fixes one of the plane's two angles: of the normals with
n·d = 0, the estimate is the one closest to the nominal normal n₀ (n₀ projected onto the
plane orthogonal to d). For a road straight ahead that corrects the pitch; the roll stays
nominal (a single road direction does not constrain it), and so does the height (a plane
through the camera's own ray directions has no scale).

Two ways to find the vanishing point:

* **labels only** (``image=None``): the largest connected road region; per image row, its
  leftmost and rightmost pixel (rows where the region touches the image border are not
  edges); a RANSAC line u = a·v + b through each side's edge pixels, refined by least
  squares on its inliers; their intersection. It falls back to the nominal plane when a
  side has too few edge rows or inliers, or the lines do not converge above the edge rows.
* **image and labels** (``image`` given, :func:`vanishing_point_of_segments`): line segments
  (OpenCV's LSD) of the image (lane markings, kerbs, the road's own edges), kept where they
  lie on the near road (within 2 px of the road mask, nominal depth <=
  ``segment_max_depth``) and are not nearly horizontal; the point most of their length
  converges to (RANSAC over pairs, a segment agreeing when the direction from its midpoint
  to the point is within ``segment_tolerance_deg`` of its own), refined by weighted least
  squares. It falls back when fewer than ``min_segments`` agree, or they all lie on one
  side of the point (one side alone fixes no intersection). Lane markings and kerbs in the
  image are not bent by the segmenter's boundary errors (segments of the road mask's own
  outline, tried as well, made the synthetic ``val`` pitch error worse: median 0.30°
  against 0.27°). On real KITTI frames it is worse than the nominal plane
  (docs/results.md, "Plane estimation (issue 17)"), so the command-line tools use the
  labels-only path.

Both fall back when the correction is larger than ``max_correction_deg``.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import cv2
import numba
import numpy as np

from ed_jax.embodied.label_sets import LabelGroups, label_mask, membership_table
from ed_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class PlaneEstimate:
    """A ground plane estimated from one image.

    Attributes:
        normal: [3] unit normal in the camera frame (towards the ground).
        offset: camera height above the plane, metres (the nominal one).
        fallback: True when this is the nominal plane (the estimate was not confident).
        reason: why it fell back ("" when it did not).
        vanishing_point: (u, v) pixels of the road edges' intersection, or None.
    """

    normal: np.ndarray
    offset: float
    fallback: bool
    reason: str = ""
    vanishing_point: tuple[float, float] | None = None

    def description(self) -> dict:
        """JSON-ready {"pitch_deg", "roll_deg", "height_m", "fallback"} (+ reason, VP)."""
        n = self.normal / np.linalg.norm(self.normal)
        out = {
            "pitch_deg": round(math.degrees(math.asin(max(-1.0, min(1.0, float(n[2]))))), 3),
            "roll_deg": round(math.degrees(math.atan2(-float(n[0]), float(n[1]))), 3),
            "height_m": round(float(self.offset), 4),
            "fallback": bool(self.fallback),
        }
        if self.reason:
            out["reason"] = self.reason
        if self.vanishing_point is not None:
            out["vanishing_point"] = [round(float(x), 1) for x in self.vanishing_point]
        return out


@numba.njit(cache=True, nogil=True)
def _find_root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def _largest_region_rows(labels, table, runs_scratch):
    """Per row: first and last column and pixel count of the largest 8-connected region of
    pixels with ``table[label]`` (first = -1 where the row has none of it).
    ``runs_scratch``: int32 [4, >= H * (W // 2 + 1)], room for every run (its contents are
    overwritten).

    One pass over the runs of each row with a union-find over runs (8-connected: runs of
    adjacent rows join when their column ranges overlap or touch diagonally); of regions of
    equal area, the one whose first pixel comes first in raster order (as OpenCV numbers
    its components). A fraction of a millisecond at 375x1242, several times less than
    ``cv2.connectedComponentsWithStats`` and a label image.
    """
    height, width = labels.shape
    row_of, start, parent = runs_scratch[0], runs_scratch[1], runs_scratch[2]
    stop = runs_scratch[3]  # inclusive
    runs = 0
    previous_first = 0
    for r in range(height):
        row_first = runs
        c = 0
        while c < width:
            if not table[labels[r, c]]:
                c += 1
                continue
            begin = c
            while c < width and table[labels[r, c]]:
                c += 1
            row_of[runs], start[runs], stop[runs], parent[runs] = r, begin, c - 1, runs
            runs += 1
        # Join with the previous row's runs that overlap or touch diagonally (both sorted).
        j = previous_first
        for i in range(row_first, runs):
            while j < row_first and stop[j] < start[i] - 1:
                j += 1
            k = j
            while k < row_first and start[k] <= stop[i] + 1:
                a, b = _find_root(parent, i), _find_root(parent, k)
                if a != b:
                    parent[max(a, b)] = min(a, b)  # the root is the region's first run
                k += 1
        previous_first = row_first
    first = np.full(height, -1, np.int32)
    last = np.full(height, -1, np.int32)
    count = np.zeros(height, np.int32)
    if runs == 0:
        return first, last, count
    area = np.zeros(runs, np.int64)
    for i in range(runs):
        area[_find_root(parent, i)] += stop[i] - start[i] + 1
    best = 0
    for i in range(runs):  # roots in raster order: the first of equal areas wins
        if parent[i] == i and area[i] > area[best]:
            best = i
    for i in range(runs):
        if _find_root(parent, i) == best:
            r = row_of[i]
            if first[r] < 0:
                first[r] = start[i]
            last[r] = stop[i]
            count[r] += stop[i] - start[i] + 1
    return first, last, count


# The run arrays are reused per thread and image size: allocated fresh, the worst case's
# 3.7 MB (375x1242) cost more in page faults than the region pass itself (0.5 -> 0.3 ms).
_SCRATCH = threading.local()


def _runs_scratch(height: int, width: int) -> np.ndarray:
    """int32 [4, H * (W // 2 + 1)]: room for the most runs a [H, W] map can have."""
    capacity = height * (width // 2 + 1)
    scratch = getattr(_SCRATCH, "runs", None)
    if scratch is None or scratch.shape[1] < capacity:
        scratch = _SCRATCH.runs = np.empty((4, capacity), np.int32)
    return scratch


def road_edge_pixels(road: np.ndarray, *, min_width: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Left and right edge pixels of the largest connected road region, one per row.

    Args:
        road: [H, W] bool road mask.
        min_width: rows where the region is narrower than this (pixels) are skipped.

    Returns:
        left, right: [N, 2] float (v, u) pixel rows and columns; a side is left out of a
        row where the region reaches the image border (that is the frame, not the road).
    """
    road = np.asarray(road, bool)
    if road.ndim != 2:
        raise InputError(f"road must be a [H, W] mask, got shape {road.shape}")
    return region_edge_pixels(road.view(np.uint8), np.array([False, True]), min_width=min_width)


def region_edge_pixels(
    labels: np.ndarray, table: np.ndarray, *, min_width: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`road_edge_pixels` of the pixels whose uint8 label ``l`` has ``table[l]`` (no
    mask is made: the label map is read through the table)."""
    width = labels.shape[1]
    first, last, count = _largest_region_rows(
        np.ascontiguousarray(labels), table, _runs_scratch(*labels.shape)
    )
    rows = np.nonzero(count >= min_width)[0]
    first, last = first[rows], last[rows]
    left = np.stack([rows, first], -1)[first > 0].astype(np.float64)
    right = np.stack([rows, last], -1)[last < width - 1].astype(np.float64)
    return left, right


@numba.njit(cache=True, nogil=True)
def _inlier_counts(v, u, a, b, threshold):
    """Per candidate line u = a[i]·v + b[i]: how many pixels (v, u) lie within ``threshold``
    along u (a loop instead of NumPy's [N, I] temporaries: a quarter of the estimator's
    time went into them)."""
    counts = np.zeros(len(a), np.int64)
    for i in range(len(a)):
        for k in range(len(v)):
            if abs(u[k] - (a[i] * v[k] + b[i])) < threshold:
                counts[i] += 1
    return counts


def fit_edge_line(
    edge: np.ndarray, *, threshold: float = 2.0, iterations: int = 200, seed: int = 0
) -> tuple[float, float, float] | None:
    """Robust line u = a·v + b through edge pixels [N, 2] (v, u): (a, b, inlier fraction).

    RANSAC over pairs of pixels (inlier: within ``threshold`` pixels along u), then least
    squares on the inliers. None with fewer than 2 distinct rows.
    """
    if len(edge) < 2 or np.ptp(edge[:, 0]) == 0:
        return None
    rng = np.random.default_rng(seed)
    v, u = edge[:, 0], edge[:, 1]
    pairs = rng.integers(0, len(edge), (iterations, 2))
    dv = v[pairs[:, 1]] - v[pairs[:, 0]]
    usable = dv != 0
    pairs, dv = pairs[usable], dv[usable]
    if len(pairs) == 0:
        return None
    a = (u[pairs[:, 1]] - u[pairs[:, 0]]) / dv  # [I]
    b = u[pairs[:, 0]] - a * v[pairs[:, 0]]
    counts = _inlier_counts(v, u, a, b, threshold)
    best = int(np.argmax(counts))
    inliers = np.abs(u - (a[best] * v + b[best])) < threshold
    if np.ptp(v[inliers]) == 0:
        return None
    slope, intercept = np.polyfit(v[inliers], u[inliers], 1)
    return float(slope), float(intercept), float(inliers.mean())


#: LSD at its default scale (0.8): at scale 1 the road's texture breaks lines apart.
_LINE_SEGMENT_DETECTOR = None


def line_segments(gray: np.ndarray) -> np.ndarray:
    """[N, 4] float64 (u1, v1, u2, v2) line segments of a uint8 [H, W] image (OpenCV LSD)."""
    global _LINE_SEGMENT_DETECTOR
    if _LINE_SEGMENT_DETECTOR is None:
        _LINE_SEGMENT_DETECTOR = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    found = _LINE_SEGMENT_DETECTOR.detect(np.ascontiguousarray(gray, np.uint8))[0]
    return np.zeros((0, 4)) if found is None else found.reshape(-1, 4).astype(np.float64)


def near_road_segments(
    image: np.ndarray,
    road: np.ndarray,
    K: np.ndarray,
    nominal_normal: np.ndarray,
    nominal_offset: float,
    *,
    max_depth: float,
    min_length_fraction: float,
    min_angle_deg: float = 12.0,
) -> tuple[np.ndarray, int]:
    """Segments of the image that lie on the near road.

    Args:
        image: uint8 [H, W, 3] RGB.
        road: [H, W] bool road mask.
        K, nominal_normal, nominal_offset: the image's intrinsics and the nominal plane.
        max_depth: metres; rows whose nominal depth at the principal column is farther are
            left out (the tangent plane under the camera is what is estimated; the far road
            bends away from it over crests and sags).
        min_length_fraction: shortest segment, as a fraction of the image width.
        min_angle_deg: segments closer to horizontal carry no direction of the road.

    Returns:
        (segments [N, 4] (u1, v1, u2, v2), first near row).
    """
    height, width = road.shape
    rows = np.arange(height, dtype=np.float64)
    rays = np.linalg.solve(K, np.stack([np.full(height, K[0, 2]), rows, np.ones(height)]))
    inverse_depth = (nominal_normal @ rays) / nominal_offset  # [H] 1/metres
    near = inverse_depth * max_depth >= 1.0
    top = int(np.argmax(near)) if near.any() else height
    # The road's own edges lie on its border: a few pixels of margin keep them.
    on_road = cv2.dilate(road.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    on_road[:top] = False
    gray = cv2.cvtColor(np.ascontiguousarray(image, np.uint8), cv2.COLOR_RGB2GRAY)
    segments = line_segments(gray)  # [N, 4]
    delta = segments[:, 2:] - segments[:, :2]
    length = np.hypot(delta[:, 0], delta[:, 1])
    angle = np.degrees(np.arctan2(np.abs(delta[:, 1]), np.abs(delta[:, 0])))
    middle = np.clip(np.round((segments[:, :2] + segments[:, 2:]) / 2).astype(int), 0, None)
    middle = np.minimum(middle, [width - 1, height - 1])
    keep = (
        (length >= min_length_fraction * width)
        & (angle > min_angle_deg)
        & on_road[middle[:, 1], middle[:, 0]]
    )
    return segments[keep], top


def vanishing_point_of_segments(
    segments: np.ndarray,
    top: int,
    *,
    tolerance_deg: float,
    iterations: int = 300,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The point above row ``top`` that most of the segments' length converges to.

    Args:
        segments: [N, 4] (u1, v1, u2, v2) pixels.
        top: the point must lie above this row (the road recedes upwards).
        tolerance_deg: a segment agrees with a point when the direction from its midpoint
            to the point is within this angle of its own direction.
        iterations: RANSAC pairs.
        seed: RANSAC seed (results are deterministic).

    Returns:
        ((u, v) pixels, [N] bool agreeing segments), or None with fewer than 2 segments or
        no pair meeting above ``top``.
    """
    if len(segments) < 2:
        return None
    ends = [np.c_[segments[:, k : k + 2], np.ones(len(segments))] for k in (0, 2)]
    lines = np.cross(*ends)  # [N, 3] homogeneous lines through both ends
    lines /= np.hypot(lines[:, 0], lines[:, 1])[:, None]
    length = np.hypot(*(segments[:, 2:] - segments[:, :2]).T)
    middle = (segments[:, :2] + segments[:, 2:]) / 2
    direction = (segments[:, 2:] - segments[:, :2]) / length[:, None]
    cos_tolerance = math.cos(math.radians(tolerance_deg))

    def agreeing(point):
        towards = point[None] - middle
        towards /= np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-12)
        return np.abs((towards * direction).sum(1)) > cos_tolerance

    rng = np.random.default_rng(seed)
    pairs = rng.integers(0, len(segments), (iterations, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    points = np.cross(lines[pairs[:, 0]], lines[pairs[:, 1]])
    points = points[np.abs(points[:, 2]) > 1e-12]
    points = points[:, :2] / points[:, 2:]
    points = points[points[:, 1] < top]
    if len(points) == 0:
        return None
    support = [length[agreeing(p)].sum() for p in points]
    point = points[int(np.argmax(support))]
    agree = agreeing(point)
    for _ in range(3):  # least squares on the agreeing lines, weighted by length
        weight = np.sqrt(length[agree])[:, None]
        if agree.sum() < 2:
            break
        solution = np.linalg.lstsq(lines[agree, :2] * weight, -lines[agree, 2:] * weight)
        point = solution[0][:, 0]
        agree = agreeing(point)
    return point, agree


def estimate_plane(
    labels: np.ndarray,
    K,
    nominal_normal,
    nominal_offset: float,
    *,
    image: np.ndarray | None = None,
    groups: LabelGroups | None = None,
    lower_fraction: float = 0.5,
    min_rows: int = 20,
    min_inlier_fraction: float = 0.6,
    segment_max_depth: float = 20.0,
    segment_min_length: float = 0.03,
    segment_tolerance_deg: float = 2.0,
    min_segments: int = 3,
    max_correction_deg: float = 3.0,
) -> PlaneEstimate:
    """Ground plane of one image from its road labels (module docstring), or the nominal one.

    Args:
        labels: uint8 [H, W] Cityscapes label ids.
        K: [3, 3] intrinsics of the image, pixels.
        nominal_normal: [3] the nominal plane's normal in the camera frame.
        nominal_offset: the nominal camera height, metres (kept: the image has no scale).
        image: uint8 [H, W, 3] RGB of the labels, or None: with it, the vanishing point of
            the near road's line segments; without, of the road region's edges.
        groups: label groups (``groups.road`` is the road; default the paper's).
        lower_fraction: only edge rows in the lower part of the image between the bottom
            and ``lower_fraction`` of the way from the road region's top to the bottom
            (far rows are few pixels wide and follow curves and cars).
        min_rows: fewest edge rows per side.
        min_inlier_fraction: fewest line inliers among a side's edge rows.
        segment_max_depth, segment_min_length, segment_tolerance_deg, min_segments: with
            ``image``: the near road's nominal depth limit (metres), the shortest segment (a
            fraction of the width), the agreement angle and the fewest agreeing segments
            (:func:`near_road_segments`, :func:`vanishing_point_of_segments`; chosen on the
            synthetic ``val`` split, docs/results.md).
        max_correction_deg: larger angles between the estimate and the nominal normal are
            not believed (the nominal plane is kept).

    Returns:
        :class:`PlaneEstimate`.
    """
    labels = np.asarray(labels)
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InputError(f"K must be a finite [3, 3] matrix, got shape {K.shape}")
    n0 = np.asarray(nominal_normal, np.float64)
    if n0.shape != (3,) or not np.linalg.norm(n0) > 0:
        raise InputError(f"nominal_normal must be a non-zero [3] vector, got {nominal_normal!r}")
    n0 = n0 / np.linalg.norm(n0)
    if not nominal_offset > 0:
        raise InputError(f"nominal_offset must be > 0, got {nominal_offset}")

    def nominal(reason: str, vp=None) -> PlaneEstimate:
        return PlaneEstimate(n0, float(nominal_offset), True, reason, vp)

    road_ids = (groups or LabelGroups()).road
    if image is not None:
        road = label_mask(labels, road_ids)
        image = np.asarray(image)
        if image.shape != (*road.shape, 3) or image.dtype != np.uint8:
            raise InputError(
                f"image must be uint8 [H, W, 3] of the labels' size {road.shape}, got "
                f"{image.dtype} {image.shape}"
            )
        segments, top = near_road_segments(
            image, road, K, n0, float(nominal_offset), max_depth=segment_max_depth,
            min_length_fraction=segment_min_length,
        )  # fmt: skip
        found = vanishing_point_of_segments(segments, top, tolerance_deg=segment_tolerance_deg)
        if found is None:
            return nominal("no line segments converge above the near road")
        point, agree = found
        vp = (float(point[0]), float(point[1]))
        middle_u = (segments[agree, 0] + segments[agree, 2]) / 2
        if agree.sum() < min_segments:
            return nominal(f"fewer than {min_segments} line segments converge", vp)
        if not (np.any(middle_u < point[0]) and np.any(middle_u > point[0])):
            return nominal("the converging segments lie on one side only", vp)
        return _corrected(n0, float(nominal_offset), vp, K, max_correction_deg, nominal)
    if labels.ndim != 2:
        raise InputError(f"labels must be a [H, W] label map, got shape {labels.shape}")
    if labels.dtype == np.uint8:  # read through a table: no mask is made
        left, right = region_edge_pixels(labels, membership_table(road_ids))
    else:
        left, right = road_edge_pixels(label_mask(labels, road_ids))
    height = labels.shape[0]
    if len(left) == 0 or len(right) == 0:
        return nominal("no road edges")
    top = min(left[:, 0].min(), right[:, 0].min())
    cut = top + lower_fraction * (height - 1 - top)
    left, right = left[left[:, 0] >= cut], right[right[:, 0] >= cut]
    if len(left) < min_rows or len(right) < min_rows:
        return nominal(f"fewer than {min_rows} edge rows on a side")
    lines = [fit_edge_line(edge) for edge in (left, right)]
    if any(line is None or line[2] < min_inlier_fraction for line in lines):
        return nominal("road edges are not straight lines")
    (a_l, b_l, _), (a_r, b_r, _) = lines
    if a_l == a_r:
        return nominal("road edges are parallel in the image")
    v0 = (b_r - b_l) / (a_l - a_r)
    u0 = a_l * v0 + b_l
    vp = (u0, v0)
    if not v0 < cut:
        return nominal("road edges do not converge above the road", vp)
    return _corrected(n0, float(nominal_offset), vp, K, max_correction_deg, nominal)


def _corrected(n0, offset, vp, K, max_correction_deg, nominal) -> PlaneEstimate:
    """The normal closest to ``n0`` that holds the vanishing point's direction, or the
    nominal plane when that turns it by more than ``max_correction_deg``."""
    direction = np.linalg.solve(K, np.array([vp[0], vp[1], 1.0]))
    direction /= np.linalg.norm(direction)
    normal = n0 - (n0 @ direction) * direction
    normal /= np.linalg.norm(normal)
    if math.degrees(math.acos(min(1.0, float(normal @ n0)))) > max_correction_deg:
        return nominal(f"correction larger than {max_correction_deg}°", vp)
    return PlaneEstimate(normal, offset, False, "", vp)
