"""Per-pixel labels, procedural textures and lighting of a ray-cast scene (one numba pass).

Only the RGB image depends on this file (depth and visibility are exact and come from
`ray_casting`). The textures put the cues a network needs into the image: lane markings and
curbs that converge with perspective, tiles, windows and wheels with real metric sizes,
Lambert shading of every face, cast shadows on the ground and haze that grows with distance.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from data_pipelines.synthetic.ray_casting import (
    BAND_CARRIAGEWAY,
    BAND_KERB,
    BAND_SIDEWALK,
    BOX,
    COS,
    CX,
    CY,
    CZ,
    HX,
    HY,
    HZ,
    SHAPE,
    SIN,
    ground_normal,
)

LABEL_ROAD, LABEL_SIDEWALK, LABEL_PARKING, LABEL_TERRAIN, LABEL_SKY = 7, 8, 9, 22, 23
LABEL_BUILDING, LABEL_FENCE, LABEL_TRAFFIC_LIGHT, LABEL_VEGETATION = 11, 13, 19, 21
LABEL_PERSON, LABEL_CAR, LABEL_TRUCK, LABEL_BUS = 24, 26, 27, 28

# Ground parameter vector (float64 [GROUND_FIELDS]).
G_COS, G_SIN, G_LEFT, G_RIGHT, G_LANE, G_LANES, G_PARK_SIDE, G_PARK_W, G_WALK_W = range(9)
GROUND_FIELDS = 9

_JIT = {"cache": True, "nogil": True}


@numba.njit(**_JIT)
def _noise(table, a, b, frequency):
    """Value noise in [0, 1) at (a, b) metres, `frequency` cells per metre (nearest lookup)."""
    ia = int(math.floor(a * frequency)) & 255
    ib = int(math.floor(b * frequency)) & 255
    return table[ia, ib]


@numba.njit(**_JIT)
def _shade_ground(x, z, band, ground, ground_colors, table, albedo):
    """Writes the ground albedo at road-frame (x, z) into albedo [3]; returns the label.

    `band` (`ray_casting.BAND_*`, from the hit) decides carriageway / sidewalk (kerb face
    included) / terrain, so that a label always names the surface whose depth the pixel has;
    the lateral position only splits the carriageway into road and parking, which are one
    continuous surface.
    """
    lateral = x * ground[G_COS] - z * ground[G_SIN]
    along = x * ground[G_SIN] + z * ground[G_COS]
    left, right = ground[G_LEFT], ground[G_RIGHT]
    park_left = left - (ground[G_PARK_W] if ground[G_PARK_SIDE] == -1.0 else 0.0)
    park_right = right + (ground[G_PARK_W] if ground[G_PARK_SIDE] == 1.0 else 0.0)
    grain = 0.8 + 0.35 * _noise(table, x, z, 3.0) + 0.1 * _noise(table, z, x, 0.5)
    if band == BAND_KERB:
        # The kerb's vertical face: pale concrete, one sidewalk label.
        label = LABEL_SIDEWALK
        for c in range(3):
            albedo[c] = min(ground_colors[1, c] * 1.2 * grain, 1.0)
    elif band == BAND_CARRIAGEWAY and not (
        (ground[G_PARK_SIDE] == -1.0 and lateral < left)
        or (ground[G_PARK_SIDE] == 1.0 and lateral > right)
    ):
        label = LABEL_ROAD
        for c in range(3):
            albedo[c] = ground_colors[0, c] * grain
        marking = abs(lateral - left - 0.3) < 0.08 or abs(lateral - right + 0.3) < 0.08
        for lane in range(1, int(ground[G_LANES])):
            separator = abs(lateral - left - lane * ground[G_LANE]) < 0.07
            marking = marking or (separator and along % 12.0 < 4.0)
        if marking:
            albedo[:] = 0.85
    elif band == BAND_CARRIAGEWAY:
        label = LABEL_PARKING
        for c in range(3):
            albedo[c] = ground_colors[0, c] * 0.85 * grain
        if along % 2.6 < 0.12:
            albedo[:] = 0.8
    elif band == BAND_SIDEWALK:
        label = LABEL_SIDEWALK
        factor = grain
        if lateral % 0.6 < 0.04 or along % 0.6 < 0.04:
            factor *= 0.75
        if abs(lateral - park_left) < 0.2 or abs(lateral - park_right) < 0.2:
            factor *= 1.25
        for c in range(3):
            albedo[c] = min(ground_colors[1, c] * factor, 1.0)
    else:
        label = LABEL_TERRAIN
        mottling = _noise(table, x, z, 0.7)
        tint = (0.05, 0.02, 0.0)
        for c in range(3):
            albedo[c] = (ground_colors[2, c] * (0.7 + 0.6 * mottling) + tint[c] * mottling) * grain
    return label


@numba.njit(**_JIT)
def _shade_primitive(px, py, pz, row, label, base, table, albedo, normal):
    """Writes the albedo and the outward normal of hit point (px, py, pz) on primitive `row`."""
    ox, oy, oz = px - row[CX], py - row[CY], pz - row[CZ]
    c, s = row[COS], row[SIN]
    local_x, local_y, local_z = ox * c - oz * s, oy, ox * s + oz * c
    hx, hy, hz = row[HX], row[HY], row[HZ]
    if row[SHAPE] == BOX:
        # The face: the axis along which the point is nearest its half extent.
        rx, ry, rz = abs(local_x) / hx, abs(local_y) / hy, abs(local_z) / hz
        if rx >= ry and rx >= rz:
            axis, sign = 0, 1.0 if local_x > 0 else -1.0
            normal[0], normal[1], normal[2] = sign * c, 0.0, -sign * s
        elif ry >= rz:
            axis, sign = 1, 1.0 if local_y > 0 else -1.0
            normal[0], normal[1], normal[2] = 0.0, sign, 0.0
        else:
            axis, sign = 2, 1.0 if local_z > 0 else -1.0
            normal[0], normal[1], normal[2] = sign * s, 0.0, sign * c
        across = local_z if axis == 0 else local_x
    else:
        radial = math.hypot(local_x, local_z)
        if hy - abs(local_y) < abs(radial - hx):
            axis = 1
            normal[0], normal[1], normal[2] = 0.0, 1.0 if local_y > 0 else -1.0, 0.0
            across = local_x
        else:
            axis = 0
            inverse = 1.0 / max(radial, 1e-6)
            normal[0], normal[1], normal[2] = local_x * inverse, 0.0, local_z * inverse
            across = math.atan2(local_z, local_x) * hx
    rise = hy - local_y  # metres above the primitive's bottom
    fraction = rise / (2.0 * hy)
    side = axis != 1
    for k in range(3):
        albedo[k] = base[k]
    plain = True
    if label == LABEL_CAR or label == LABEL_TRUCK or label == LABEL_BUS:
        window_low = 0.45 if label == LABEL_BUS else 0.6
        if side and window_low < fraction < 0.92:
            albedo[0], albedo[1], albedo[2] = 0.08, 0.1, 0.13
        elif side and fraction < 0.28:
            for k in range(3):
                albedo[k] *= 0.35
    elif label == LABEL_BUILDING:
        if not side:
            albedo[0], albedo[1], albedo[2] = 0.35, 0.33, 0.32
        else:
            column, floor = across % 3.0, rise % 3.2
            if 0.8 < column < 2.2 and 1.0 < floor < 2.4 and rise > 2.5:
                glass = (0.05, 0.07, 0.1)
                for k in range(3):
                    albedo[k] = albedo[k] * 0.3 + glass[k]
    elif label == LABEL_VEGETATION:
        leafy = _noise(table, across + local_y * 3.1, rise, 4.0)
        for k in range(3):
            albedo[k] *= 0.55 + 0.8 * leafy
        plain = False
    elif label == LABEL_PERSON:
        if fraction > 0.86:
            albedo[0], albedo[1], albedo[2] = 0.8, 0.62, 0.5
        elif fraction < 0.5:
            for k in range(3):
                albedo[k] *= 0.45
        plain = False
    elif label == LABEL_FENCE and across % 0.25 < 0.06:
        for k in range(3):
            albedo[k] *= 0.5
        plain = False
    elif label == LABEL_TRAFFIC_LIGHT and side and abs(rise % 0.3 - 0.15) < 0.07:
        albedo[0], albedo[1], albedo[2] = 0.9, 0.7, 0.2
        plain = False
    if plain:
        fine = 0.9 + 0.12 * _noise(table, across, rise, 8.0)
        for k in range(3):
            albedo[k] *= fine
    for k in range(3):
        albedo[k] = min(max(albedo[k], 0.0), 1.0)


@numba.njit(**_JIT)
def shade(
    depth, owner, band, shadow, directions, origin, primitives, labels_of, instances_of,
    colors_of, ground, surface, ground_colors, sun, ambient, sky_horizon, sky_zenith, table,
    sensor,
):  # fmt: skip
    """Image, labels and instances of a ray-cast frame.

    Args:
      depth, owner, band: from `ray_casting.cast_primary`; shadow: from `cast_shadows`.
      directions: [H, W, 3] road-frame rays; origin: [3] camera position.
      primitives: [P, F] table; labels_of [P] uint8, instances_of [P] int32, colors_of [P, 3].
      ground: [GROUND_FIELDS] layout (markings, tiles); surface: [ray_casting.SURFACE_FIELDS]
        the ground's shape (normals); ground_colors: [3, 3] road, sidewalk, terrain albedo.
      sun: [3] unit, towards the sun; ambient: light share of the sky.
      sky_horizon, sky_zenith: [3] sky colours.
      table: [256, 256] float32 value-noise table; sensor: [H, W, 3] float32 sensor noise.

    Returns:
      (image [H, W, 3] uint8 RGB, labels [H, W] uint8, instances [H, W] int32).
    """
    height, width = owner.shape
    image = np.empty((height, width, 3), np.uint8)
    labels = np.empty((height, width), np.uint8)
    instances = np.zeros((height, width), np.int32)
    albedo = np.empty(3)
    normal = np.empty(3)
    color = np.empty(3)
    for i in range(height):
        for j in range(width):
            d = directions[i, j]
            k = owner[i, j]
            if k == -2:
                length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                elevation = -d[1] / length
                blend = min(max(elevation * 3.0, 0.0), 1.0)
                azimuth = math.atan2(d[0], d[2])
                clouds = _noise(table, azimuth * 20.0, elevation * 40.0, 1.0)
                cloud = 0.12 * max(clouds - 0.55, 0.0) * blend
                for c in range(3):
                    color[c] = sky_horizon[c] * (1.0 - blend) + sky_zenith[c] * blend + cloud
                labels[i, j] = LABEL_SKY
            else:
                t = depth[i, j]
                px, py, pz = origin[0] + t * d[0], origin[1] + t * d[1], origin[2] + t * d[2]
                if k == -1:
                    part = band[i, j]
                    labels[i, j] = _shade_ground(px, pz, part, ground, ground_colors, table,
                                                 albedo)  # fmt: skip
                    ground_normal(px, pz, part, surface, normal)
                else:
                    _shade_primitive(px, py, pz, primitives[k], labels_of[k], colors_of[k],
                                     table, albedo, normal)  # fmt: skip
                    labels[i, j] = labels_of[k]
                    instances[i, j] = instances_of[k]
                diffuse = normal[0] * sun[0] + normal[1] * sun[1] + normal[2] * sun[2]
                if diffuse < 0.0 or shadow[i, j]:
                    diffuse = 0.0
                light = ambient + (1.0 - ambient) * 1.15 * diffuse
                # Aerial perspective: far surfaces fade towards the horizon colour.
                haze = 1.0 - math.exp(-t / 250.0)
                for c in range(3):
                    color[c] = albedo[c] * light * (1.0 - haze) + sky_horizon[c] * haze
            for c in range(3):
                value = (color[c] + sensor[i, j, c]) * 255.0 + 0.5
                image[i, j, c] = np.uint8(min(max(value, 0.0), 255.0))
    return image, labels, instances
