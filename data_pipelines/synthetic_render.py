"""Exact ray casting of a synthetic road scene: RGB, z-depth, labels, instances, sparse LiDAR.

Every pixel's ray K⁻¹[u, v, 1] (through the pixel centre) is intersected with the ground and
with every primitive whose screen rectangle contains the pixel; the nearest hit wins. Depth is
the exact z-depth of that hit (no rasterisation error); only the RGB image is approximate
(procedural textures, Lambert shading, cast shadows on the ground, haze and sensor noise).

Speed: primitives are intersected only inside the bounding rectangle of their projection, so
the cost is about (pixels + area of the projected objects), not pixels × objects.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from data_pipelines import ray_casting
from data_pipelines.synthetic_scene import (
    LABEL_BUILDING,
    LABEL_BUS,
    LABEL_CAR,
    LABEL_FENCE,
    LABEL_PARKING,
    LABEL_PERSON,
    LABEL_ROAD,
    LABEL_SIDEWALK,
    LABEL_SKY,
    LABEL_TERRAIN,
    LABEL_TRAFFIC_LIGHT,
    LABEL_TRUCK,
    LABEL_VEGETATION,
    Primitive,
    Scene,
)

# Owner codes of pixels that show no primitive.
OWNER_GROUND = -1
OWNER_SKY = -2

# Rays that would meet the ground farther than this are shown as sky (only possible where the
# backdrop leaves a gap, which `sample_scene` avoids).
FAR_CLIP = 1000.0

# A fixed table of uniform noise for procedural textures (value noise, nearest lookup).
_NOISE = np.random.default_rng(20250611).random((256, 256)).astype(np.float32)

# HDL-64E-like scan lines, elevation in degrees (upper to lower).
_LIDAR_TOP_DEG = 2.0
_LIDAR_BOTTOM_DEG = -24.8


@dataclasses.dataclass(frozen=True)
class RenderedScene:
    """The arrays of one rendered scene.

    Attributes:
      image: [H, W, 3] uint8 RGB.
      depth: [H, W] float32 z-depth, metres, 0 = sky.
      sparse_depth: [H, W] float32 LiDAR-like samples of `depth`, 0 = no return.
      labels: [H, W] uint8 Cityscapes label ids.
      instances: [H, W] int32, label * 1000 + k on thing classes, 0 elsewhere.
      owner: [H, W] int32 index of the primitive shown, -1 ground, -2 sky.
    """

    image: np.ndarray
    depth: np.ndarray
    sparse_depth: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    owner: np.ndarray


def noise(a: np.ndarray, b: np.ndarray, frequency: float) -> np.ndarray:
    """Value noise in [0, 1) at coordinates (a, b) metres, `frequency` cells per metre."""
    ia = np.floor(a * frequency).astype(np.int64) & 255
    ib = np.floor(b * frequency).astype(np.int64) & 255
    return _NOISE[ia, ib]


@functools.lru_cache(maxsize=16)
def _camera_rays(K_bytes: bytes, height: int, width: int) -> np.ndarray:
    """[H, W, 3] float64 camera-frame rays K⁻¹[u, v, 1] (z = 1) through the pixel centres."""
    K = np.frombuffer(K_bytes, np.float64).reshape(3, 3)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    pixels = np.stack([u, v, np.ones_like(u)], -1)
    return pixels @ np.linalg.inv(K).T


@functools.lru_cache(maxsize=16)
def _lidar_pixels(K_bytes: bytes, height: int, width: int, beams: int) -> tuple:
    """(rows, cols, ray_length) of the pixels the scan lines cross, one per beam and column.

    A beam at elevation e meets column u where the ray's y/z satisfies
    −y = tan(e)·sqrt(x² + 1) (x = (u − cx)/fx), which is solved in closed form per column.
    """
    K = np.frombuffer(K_bytes, np.float64).reshape(3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    elevations = np.deg2rad(np.linspace(_LIDAR_TOP_DEG, _LIDAR_BOTTOM_DEG, beams))
    u = np.arange(width, dtype=np.float64)
    x = (u - cx) / fx
    y = -np.tan(elevations)[:, None] * np.sqrt(x * x + 1.0)[None, :]  # [beams, W]
    rows = np.rint(fy * y + cy).astype(np.int64)
    cols = np.broadcast_to(np.arange(width), rows.shape)
    inside = (rows >= 0) & (rows < height)
    # Two beams can round to one row at low resolution: keep each pixel once.
    flat = np.unique(rows[inside] * width + cols[inside])
    rows, cols = flat // width, flat % width
    # |K⁻¹[u, v, 1]|: converts z-depth to range for the range limit.
    ray_length = np.sqrt(((cols - cx) / fx) ** 2 + ((rows - cy) / fy) ** 2 + 1.0)
    return rows, cols, ray_length


@dataclasses.dataclass(frozen=True)
class _PrimitiveTable:
    """The scene's primitives as arrays [P, ...] (vectorised bounds and shading)."""

    centres: np.ndarray  # [P, 3]
    halves: np.ndarray  # [P, 3]
    cos_yaw: np.ndarray  # [P]
    sin_yaw: np.ndarray  # [P]
    is_box: np.ndarray  # [P] bool
    labels: np.ndarray  # [P] uint8
    instances: np.ndarray  # [P] int32
    colors: np.ndarray  # [P, 3] float32
    face_normals: np.ndarray  # [P, 6, 3] float32 outward normals, index axis * 2 + (+face)


def _primitive_table(scene: Scene) -> _PrimitiveTable:
    primitives = scene.primitives
    yaws = np.array([p.yaw if p.shape == "box" else 0.0 for p in primitives])
    return _PrimitiveTable(
        centres=np.array([p.centre for p in primitives]).reshape(-1, 3),
        halves=np.array([p.half_size for p in primitives]).reshape(-1, 3),
        cos_yaw=np.cos(yaws),
        sin_yaw=np.sin(yaws),
        is_box=np.array([p.shape == "box" for p in primitives], bool),
        labels=np.array([p.label for p in primitives], np.uint8),
        instances=np.array([p.instance for p in primitives], np.int32),
        colors=np.array([p.color for p in primitives], np.float32).reshape(-1, 3),
        face_normals=np.array([ray_casting.box_face_normals(y) for y in yaws], np.float32).reshape(
            -1, 6, 3
        ),
    )


_CORNER_SIGNS = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T


def _box_corners(table: _PrimitiveTable) -> np.ndarray:
    """[P, 8, 3] road-frame corners of every primitive's (yawed) bounding box."""
    local = _CORNER_SIGNS[None] * table.halves[:, None]  # [P, 8, 3]
    cos_yaw, sin_yaw = table.cos_yaw[:, None], table.sin_yaw[:, None]
    x = local[..., 0] * cos_yaw + local[..., 2] * sin_yaw
    z = -local[..., 0] * sin_yaw + local[..., 2] * cos_yaw
    return np.stack([x, local[..., 1], z], -1) + table.centres[:, None]


def _shadow_corners(table: _PrimitiveTable, sun: np.ndarray) -> np.ndarray:
    """[P, 8, 3] corners bounding each primitive's shadow on the flat ground y = 0."""
    reach = np.hypot(table.halves[:, 0], table.halves[:, 2])[:, None]  # [P, 1]
    foot = table.centres * np.array([1.0, 0.0, 1.0])
    top_y = table.centres[:, 1] - table.halves[:, 1]
    # The top moved along the sun ray down to y = 0 (top_y < 0 and sun_y < 0).
    tip = foot - (top_y / sun[1])[:, None] * sun * np.array([1.0, 0.0, 1.0])
    offsets = np.array([[-1.0, 0.0, -1.0], [-1.0, 0.0, 1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0]])
    offsets = offsets[None] * reach[..., None]  # [P, 4, 3]
    return np.concatenate([foot[:, None] + offsets, tip[:, None] + offsets], 1)


def _screen_rects(scene: Scene, corners: np.ndarray) -> list:
    """Per primitive: (row0, row1, col0, col1, z_min) bounding the projection of its corners
    [P, N, 3], or None when it is not in view.

    z_min is the smallest camera z of the corners (0 when they straddle the camera plane): no
    pixel can see the primitive nearer than that.
    """
    height, width = scene.image_size
    points = (corners - scene.camera_position) @ scene.rotation.T  # [P, N, 3]
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (scene.K[0, 0] * points[..., 0] + scene.K[0, 1] * points[..., 1]) / z + scene.K[0, 2]
        v = scene.K[1, 1] * points[..., 1] / z + scene.K[1, 2]
    col0 = np.clip(np.floor(u.min(-1)), 0, width).astype(np.int64)
    col1 = np.clip(np.ceil(u.max(-1)) + 1, 0, width).astype(np.int64)
    row0 = np.clip(np.floor(v.min(-1)), 0, height).astype(np.int64)
    row1 = np.clip(np.ceil(v.max(-1)) + 1, 0, height).astype(np.int64)
    z_min = z.min(-1)
    behind = np.all(z <= 1e-3, -1)
    # Straddles the camera plane: the projection is unbounded, test the whole image.
    straddles = ~behind & (z_min <= 1e-2)
    rects = []
    for i in range(len(corners)):
        if behind[i]:
            rects.append(None)
        elif straddles[i]:
            rects.append((0, height, 0, width, 0.0))
        elif col0[i] >= col1[i] or row0[i] >= row1[i]:
            rects.append(None)
        else:
            rects.append((row0[i], row1[i], col0[i], col1[i], float(z_min[i])))
    return rects


def intersect_primitive(
    primitive: Primitive, origins: np.ndarray, directions: np.ndarray
) -> np.ndarray:
    """Ray parameter t of the first hit of rays with one primitive (inf = miss)."""
    if primitive.shape == "box":
        return ray_casting.intersect_box(
            origins, directions, primitive.centre, primitive.half_size, primitive.yaw
        )
    centre = primitive.centre
    half_height = primitive.half_size[1]
    return ray_casting.intersect_vertical_cylinder(
        origins,
        directions,
        centre[[0, 2]],
        primitive.half_size[0],
        centre[1] - half_height,
        centre[1] + half_height,
    )


def render_scene(
    scene: Scene,
    rng: np.random.Generator,
    *,
    lidar_beams: int = 64,
    lidar_dropout: float = 0.1,
    lidar_max_range: float = 120.0,
) -> RenderedScene:
    """Renders `scene` (see module doc).

    Args:
      scene: from `sample_scene`.
      rng: generator for the sensor noise and the LiDAR dropout.
      lidar_beams: scan lines.
      lidar_dropout: fraction of returns removed.
      lidar_max_range: metres (Euclidean range).

    Returns:
      RenderedScene.
    """
    height, width = scene.image_size
    K_bytes = np.ascontiguousarray(scene.K, np.float64).tobytes()
    camera_rays = _camera_rays(K_bytes, height, width)
    # Road-frame directions R^T r; a 2-D matmul (BLAS) is much faster than a batched one.
    directions = (camera_rays.reshape(-1, 3) @ scene.rotation).reshape(height, width, 3)
    origin = scene.camera_position
    table = _primitive_table(scene)

    ground = scene.ground
    depth, on_slope = ray_casting.intersect_ground(
        origin, directions, ground.slope_start, ground.slope_grade
    )
    depth[depth > FAR_CLIP] = np.inf
    owner = np.where(np.isfinite(depth), OWNER_GROUND, OWNER_SKY).astype(np.int32)
    rects = _screen_rects(scene, _box_corners(table))
    # Front to back, so that the depth test below skips most pixels of far primitives.
    order = sorted((i for i, r in enumerate(rects) if r is not None), key=lambda i: rects[i][4])
    for index in order:
        row0, row1, col0, col1, z_min = rects[index]
        window = (slice(row0, row1), slice(col0, col1))
        depth_view = depth[window]
        candidates = depth_view > z_min
        if not candidates.any():
            continue
        t = intersect_primitive(scene.primitives[index], origin, directions[window][candidates])
        closer = t < depth_view[candidates]
        if not closer.any():
            continue
        rows, cols = np.nonzero(candidates)
        rows, cols = rows[closer], cols[closer]
        depth_view[rows, cols] = t[closer]
        owner[window][rows, cols] = index

    visible = owner != OWNER_SKY
    depth_or_zero = np.where(visible, depth, 0.0)
    points = origin + depth_or_zero[..., None] * directions
    albedo = np.zeros((height, width, 3), np.float32)
    normals = np.zeros((height, width, 3), np.float32)
    labels = np.full((height, width), LABEL_SKY, np.uint8)
    instances = np.zeros((height, width), np.int32)

    ground_mask = owner == OWNER_GROUND
    _shade_ground(scene, points, ground_mask, on_slope, albedo, normals, labels)
    object_mask = owner >= 0
    if object_mask.any():
        shown = owner[object_mask]
        color, normal = _shade_primitives(table, shown, points[object_mask])
        albedo[object_mask] = color
        normals[object_mask] = normal
        labels[object_mask] = table.labels[shown]
        instances[object_mask] = table.instances[shown]

    shadow = _ground_shadows(scene, table, points, ground_mask)
    sun = scene.sun_direction.astype(np.float32)
    diffuse = np.maximum((normals.reshape(-1, 3) @ sun).reshape(height, width), 0.0)
    diffuse[shadow] = 0.0
    light = np.float32(scene.ambient) + np.float32((1.0 - scene.ambient) * 1.15) * diffuse

    # Aerial perspective: far surfaces fade towards the horizon colour (a real depth cue).
    haze = 1.0 - np.exp(depth_or_zero.astype(np.float32) / np.float32(-250.0))
    color = albedo * (light * (1.0 - haze))[..., None]
    color += scene.sky_horizon.astype(np.float32) * haze[..., None]
    sky = ~visible
    if sky.any():
        color[sky] = _sky_color(scene, directions[sky])
    color += _sensor_noise(rng, height, width)
    image = np.clip(color * 255.0 + 0.5, 0, 255).astype(np.uint8)

    z_depth = depth_or_zero.astype(np.float32)
    sparse = np.zeros_like(z_depth)
    rows, cols, ray_length = _lidar_pixels(K_bytes, height, width, lidar_beams)
    keep = rng.random(rows.shape) >= lidar_dropout
    rows, cols, ray_length = rows[keep], cols[keep], ray_length[keep]
    sample = z_depth[rows, cols]
    returned = (sample > 0) & (sample * ray_length <= lidar_max_range)
    sparse[rows[returned], cols[returned]] = sample[returned]
    return RenderedScene(image, z_depth, sparse, labels, instances, owner)


def _shade_ground(scene, points, mask, on_slope, albedo, normals, labels) -> None:
    """Region labels, procedural textures and normals of the ground pixels."""
    g = scene.ground
    x, z = points[..., 0][mask], points[..., 2][mask]
    cos_yaw, sin_yaw = np.cos(g.road_yaw), np.sin(g.road_yaw)
    lateral = x * cos_yaw - z * sin_yaw
    along = x * sin_yaw + z * cos_yaw

    left_edge, right_edge = g.road_left, g.road_right
    park_left = left_edge - (g.parking_width if g.parking_side == -1 else 0.0)
    park_right = right_edge + (g.parking_width if g.parking_side == 1 else 0.0)
    on_road = (lateral >= left_edge) & (lateral <= right_edge)
    on_parking = ~on_road & (lateral >= park_left) & (lateral <= park_right)
    on_sidewalk = (lateral >= park_left - g.sidewalk_width) & (
        lateral <= park_right + g.sidewalk_width
    )
    on_sidewalk &= ~on_road & ~on_parking
    region_label = np.full(x.shape, LABEL_TERRAIN, np.uint8)
    region_label[on_road] = LABEL_ROAD
    region_label[on_parking] = LABEL_PARKING
    region_label[on_sidewalk] = LABEL_SIDEWALK
    labels[mask] = region_label

    grain = 0.8 + 0.35 * noise(x, z, 3.0) + 0.1 * noise(z, x, 0.5)
    color = np.empty(x.shape + (3,))
    color[:] = g.terrain_color
    terrain = region_label == LABEL_TERRAIN
    mottling = noise(x, z, 0.7)[terrain, None]
    color[terrain] = (
        g.terrain_color * (0.7 + 0.6 * mottling) + np.array([0.05, 0.02, 0.0]) * mottling
    )
    color[on_road] = g.road_color
    color[on_parking] = g.road_color * 0.85
    color[on_sidewalk] = g.sidewalk_color
    color *= grain[:, None]

    # Lane markings: solid edge lines, dashed lane separators (still label road).
    marking = on_road & (
        (np.abs(lateral - left_edge - 0.3) < 0.08) | (np.abs(lateral - right_edge + 0.3) < 0.08)
    )
    n_lanes = int(round((right_edge - left_edge) / g.lane_width))
    for lane in range(1, n_lanes):
        separator = np.abs(lateral - left_edge - lane * g.lane_width) < 0.07
        marking |= on_road & separator & (np.mod(along, 12.0) < 4.0)
    color[marking] = 0.85
    stalls = on_parking & (np.mod(along, 2.6) < 0.12)
    color[stalls] = 0.8
    tiles = on_sidewalk & ((np.mod(lateral, 0.6) < 0.04) | (np.mod(along, 0.6) < 0.04))
    color[tiles] *= 0.75
    curb = on_sidewalk & (
        (np.abs(lateral - park_left) < 0.2) | (np.abs(lateral - park_right) < 0.2)
    )
    color[curb] = np.clip(color[curb] * 1.25, 0.0, 1.0)
    albedo[mask] = color

    # Ground normal (pointing up, −y); the ramp tilts it.
    flat_normal = np.array([0.0, -1.0, 0.0])
    ramp_normal = np.array([0.0, -1.0, -g.slope_grade])
    ramp_normal /= np.linalg.norm(ramp_normal)
    normals[mask] = np.where(on_slope[mask][:, None], ramp_normal, flat_normal)


def _shade_primitives(table: _PrimitiveTable, shown: np.ndarray, points: np.ndarray):
    """(albedo [N, 3], normal [N, 3]) of hits `points` [N, 3] on primitives `shown` [N].

    Vectorised over all object pixels at once (a loop over primitives cost a Python round of
    some fifty NumPy calls each).
    """
    half = table.halves[shown].astype(np.float32)
    offset = (points - table.centres[shown]).astype(np.float32)
    cos_yaw = table.cos_yaw[shown].astype(np.float32)
    sin_yaw = table.sin_yaw[shown].astype(np.float32)
    # Box frame (cylinders have yaw 0, so their box frame is the road frame shifted).
    local_x = offset[:, 0] * cos_yaw - offset[:, 2] * sin_yaw
    local_y = offset[:, 1]
    local_z = offset[:, 0] * sin_yaw + offset[:, 2] * cos_yaw
    local = np.stack([local_x, local_y, local_z], -1)
    is_box = table.is_box[shown]

    # Which surface was hit: a box's face = the axis where the point is nearest its half
    # extent; a cylinder's side or cap = the nearer of the two surfaces.
    axis = np.argmax(np.abs(local) / half, axis=-1)
    radial_distance = np.hypot(local_x, local_z)
    on_cap = ~is_box & (half[:, 1] - np.abs(local_y) < np.abs(radial_distance - half[:, 0]))
    axis[~is_box] = np.where(on_cap[~is_box], 1, 0)
    positive = np.take_along_axis(local, axis[:, None], -1)[:, 0] > 0
    normal = table.face_normals[shown, axis * 2 + positive]
    cylinder_side = ~is_box & ~on_cap
    if cylinder_side.any():
        radial = np.stack([local_x, np.zeros_like(local_x), local_z], -1)[cylinder_side]
        normal[cylinder_side] = radial / np.maximum(radial_distance[cylinder_side], 1e-6)[:, None]

    # Texture coordinates: `across` runs horizontally along the face, `rise` up from the bottom.
    across = np.where(axis == 0, local_z, local_x)
    across = np.where(cylinder_side, np.arctan2(local_z, local_x) * half[:, 0], across)
    rise = half[:, 1] - local_y
    fraction = rise / (2.0 * half[:, 1])
    side = axis != 1
    labels = table.labels[shown]
    color = table.colors[shown].copy()
    fine = noise(across, rise, 8.0)

    vehicle = np.isin(labels, (LABEL_CAR, LABEL_TRUCK, LABEL_BUS))
    window_low = np.where(labels == LABEL_BUS, 0.45, 0.6)
    car_window = vehicle & side & (fraction > window_low) & (fraction < 0.92)
    color[car_window] = [0.08, 0.1, 0.13]
    wheel = vehicle & side & (fraction < 0.28)
    color[wheel] *= 0.35

    building = labels == LABEL_BUILDING
    column = np.mod(across, 3.0)
    floor = np.mod(rise, 3.2)
    facade_window = building & side & (column > 0.8) & (column < 2.2)
    facade_window &= (floor > 1.0) & (floor < 2.4) & (rise > 2.5)
    color[facade_window] = color[facade_window] * 0.3 + np.array([0.05, 0.07, 0.1])
    color[building & ~side] = [0.35, 0.33, 0.32]

    vegetation = labels == LABEL_VEGETATION
    leafy = noise(across + local_y * 3.1, rise, 4.0)
    color[vegetation] *= (0.55 + 0.8 * leafy[vegetation])[:, None]

    person = labels == LABEL_PERSON
    color[person & (fraction < 0.5)] *= 0.45
    color[person & (fraction > 0.86)] = [0.8, 0.62, 0.5]

    slats = (labels == LABEL_FENCE) & (np.mod(across, 0.25) < 0.06)
    color[slats] *= 0.5
    lamp = (labels == LABEL_TRAFFIC_LIGHT) & side & (np.abs(np.mod(rise, 0.3) - 0.15) < 0.07)
    color[lamp] = [0.9, 0.7, 0.2]

    plain = ~vegetation & ~person & ~slats & ~lamp
    color[plain] *= (0.9 + 0.12 * fine[plain])[:, None]
    return np.clip(color, 0.0, 1.0), normal


def _ground_shadows(scene: Scene, table: _PrimitiveTable, points, ground_mask) -> np.ndarray:
    """[H, W] bool: ground pixels whose ray to the sun is blocked by a primitive.

    Computed on every second row and column (upsampled by repetition): shadows only shade the
    image, and this halves the frame time at 96 × 320.
    """
    height, width = scene.image_size
    step = 2 if min(height, width) >= 64 else 1
    coarse_points = points[::step, ::step]
    coarse_ground = ground_mask[::step, ::step]
    coarse = np.zeros(coarse_ground.shape, bool)
    sun = scene.sun_direction
    corners = _shadow_corners(table, sun)
    rects = _screen_rects(scene, corners)
    for primitive, rect in zip(scene.primitives, rects, strict=True):
        # Shadows of the far backdrop fall on ground it hides itself.
        if rect is None or rect[4] > _SHADOW_MAX_DISTANCE:
            continue
        row0, row1, col0, col1, _ = rect
        window = (
            slice(row0 // step, -(-row1 // step)),
            slice(col0 // step, -(-col1 // step)),
        )
        mask = coarse_ground[window] & ~coarse[window]
        if not mask.any():
            continue
        t = intersect_primitive(primitive, coarse_points[window][mask], sun)
        coarse[window][mask] = np.isfinite(t)
    if step == 1:
        return coarse & ground_mask
    full = np.repeat(np.repeat(coarse, step, 0), step, 1)[:height, :width]
    return full & ground_mask


_SHADOW_MAX_DISTANCE = 90.0


@functools.lru_cache(maxsize=8)
def _noise_field(height: int, width: int) -> np.ndarray:
    """[2H, 2W, 3] float32 Gaussian noise, σ = 0.012 (about 3 grey levels)."""
    generator = np.random.default_rng(7)
    return generator.normal(0.0, 0.012, (2 * height, 2 * width, 3)).astype(np.float32)


def _sensor_noise(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """[H, W, 3] sensor noise: a random window of a fixed noise field (drawing fresh Gaussians
    for every pixel took a tenth of the frame time)."""
    field = _noise_field(height, width)
    top, left = rng.integers(0, height), rng.integers(0, width)
    return field[top : top + height, left : left + width]


def _sky_color(scene: Scene, directions: np.ndarray) -> np.ndarray:
    """[N, 3] sky colour by elevation, with soft clouds."""
    elevation = -directions[:, 1] / np.linalg.norm(directions, axis=-1)
    blend = np.clip(elevation * 3.0, 0.0, 1.0)[:, None]
    color = scene.sky_horizon * (1.0 - blend) + scene.sky_zenith * blend
    azimuth = np.arctan2(directions[:, 0], directions[:, 2])
    clouds = noise(azimuth * 20.0, elevation * 40.0, 1.0)[:, None]
    return color + 0.12 * np.clip(clouds - 0.55, 0.0, None) * blend
