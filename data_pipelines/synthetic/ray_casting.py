"""Exact ray intersections with the primitives of the synthetic road scenes (numba kernels).

Rays are given by an origin and a direction (not necessarily unit) in the *road frame* (x right,
y down, z forward, metres; the ground's tangent plane under the camera is y = 0, and the ground
is a piecewise-quadratic height field over it, see `ground_hit`). Every function returns the ray
parameter t of the first hit in front of the origin, `inf` where there is none. Primary rays are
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


# Ground surface vector (float64 [SURFACE_FIELDS]), built by `render.surface_vector` from a
# `scene.GroundLayout`: the road's yaw, the lateral band edges (metres of s), and the shape
# parameters. Elevation e(s, a) (metres up, y = −e) is a sum of a lateral profile and an
# along-road profile, each a polynomial of degree <= 2 on every piece (module `scene` doc).
(S_COS, S_SIN, S_KERB_L, S_OUTER_L, S_KERB_R, S_OUTER_R, S_CAMBER, S_KERB_H, S_TERRAIN_GRADE,
 S_TERRAIN_RISE, S_CURVE_START, S_CURVE_LENGTH, S_CURVE_GRADE) = range(13)  # fmt: skip
SURFACE_FIELDS = 13

# Which part of the ground a ray hit (−1: not the ground).
BAND_NONE, BAND_CARRIAGEWAY, BAND_KERB, BAND_SIDEWALK, BAND_TERRAIN = -1, 0, 1, 2, 3


@numba.njit(**_JIT)
def lateral_piece(s, surface):
    """(band, c0, c1, c2): the lateral profile C(s) = c0 + c1 s + c2 s² of the piece holding s.

    Carriageway (road and parking, kerb_l <= s <= kerb_r): the camber −camber·s²; sidewalks:
    flat, one kerb height above the carriageway's edge; terrain: rises from the sidewalk's
    outer edge with terrain_grade until it is terrain_rise higher, then flat.
    """
    kerb_l, kerb_r = surface[S_KERB_L], surface[S_KERB_R]
    q = surface[S_CAMBER]
    if kerb_l <= s <= kerb_r:
        return BAND_CARRIAGEWAY, 0.0, 0.0, -q
    right = s > kerb_r
    kerb = kerb_r if right else kerb_l
    outer = surface[S_OUTER_R] if right else surface[S_OUTER_L]
    top = -q * kerb * kerb + surface[S_KERB_H]
    away = s - outer if right else outer - s  # metres beyond the sidewalk's outer edge
    if away <= 0.0:
        return BAND_SIDEWALK, top, 0.0, 0.0
    grade, rise = surface[S_TERRAIN_GRADE], surface[S_TERRAIN_RISE]
    if grade <= 0.0 or away * grade >= rise:
        return BAND_TERRAIN, top + (rise if grade > 0.0 else 0.0), 0.0, 0.0
    # top + grade·(±(s − outer)), as a polynomial in s.
    sign = 1.0 if right else -1.0
    return BAND_TERRAIN, top - sign * grade * outer, sign * grade, 0.0


@numba.njit(**_JIT)
def along_piece(a, surface):
    """(p0, p1, p2): the along-road profile V(a) = p0 + p1 a + p2 a² of the piece holding a.

    Level up to curve_start, then a parabolic vertical curve over curve_length metres that
    brings the grade from 0 to curve_grade (a sag when > 0, a crest when < 0), then that grade.
    """
    start, length, grade = surface[S_CURVE_START], surface[S_CURVE_LENGTH], surface[S_CURVE_GRADE]
    if grade == 0.0 or a < start:
        return 0.0, 0.0, 0.0
    if a < start + length:
        k = grade / (2.0 * length)  # V = k (a − start)²
        return k * start * start, -2.0 * k * start, k
    # V = grade·length/2 + grade·(a − start − length)
    return grade * length / 2.0 - grade * (start + length), grade, 0.0


@numba.njit(**_JIT)
def _first_root(qa, qb, qc, lo, hi):
    """Smallest root of qa t² + qb t + qc in [lo, hi] (inf if none); numerically stable."""
    if qa == 0.0:
        if qb == 0.0:
            return math.inf
        t = -qc / qb
        return t if lo <= t <= hi else math.inf
    discriminant = qb * qb - 4.0 * qa * qc
    if discriminant < 0.0:
        return math.inf
    root = math.sqrt(discriminant)
    q = -0.5 * (qb + root) if qb >= 0.0 else -0.5 * (qb - root)
    r1 = q / qa
    r2 = qc / q if q != 0.0 else r1
    if r1 > r2:
        r1, r2 = r2, r1
    if lo <= r1 <= hi:
        return r1
    if lo <= r2 <= hi:
        return r2
    return math.inf


@numba.njit(**_JIT)
def ground_hit(ox, oy, oz, dx, dy, dz, surface, scratch):
    """(t, band) of the first hit of a ray with the ground surface (inf, −1 where none).

    Along the ray, the lateral and along-road coordinates are linear in t, so on every piece
    of the surface the height gap f(t) = y(t) + e(s(t), a(t)) (< 0 above the ground) is a
    quadratic in t: the ray is split at the t where it crosses a piece boundary, and the first
    root is solved exactly per interval. A kerb is a jump of e: where f >= 0 just after a
    boundary the ray meets the kerb's vertical face there.

    Args:
      ox..dz: origin and direction (road frame), the origin above the ground.
      surface: [SURFACE_FIELDS] (see the constants above).
      scratch: float64 [>= 8] work buffer (avoids an allocation per ray).
    """
    c, s = surface[S_COS], surface[S_SIN]
    s0, ds = ox * c - oz * s, dx * c - dz * s
    a0, da = ox * s + oz * c, dx * s + dz * c
    grade, rise = surface[S_TERRAIN_GRADE], surface[S_TERRAIN_RISE]
    # Quick exact reject (most rays above the horizon): e <= lateral_max + up·max(a − start, 0)
    # everywhere, so a ray that starts above that bound and climbs at least as fast as it
    # never meets the ground.
    q = surface[S_CAMBER]
    nearest_kerb = min(surface[S_KERB_L] ** 2, surface[S_KERB_R] ** 2)
    lateral_max = max(0.0, surface[S_KERB_H] + (rise if grade > 0.0 else 0.0) - q * nearest_kerb)
    up = max(surface[S_CURVE_GRADE], 0.0)
    ahead = max(a0 - surface[S_CURVE_START], 0.0) if up > 0.0 else 0.0
    if -oy > lateral_max + up * ahead and -dy >= up * max(da, 0.0):
        return math.inf, BAND_NONE
    n = 0
    if ds != 0.0:
        for edge in (S_KERB_L, S_OUTER_L, S_KERB_R, S_OUTER_R):
            scratch[n] = (surface[edge] - s0) / ds
            n += 1
        if grade > 0.0:
            scratch[n] = (surface[S_OUTER_L] - rise / grade - s0) / ds
            scratch[n + 1] = (surface[S_OUTER_R] + rise / grade - s0) / ds
            n += 2
    if da != 0.0 and surface[S_CURVE_GRADE] != 0.0:
        scratch[n] = (surface[S_CURVE_START] - a0) / da
        scratch[n + 1] = (surface[S_CURVE_START] + surface[S_CURVE_LENGTH] - a0) / da
        n += 2
    # Keep the boundaries ahead of the origin, sorted (insertion sort of <= 8 values).
    m = 0
    for k in range(n):
        if scratch[k] > MIN_T and scratch[k] < math.inf:
            scratch[m] = scratch[k]
            m += 1
    for k in range(1, m):
        value = scratch[k]
        j = k - 1
        while j >= 0 and scratch[j] > value:
            scratch[j + 1] = scratch[j]
            j -= 1
        scratch[j + 1] = value
    lo = MIN_T
    previous_band = BAND_NONE
    for k in range(m + 1):
        hi = scratch[k] if k < m else math.inf
        middle = 0.5 * (lo + hi) if hi < math.inf else 2.0 * lo + 1.0
        band, c0, c1, c2 = lateral_piece(s0 + middle * ds, surface)
        p0, p1, p2 = along_piece(a0 + middle * da, surface)
        # f(t) = qa t² + qb t + qc on this piece.
        qa = c2 * ds * ds + p2 * da * da
        qb = dy + (c1 + 2.0 * c2 * s0) * ds + (p1 + 2.0 * p2 * a0) * da
        qc = oy + c0 + c1 * s0 + c2 * s0 * s0 + p0 + p1 * a0 + p2 * a0 * a0
        if k > 0 and (qa * lo + qb) * lo + qc >= 0.0:
            # Already under this piece where the ray enters it: the face of a step.
            kerb = band == BAND_SIDEWALK and previous_band == BAND_CARRIAGEWAY
            return lo, BAND_KERB if kerb else band
        # A root a rounding error outside the interval belongs to it (continuous boundary).
        tolerance = 1e-12 * (1.0 + hi) if hi < math.inf else 0.0
        t = _first_root(qa, qb, qc, lo, hi + tolerance)
        if t < math.inf:
            return t, band
        lo = hi
        previous_band = band
    return math.inf, BAND_NONE


@numba.njit(**_JIT)
def ground_normal(px, pz, band, surface, normal):
    """Writes the unit upward normal of the ground at road-frame (px, pz) into normal [3];
    a kerb face's normal is horizontal, towards the road."""
    c, s = surface[S_COS], surface[S_SIN]
    lateral = px * c - pz * s
    if band == BAND_KERB:
        sign = -1.0 if lateral > 0.5 * (surface[S_KERB_L] + surface[S_KERB_R]) else 1.0
        normal[0], normal[1], normal[2] = sign * c, 0.0, -sign * s
        return
    along = px * s + pz * c
    _, _, c1, c2 = lateral_piece(lateral, surface)
    _, p1, p2 = along_piece(along, surface)
    de_ds, de_da = c1 + 2.0 * c2 * lateral, p1 + 2.0 * p2 * along
    de_dx, de_dz = de_ds * c + de_da * s, -de_ds * s + de_da * c
    norm = math.sqrt(1.0 + de_dx * de_dx + de_dz * de_dz)
    normal[0], normal[1], normal[2] = -de_dx / norm, -1.0 / norm, -de_dz / norm


@numba.njit(**_JIT)
def cast_primary(directions, origin, primitives, rects, order, surface, far):
    """Nearest hit of every pixel's ray (the visibility pass).

    Args:
      directions: [H, W, 3] float64 road-frame rays with camera z = 1.
      origin: [3] camera position.
      primitives: [P, PRIMITIVE_FIELDS] table (module doc).
      rects: [P, 5] float64 (row0, row1, col0, col1, z_min): screen rectangle of each
        primitive and the smallest camera z of its bounding box (nothing nearer can hit it).
      order: [N] int64 primitives to cast, front to back (so the depth test skips most pixels).
      surface: [SURFACE_FIELDS] the ground (see `ground_hit`).
      far: ground hits beyond this are left as sky.

    Returns:
      (depth [H, W] float64 z-depth, inf = sky; owner [H, W] int32: primitive index,
      −1 ground, −2 sky; band [H, W] int8: the BAND_* of ground pixels, −1 elsewhere).
    """
    height, width = directions.shape[0], directions.shape[1]
    depth = np.empty((height, width))
    owner = np.empty((height, width), np.int32)
    band = np.full((height, width), BAND_NONE, np.int8)
    scratch = np.empty(8)
    ox, oy, oz = origin[0], origin[1], origin[2]
    for i in range(height):
        for j in range(width):
            d = directions[i, j]
            t, part = ground_hit(ox, oy, oz, d[0], d[1], d[2], surface, scratch)
            if t > far:
                t = math.inf
            depth[i, j] = t
            owner[i, j] = -1 if t < math.inf else -2
            if t < math.inf:
                band[i, j] = part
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
                    band[i, j] = BAND_NONE
    return depth, owner, band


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


@numba.njit(**_JIT)
def _ground_hits_for_rays(origins, directions, surface):
    t = np.empty(len(origins))
    band = np.empty(len(origins), np.int8)
    scratch = np.empty(8)
    for n in range(len(origins)):
        o, d = origins[n], directions[n]
        t[n], band[n] = ground_hit(o[0], o[1], o[2], d[0], d[1], d[2], surface, scratch)
    return t, band


def intersect_ground(origins: np.ndarray, directions: np.ndarray, surface: np.ndarray):
    """(t [N], band [N] int8) of rays [N, 3] with the ground surface vector (tests, tools)."""
    origins, directions = np.broadcast_arrays(
        np.asarray(origins, np.float64), np.asarray(directions, np.float64)
    )
    t, band = _ground_hits_for_rays(
        np.ascontiguousarray(origins.reshape(-1, 3)),
        np.ascontiguousarray(directions.reshape(-1, 3)),
        np.ascontiguousarray(surface, np.float64),
    )
    return t.reshape(origins.shape[:-1]), band.reshape(origins.shape[:-1])
