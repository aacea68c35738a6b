"""Exact ray intersections with the primitives of the synthetic road scenes (numba kernels).

Rays are given by an origin and a direction (not necessarily unit) in the *road frame* (x right,
y down, z forward, metres; the flat ground is y = 0). Every function returns the ray parameter
t of the first hit in front of the origin, `inf` where there is none. Primary rays are
K⁻¹[u, v, 1] rotated into the road frame; their camera-frame z component is exactly 1, so t of
a primary ray *is* the z-depth.

Why numba: a frame needs each pixel tested against the few primitives whose screen rectangle
holds it, front to back, with an early depth test. As NumPy array passes that cost ~40 full-
size temporaries per primitive; as loops it is a few nanoseconds per test.

Primitive table: float64 [P, PRIMITIVE_FIELDS], one row per primitive, columns
  SHAPE (0 box, 1 vertical cylinder), CX, CY, CZ (centre of the volume), HX, HY, HZ (half
  extents along the box's own x, y, z; a cylinder has (r, half height, r)), COS, SIN (of the
  yaw, > 0 turning the box's length axis towards +x; cylinders have yaw 0).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# Hits closer than this to the origin are ignored, so a shadow ray leaving a surface does not
# re-hit that surface through rounding.
MIN_T = 1e-6

SHAPE, CX, CY, CZ, HX, HY, HZ, COS, SIN = range(9)
PRIMITIVE_FIELDS = 9
BOX, CYLINDER = 0.0, 1.0

_JIT = {"cache": True, "nogil": True, "fastmath": False}


@numba.njit(**_JIT)
def _slab(origin, direction, half, t_near, t_far):
    """One slab of the slab test; returns the narrowed (t_near, t_far)."""
    if direction != 0.0:
        t_a = (-half - origin) / direction
        t_b = (half - origin) / direction
        if t_a > t_b:
            t_a, t_b = t_b, t_a
        return max(t_near, t_a), min(t_far, t_b)
    if abs(origin) > half:
        return math.inf, -math.inf
    return t_near, t_far


@numba.njit(**_JIT)
def box_hit(ox, oy, oz, dx, dy, dz, row) -> float:
    """t of the entry point of a ray into a yawed box (inf = miss, or origin inside)."""
    px, py, pz = ox - row[CX], oy - row[CY], oz - row[CZ]
    c, s = row[COS], row[SIN]
    # Coordinates along the box axes x = (cos, 0, −sin) and z = (sin, 0, cos).
    local_ox, local_oz = px * c - pz * s, px * s + pz * c
    local_dx, local_dz = dx * c - dz * s, dx * s + dz * c
    t_near, t_far = -math.inf, math.inf
    t_near, t_far = _slab(local_ox, local_dx, row[HX], t_near, t_far)
    t_near, t_far = _slab(py, dy, row[HY], t_near, t_far)
    t_near, t_far = _slab(local_oz, local_dz, row[HZ], t_near, t_far)
    if t_near <= t_far and t_near > MIN_T:
        return t_near
    return math.inf


@numba.njit(**_JIT)
def cylinder_hit(ox, oy, oz, dx, dy, dz, row) -> float:
    """t of the first hit of a ray with a closed vertical cylinder (side or caps)."""
    px, pz = ox - row[CX], oz - row[CZ]
    radius = row[HX]
    y_top, y_bottom = row[CY] - row[HY], row[CY] + row[HY]
    best = math.inf
    a = dx * dx + dz * dz
    if a > 0.0:
        b = 2.0 * (dx * px + dz * pz)
        c = px * px + pz * pz - radius * radius
        discriminant = b * b - 4.0 * a * c
        if discriminant >= 0.0:
            t = (-b - math.sqrt(discriminant)) / (2.0 * a)
            y = oy + t * dy
            if t > MIN_T and y_top <= y <= y_bottom:
                best = t
    if dy != 0.0:
        for y_cap in (y_top, y_bottom):
            t = (y_cap - oy) / dy
            if MIN_T < t < best:
                x, z = px + t * dx, pz + t * dz
                if x * x + z * z <= radius * radius:
                    best = t
    return best


@numba.njit(**_JIT)
def primitive_hit(ox, oy, oz, dx, dy, dz, row) -> float:
    if row[SHAPE] == BOX:
        return box_hit(ox, oy, oz, dx, dy, dz, row)
    return cylinder_hit(ox, oy, oz, dx, dy, dz, row)


@numba.njit(**_JIT)
def ground_hit(oy, oz, dy, dz, slope_start, slope_grade):
    """(t, on_slope) of a ray with the ground: flat (y = 0) up to z = slope_start, then the ramp
    y = −grade · (z − slope_start) (a second plane meeting the first along a line)."""
    t = math.inf
    on_slope = False
    t_flat = -oy / dy if dy != 0.0 else math.inf
    if t_flat > MIN_T and (oz + t_flat * dz <= slope_start or slope_grade == 0.0):
        t = t_flat
    if slope_grade != 0.0 and slope_start < math.inf:
        denominator = dy + slope_grade * dz
        if denominator != 0.0:
            t_ramp = (-oy - slope_grade * (oz - slope_start)) / denominator
            if MIN_T < t_ramp < t and oz + t_ramp * dz > slope_start:
                t = t_ramp
                on_slope = True
    return t, on_slope


@numba.njit(**_JIT)
def cast_primary(directions, origin, primitives, rects, order, slope_start, slope_grade, far):
    """Nearest hit of every pixel's ray (the visibility pass).

    Args:
      directions: [H, W, 3] float64 road-frame rays with camera z = 1.
      origin: [3] camera position.
      primitives: [P, PRIMITIVE_FIELDS] table (module doc).
      rects: [P, 5] float64 (row0, row1, col0, col1, z_min): screen rectangle of each
        primitive and the smallest camera z of its bounding box (nothing nearer can hit it).
      order: [N] int64 primitives to cast, front to back (so the depth test skips most pixels).
      slope_start, slope_grade: the ground ramp (see `ground_hit`).
      far: ground hits beyond this are left as sky.

    Returns:
      (depth [H, W] float64 z-depth, inf = sky; owner [H, W] int32: primitive index,
      −1 ground, −2 sky; on_slope [H, W] bool).
    """
    height, width = directions.shape[0], directions.shape[1]
    depth = np.empty((height, width))
    owner = np.empty((height, width), np.int32)
    on_slope = np.zeros((height, width), np.bool_)
    ox, oy, oz = origin[0], origin[1], origin[2]
    for i in range(height):
        for j in range(width):
            t, slope = ground_hit(oy, oz, directions[i, j, 1], directions[i, j, 2], slope_start,
                                  slope_grade)  # fmt: skip
            if t > far:
                t = math.inf
            depth[i, j] = t
            owner[i, j] = -1 if t < math.inf else -2
            on_slope[i, j] = slope and t < math.inf
    for k in order:
        row = primitives[k]
        z_min = rects[k, 4]
        for i in range(int(rects[k, 0]), int(rects[k, 1])):
            for j in range(int(rects[k, 2]), int(rects[k, 3])):
                if depth[i, j] <= z_min:
                    continue
                d = directions[i, j]
                t = primitive_hit(ox, oy, oz, d[0], d[1], d[2], row)
                if t < depth[i, j]:
                    depth[i, j] = t
                    owner[i, j] = k
                    on_slope[i, j] = False
    return depth, owner, on_slope


@numba.njit(**_JIT)
def cast_shadows(points, owner, sun, primitives, rects, casters):
    """[H, W] bool: ground pixels whose ray towards the sun hits a primitive.

    Args:
      points: [H, W, 3] road-frame hit points.
      owner: [H, W] from `cast_primary` (only −1, the ground, is tested).
      sun: [3] unit direction towards the sun.
      primitives: the table; rects: [P, 4+] screen rectangles of each primitive's shadow.
      casters: [N] int64 primitives that may cast a shadow.
    """
    height, width = owner.shape
    shadow = np.zeros((height, width), np.bool_)
    sx, sy, sz = sun[0], sun[1], sun[2]
    for k in casters:
        row = primitives[k]
        for i in range(int(rects[k, 0]), int(rects[k, 1])):
            for j in range(int(rects[k, 2]), int(rects[k, 3])):
                if owner[i, j] != -1 or shadow[i, j]:
                    continue
                p = points[i, j]
                if primitive_hit(p[0], p[1], p[2], sx, sy, sz, row) < math.inf:
                    shadow[i, j] = True
    return shadow


@numba.njit(**_JIT)
def _hits_for_rays(origins, directions, primitives, k):
    out = np.empty(len(origins))
    for n in range(len(origins)):
        o, d = origins[n], directions[n]
        out[n] = primitive_hit(o[0], o[1], o[2], d[0], d[1], d[2], primitives[k])
    return out


def intersect(origins: np.ndarray, directions: np.ndarray, primitive_row: np.ndarray):
    """t [N] of rays [N, 3] (origins, directions) with one primitive row (tests, tools)."""
    origins, directions = np.broadcast_arrays(
        np.asarray(origins, np.float64), np.asarray(directions, np.float64)
    )
    table = np.asarray(primitive_row, np.float64).reshape(1, PRIMITIVE_FIELDS)
    return _hits_for_rays(
        np.ascontiguousarray(origins.reshape(-1, 3)),
        np.ascontiguousarray(directions.reshape(-1, 3)),
        table,
        0,
    ).reshape(origins.shape[:-1])
