"""Exact ray casting of a synthetic road scene: RGB, z-depth, labels, instances, sparse LiDAR.

Every pixel's ray K⁻¹[u, v, 1] (through the pixel centre) is intersected with the ground and
with every primitive whose screen rectangle contains the pixel; the nearest hit wins. Depth is
the exact z-depth of that hit (no rasterisation error); only the RGB image is approximate
(procedural textures, Lambert shading, cast shadows on the ground, haze and sensor noise).

Speed: primitives are tested only inside the bounding rectangle of their projection, front to
back with an early depth test, in numba loops (`ray_casting`, `synthetic_shading`); the cost is
about (pixels + area of the projected objects), not pixels × objects.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from data_pipelines.synthetic import ray_casting, shading
from data_pipelines.synthetic.scene import Scene

# Owner codes of pixels that show no primitive.
OWNER_GROUND = -1
OWNER_SKY = -2

# Rays that would meet the ground farther than this are shown as sky (only possible where the
# backdrop leaves a gap, which `sample_scene` avoids).
FAR_CLIP = 1000.0

# Primitives farther than this cast no shadow: the far backdrop's shadows fall on ground it
# hides itself.
SHADOW_MAX_DISTANCE = 90.0

# A fixed table of uniform noise for the procedural textures (value noise, nearest lookup).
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
      band: [H, W] int8 part of the ground shown (`ray_casting.BAND_*`), -1 off the ground.
    """

    image: np.ndarray
    depth: np.ndarray
    sparse_depth: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    owner: np.ndarray
    band: np.ndarray


@functools.lru_cache(maxsize=16)
def _camera_rays(K_bytes: bytes, height: int, width: int) -> np.ndarray:
    """[H, W, 3] float64 camera-frame rays K⁻¹[u, v, 1] (z = 1) through the pixel centres."""
    K = np.frombuffer(K_bytes, np.float64).reshape(3, 3)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    pixels = np.stack([u, v, np.ones_like(u)], -1)
    rays = pixels @ np.linalg.inv(K).T
    rays[..., 2] = 1.0  # exactly, so that a ray's parameter t is its z-depth
    return rays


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


def _rotate_rays(camera_rays: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """[H, W, 3] road-frame directions Rᵀ r of camera rays r = (x, y, 1).

    Written per component: `rays @ rotation` on an [N, 3] × [3, 3] product took 0.34 s at
    375 × 1242 here (a BLAS path that is poor for a 3-wide inner dimension), this 10 ms.
    """
    x, y = camera_rays[..., 0], camera_rays[..., 1]
    out = np.empty(camera_rays.shape)
    for j in range(3):
        out[..., j] = x * rotation[0, j] + y * rotation[1, j] + rotation[2, j]
    return out


def primitive_table(scene: Scene) -> np.ndarray:
    """float64 [P, ray_casting.PRIMITIVE_FIELDS] table of the scene's primitives."""
    table = np.zeros((len(scene.primitives), ray_casting.PRIMITIVE_FIELDS))
    for i, p in enumerate(scene.primitives):
        yaw = p.yaw if p.shape == "box" else 0.0
        table[i, ray_casting.SHAPE] = ray_casting.BOX if p.shape == "box" else ray_casting.CYLINDER
        table[i, ray_casting.CX : ray_casting.CZ + 1] = p.centre
        table[i, ray_casting.HX : ray_casting.HZ + 1] = p.half_size
        table[i, ray_casting.COS] = np.cos(yaw)
        table[i, ray_casting.SIN] = np.sin(yaw)
    return table


_CORNER_SIGNS = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, 8).T


def _box_corners(table: np.ndarray) -> np.ndarray:
    """[P, 8, 3] road-frame corners of every primitive's (yawed) bounding box."""
    half = table[:, ray_casting.HX : ray_casting.HZ + 1]
    local = _CORNER_SIGNS[None] * half[:, None]  # [P, 8, 3]
    cos_yaw = table[:, ray_casting.COS, None]
    sin_yaw = table[:, ray_casting.SIN, None]
    x = local[..., 0] * cos_yaw + local[..., 2] * sin_yaw
    z = -local[..., 0] * sin_yaw + local[..., 2] * cos_yaw
    centre = table[:, ray_casting.CX : ray_casting.CZ + 1]
    return np.stack([x, local[..., 1], z], -1) + centre[:, None]


def _shadow_corners(table: np.ndarray, sun: np.ndarray, ground_y: tuple) -> np.ndarray:
    """[P, 16, 3] corners bounding each primitive's shadow on ground between the heights
    ground_y = (highest, lowest) road-frame y: the primitive's column (radius `reach`) from its
    top down to the lowest ground, and the squares its top casts onto both levels (the shadow
    volume between them lies in the hull of these)."""
    half = table[:, ray_casting.HX : ray_casting.HZ + 1]
    centre = table[:, ray_casting.CX : ray_casting.CZ + 1]
    reach = np.hypot(half[:, 0], half[:, 2])[:, None, None]  # [P, 1, 1]
    top_y = centre[:, 1] - half[:, 1]
    offsets = np.array([[-1.0, 0.0, -1.0], [-1.0, 0.0, 1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0]])
    offsets = offsets[None] * reach  # [P, 4, 3]
    upper = np.maximum(ground_y[0], top_y)  # shadows fall only below the primitive's top
    lower = np.maximum(ground_y[1], top_y)
    flat = np.array([1.0, 0.0, 1.0])
    squares = []
    for level in (upper, lower):
        # The top moved along the sun ray down to y = level (level >= top_y, sun_y < 0).
        along_sun = (top_y - level) / sun[1]
        for point in (centre * flat, centre * flat - along_sun[:, None] * sun * flat):
            point[:, 1] = level
            squares.append(point[:, None] + offsets)
    return np.concatenate(squares, 1)


def _screen_rects(scene: Scene, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rects [P, 5] float64 (row0, row1, col0, col1, z_min), visible [P] bool) of corners
    [P, N, 3]: the screen rectangle bounding their projection, and the smallest camera z
    (0 when they straddle the camera plane, whose projection is unbounded: whole image)."""
    height, width = scene.image_size
    points = (corners - scene.camera_position) @ scene.rotation.T  # [P, N, 3]
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (scene.K[0, 0] * points[..., 0] + scene.K[0, 1] * points[..., 1]) / z + scene.K[0, 2]
        v = scene.K[1, 1] * points[..., 1] / z + scene.K[1, 2]
    rects = np.stack(
        [
            np.clip(np.floor(v.min(-1)), 0, height),
            np.clip(np.ceil(v.max(-1)) + 1, 0, height),
            np.clip(np.floor(u.min(-1)), 0, width),
            np.clip(np.ceil(u.max(-1)) + 1, 0, width),
            z.min(-1),
        ],
        -1,
    )
    behind = np.all(z <= 1e-3, -1)
    straddles = ~behind & (rects[:, 4] <= 1e-2)
    rects[straddles] = (0, height, 0, width, 0.0)
    visible = ~behind & (rects[:, 0] < rects[:, 1]) & (rects[:, 2] < rects[:, 3])
    return rects, visible


def surface_vector(ground) -> np.ndarray:
    """float64 [ray_casting.SURFACE_FIELDS] of a `scene.GroundLayout` (the ground's shape)."""
    vector = np.zeros(ray_casting.SURFACE_FIELDS)
    vector[ray_casting.S_COS] = np.cos(ground.road_yaw)
    vector[ray_casting.S_SIN] = np.sin(ground.road_yaw)
    vector[ray_casting.S_KERB_L], vector[ray_casting.S_OUTER_L] = ground.side_edges(-1)
    vector[ray_casting.S_KERB_R], vector[ray_casting.S_OUTER_R] = ground.side_edges(1)
    vector[ray_casting.S_CAMBER] = ground.camber_coefficient
    vector[ray_casting.S_KERB_H] = ground.kerb_height
    vector[ray_casting.S_TERRAIN_GRADE] = ground.terrain_grade
    vector[ray_casting.S_TERRAIN_RISE] = ground.terrain_rise
    vector[ray_casting.S_CURVE_START] = ground.curve_start
    vector[ray_casting.S_CURVE_LENGTH] = ground.curve_length
    vector[ray_casting.S_CURVE_GRADE] = ground.curve_grade
    return vector


def _ground_vector(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    g = scene.ground
    vector = np.zeros(shading.GROUND_FIELDS)
    vector[shading.G_COS] = np.cos(g.road_yaw)
    vector[shading.G_SIN] = np.sin(g.road_yaw)
    vector[shading.G_LEFT] = g.road_left
    vector[shading.G_RIGHT] = g.road_right
    vector[shading.G_LANE] = g.lane_width
    vector[shading.G_LANES] = round((g.road_right - g.road_left) / g.lane_width)
    vector[shading.G_PARK_SIDE] = g.parking_side
    vector[shading.G_PARK_W] = g.parking_width
    vector[shading.G_WALK_W] = g.sidewalk_width
    colors = np.stack([g.road_color, g.sidewalk_color, g.terrain_color]).astype(np.float64)
    return vector, colors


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
    directions = _rotate_rays(camera_rays, scene.rotation)
    origin = scene.camera_position
    table = primitive_table(scene)
    primitives = scene.primitives
    ground = scene.ground

    rects, visible = _screen_rects(scene, _box_corners(table))
    order = np.nonzero(visible)[0]
    order = order[np.argsort(rects[order, 4], kind="stable")]  # front to back
    surface = surface_vector(ground)
    depth, owner, band = ray_casting.cast_primary(
        directions, origin, table, rects, order, surface, FAR_CLIP
    )
    sky = owner == OWNER_SKY
    points = origin + np.where(sky, 0.0, depth)[..., None] * directions

    sun = scene.sun_direction
    low, high = ground.elevation_bounds()
    shadow_corners = _shadow_corners(table, sun, (-high, -low))
    shadow_rects, shadow_visible = _screen_rects(scene, shadow_corners)
    casters = np.nonzero(shadow_visible & (shadow_rects[:, 4] <= SHADOW_MAX_DISTANCE))[0]
    shadow = ray_casting.cast_shadows(points, owner, sun, table, shadow_rects, casters)

    ground_vector, ground_colors = _ground_vector(scene)
    image, labels, instances = shading.shade(
        depth,
        owner,
        band,
        shadow,
        directions,
        origin,
        table,
        np.array([p.label for p in primitives], np.uint8),
        np.array([p.instance for p in primitives], np.int32),
        np.array([p.color for p in primitives], np.float64).reshape(-1, 3),
        ground_vector,
        surface,
        ground_colors,
        sun,
        float(scene.ambient),
        scene.sky_horizon.astype(np.float64),
        scene.sky_zenith.astype(np.float64),
        _NOISE,
        _sensor_noise(rng, height, width),
    )

    z_depth = np.where(sky, 0.0, depth).astype(np.float32)
    sparse = np.zeros_like(z_depth)
    rows, cols, ray_length = _lidar_pixels(K_bytes, height, width, lidar_beams)
    keep = rng.random(rows.shape) >= lidar_dropout
    rows, cols, ray_length = rows[keep], cols[keep], ray_length[keep]
    sample = z_depth[rows, cols]
    returned = (sample > 0) & (sample * ray_length <= lidar_max_range)
    sparse[rows[returned], cols[returned]] = sample[returned]
    return RenderedScene(image, z_depth, sparse, labels, instances, owner, band)
