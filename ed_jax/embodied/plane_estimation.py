"""The ground plane of one frame from its road labels alone: the road edges' vanishing point.

A straight road's left and right edges are parallel lines on the ground; in the image they
meet at the vanishing point v of the road's direction d = K⁻¹v, and d lies in the ground
plane (n·d = 0). One direction fixes one of the plane's two angles: of the normals with
n·d = 0, the estimate is the one closest to the nominal normal n₀ (n₀ projected onto the
plane orthogonal to d). For a road straight ahead that corrects the pitch; the roll stays
nominal (a single road direction does not constrain it), and so does the height (a plane
through the camera's own ray directions has no scale).

Steps: the largest connected road region; per image row, its leftmost and rightmost
pixel (rows where the region touches the image border are not edges); a RANSAC line
u = a·v + b through each side's edge pixels, refined by least squares on its inliers;
their intersection. The estimate falls back to the nominal plane when a side has too few
edge rows or inliers, the lines do not converge above the edge rows, or the correction is
larger than ``max_correction_deg``.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ed_jax.embodied.label_sets import LabelGroups, label_mask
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
    count, components, stats, _ = cv2.connectedComponentsWithStats(road.astype(np.uint8), 8)
    empty = np.zeros((0, 2))
    if count < 2:
        return empty, empty
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = components == largest
    width = region.shape[1]
    rows = np.nonzero(region.sum(1) >= min_width)[0]
    if rows.size == 0:
        return empty, empty
    first = np.argmax(region[rows], axis=1)  # leftmost road column per row
    last = width - 1 - np.argmax(region[rows, ::-1], axis=1)
    left = np.stack([rows, first], -1)[first > 0].astype(np.float64)
    right = np.stack([rows, last], -1)[last < width - 1].astype(np.float64)
    return left, right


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
    counts = (np.abs(u[:, None] - (a[None] * v[:, None] + b[None])) < threshold).sum(0)
    best = int(np.argmax(counts))
    inliers = np.abs(u - (a[best] * v + b[best])) < threshold
    if np.ptp(v[inliers]) == 0:
        return None
    slope, intercept = np.polyfit(v[inliers], u[inliers], 1)
    return float(slope), float(intercept), float(inliers.mean())


def estimate_plane(
    labels: np.ndarray,
    K,
    nominal_normal,
    nominal_offset: float,
    *,
    groups: LabelGroups | None = None,
    lower_fraction: float = 0.5,
    min_rows: int = 20,
    min_inlier_fraction: float = 0.6,
    max_correction_deg: float = 3.0,
) -> PlaneEstimate:
    """Ground plane of one image from its road labels (module docstring), or the nominal one.

    Args:
        labels: uint8 [H, W] Cityscapes label ids.
        K: [3, 3] intrinsics of the image, pixels.
        nominal_normal: [3] the nominal plane's normal in the camera frame.
        nominal_offset: the nominal camera height, metres (kept: the image has no scale).
        groups: label groups (``groups.road`` is the road; default the paper's).
        lower_fraction: only edge rows in the lower part of the image between the bottom
            and ``lower_fraction`` of the way from the road region's top to the bottom
            (far rows are few pixels wide and follow curves and cars).
        min_rows: fewest edge rows per side.
        min_inlier_fraction: fewest line inliers among a side's edge rows.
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

    road = label_mask(labels, (groups or LabelGroups()).road)
    left, right = road_edge_pixels(road)
    if len(left) == 0 or len(right) == 0:
        return nominal("no road edges")
    top = min(left[:, 0].min(), right[:, 0].min())
    cut = top + lower_fraction * (road.shape[0] - 1 - top)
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
    direction = np.linalg.solve(K, np.array([u0, v0, 1.0]))
    direction /= np.linalg.norm(direction)
    normal = n0 - (n0 @ direction) * direction
    normal /= np.linalg.norm(normal)
    if math.degrees(math.acos(min(1.0, float(normal @ n0)))) > max_correction_deg:
        return nominal(f"correction larger than {max_correction_deg}°", vp)
    return PlaneEstimate(normal, float(nominal_offset), False, "", vp)
