"""Exact ray intersections with the primitives of the synthetic road scenes (vectorised NumPy).

All functions take ray origins `[..., 3]` and directions `[..., 3]` (broadcastable, any length:
the direction need not be unit) in the *road frame* (x right, y down, z forward, metres; the
flat ground is y = 0) and return the ray parameter `t` of the first hit in front of the origin,
`inf` where there is none. Because primary rays are `K⁻¹[u, v, 1]` rotated into the road frame
(their camera-frame z component is exactly 1), `t` of a primary ray *is* the z-depth.
"""

from __future__ import annotations

import numpy as np

# Hits closer than this to the origin are ignored, so a shadow ray leaving a surface does not
# re-hit that surface through rounding.
MIN_T = 1e-6


def _safe_reciprocal(values: np.ndarray) -> np.ndarray:
    """1 / values with ±inf for exact zeros."""
    with np.errstate(divide="ignore"):
        return 1.0 / values


def intersect_box(
    origins: np.ndarray,
    directions: np.ndarray,
    centre: np.ndarray,
    half_size: np.ndarray,
    yaw: float,
) -> np.ndarray:
    """First hit of rays with a box that is rotated by `yaw` about the vertical (y) axis.

    Slab method, written per axis on separate arrays (NumPy reductions over a length-3 last
    axis are several times slower than elementwise maximum/minimum).

    Args:
      origins: [..., 3] ray origins, road frame, metres (a single [3] origin is cheapest).
      directions: [..., 3] ray directions (not necessarily unit).
      centre: [3] centre of the box volume, road frame.
      half_size: [3] half extents along the box's own x (width), y (height), z (length).
      yaw: radians about the vertical; > 0 turns the box's length axis (own z) towards +x.

    Returns:
      t: [...] ray parameter of the entry point, inf where the ray misses.
    """
    cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
    px = origins[..., 0] - centre[0]
    py = origins[..., 1] - centre[1]
    pz = origins[..., 2] - centre[2]
    dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
    # Coordinates along the box axes x = (cos, 0, −sin) and z = (sin, 0, cos).
    local_o = (px * cos_yaw - pz * sin_yaw, py, px * sin_yaw + pz * cos_yaw)
    local_d = (dx * cos_yaw - dz * sin_yaw, dy, dx * sin_yaw + dz * cos_yaw)
    t_near = None
    t_far = None
    with np.errstate(divide="ignore", invalid="ignore"):
        for o, d, h in zip(local_o, local_d, half_size, strict=True):
            inverse = 1.0 / d
            t_a = (-h - o) * inverse
            t_b = (h - o) * inverse
            low = np.fmin(t_a, t_b)
            high = np.fmax(t_a, t_b)
            t_near = low if t_near is None else np.fmax(t_near, low)
            t_far = high if t_far is None else np.fmin(t_far, high)
    hit = (t_near <= t_far) & (t_near > MIN_T)
    return np.where(hit, t_near, np.inf)


def box_face(local_points: np.ndarray, half_size: np.ndarray) -> np.ndarray:
    """[N] int8 face index (axis * 2 + (1 if +face)) of points on a box surface, box frame."""
    relative = np.abs(local_points) / half_size
    axis = np.argmax(relative, axis=-1)
    positive = np.take_along_axis(local_points, axis[:, None], -1)[:, 0] > 0
    return (axis * 2 + positive).astype(np.int8)


def to_box_frame(
    points: np.ndarray, directions: np.ndarray | None, centre: np.ndarray, yaw: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Road-frame points (and directions) in the frame of a box at `centre` yawed by `yaw`."""
    cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
    # Columns are the box axes in the road frame (see `box_face_normals`), so p @ rotation
    # gives the coordinates along them.
    rotation = np.array([[cos_yaw, 0.0, sin_yaw], [0.0, 1.0, 0.0], [-sin_yaw, 0.0, cos_yaw]])
    local_points = (points - centre) @ rotation
    local_directions = None if directions is None else directions @ rotation
    return local_points, local_directions


def box_face_normals(yaw: float) -> np.ndarray:
    """[6, 3] outward road-frame normals of a yawed box, indexed like `intersect_box`'s face."""
    cos_yaw, sin_yaw = np.cos(yaw), np.sin(yaw)
    x_axis = np.array([cos_yaw, 0.0, -sin_yaw])
    y_axis = np.array([0.0, 1.0, 0.0])
    z_axis = np.array([sin_yaw, 0.0, cos_yaw])
    return np.stack([-x_axis, x_axis, -y_axis, y_axis, -z_axis, z_axis])


def intersect_vertical_cylinder(
    origins: np.ndarray,
    directions: np.ndarray,
    centre_xz: np.ndarray,
    radius: float,
    y_top: float,
    y_bottom: float,
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of rays with a closed cylinder whose axis is vertical (parallel to y).

    Args:
      origins, directions: [..., 3] road frame.
      centre_xz: [2] axis position (x, z).
      radius: metres, > 0.
      y_top, y_bottom: the caps' y (y points down, so y_top < y_bottom).

    Returns:
      t: [...] ray parameter of the first hit, inf where the ray misses.
    """
    ox = origins[..., 0] - centre_xz[0]
    oz = origins[..., 2] - centre_xz[1]
    oy = origins[..., 1]
    dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
    a = dx * dx + dz * dz
    b = 2.0 * (dx * ox + dz * oz)
    c = ox * ox + oz * oz - radius * radius
    discriminant = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(discriminant)) / (2.0 * a)
    y_side = oy + t_side * dy
    side_ok = (discriminant >= 0) & (a > 0) & (t_side > MIN_T) & (y_side >= y_top)
    side_ok &= y_side <= y_bottom
    t_side = np.where(side_ok, t_side, np.inf)

    inverse_dy = _safe_reciprocal(dy)
    candidates = [t_side]
    for y_cap in (y_top, y_bottom):
        with np.errstate(invalid="ignore"):
            t_cap = (y_cap - oy) * inverse_dy
            cap_x = ox + t_cap * dx
            cap_z = oz + t_cap * dz
        cap_ok = (t_cap > MIN_T) & (cap_x * cap_x + cap_z * cap_z <= radius * radius)
        candidates.append(np.where(cap_ok, t_cap, np.inf))
    return np.fmin(np.fmin(candidates[0], candidates[1]), candidates[2])


def cylinder_part(offsets: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """[N] int8 part of a vertical cylinder hit at `offsets` [N, 3] from its centre.

    0 side, 1 top cap, 2 bottom cap (whichever surface the point is nearest to).
    """
    side_gap = np.abs(np.hypot(offsets[:, 0], offsets[:, 2]) - radius)
    top_gap = np.abs(offsets[:, 1] + half_height)
    bottom_gap = np.abs(offsets[:, 1] - half_height)
    part = np.zeros(len(offsets), np.int8)
    part[(top_gap < side_gap) & (top_gap <= bottom_gap)] = 1
    part[(bottom_gap < side_gap) & (bottom_gap < top_gap)] = 2
    return part


def intersect_ground(
    origins: np.ndarray,
    directions: np.ndarray,
    slope_start: float = np.inf,
    slope_grade: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """First hit of rays with the ground: flat (y = 0) up to z = slope_start, then a ramp.

    Beyond `slope_start` the ground rises (grade > 0) or falls (grade < 0) as
    y = −grade · (z − slope_start), a second plane meeting the first one along a line.

    Returns:
      (t, on_slope): t [...] (inf = no hit, e.g. above the horizon); on_slope [...] bool.
    """
    oy, oz = origins[..., 1], origins[..., 2]
    dy, dz = directions[..., 1], directions[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_flat = -oy / dy
    flat_ok = (t_flat > MIN_T) & (oz + t_flat * dz <= slope_start)
    t = np.where(flat_ok, t_flat, np.inf)
    on_slope = np.zeros(t.shape, bool)
    if np.isfinite(slope_start) and slope_grade != 0.0:
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ramp = (-oy - slope_grade * (oz - slope_start)) / (dy + slope_grade * dz)
        ramp_ok = (t_ramp > MIN_T) & (oz + t_ramp * dz > slope_start) & (t_ramp < t)
        t = np.where(ramp_ok, t_ramp, t)
        on_slope = ramp_ok
    elif np.isfinite(slope_start):
        # A zero grade is the flat plane continued.
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(t_flat > MIN_T, t_flat, np.inf)
    return t, on_slope


def ground_height(x: np.ndarray, z: np.ndarray, slope_start: float, slope_grade: float):
    """y of the ground surface at road-frame (x, z) (0 on the flat part, negative = higher)."""
    del x
    return np.where(z > slope_start, -slope_grade * (z - slope_start), 0.0)
