"""Random road scenes (camera, ground layout, objects, light) for the synthetic dataset.

A scene is described in the *road frame*: x right, y down, z forward, metres; y = 0 is the
road's tangent plane under the camera, which sits at (0, −height, 0). The road runs along the
direction (sin road_yaw, 0, cos road_yaw); a point's lateral coordinate is s = x·cos − z·sin and
its along-road coordinate a = x·sin + z·cos.

The ground is only nearly that plane: its elevation (metres up, y = −e) is
e(s, a) = C(s) + V(a) (`GroundLayout.elevation`), with
  C: on the carriageway (road and parking) the camber −q·s², q = camber / (2 · half road width)
     (a parabolic crown whose cross slope at the road's edges is `camber`, seen from the tangent
     plane under the camera); sidewalks flat, a kerb height above the carriageway's edge (a
     vertical kerb face at the edge); terrain rising from the sidewalk's outer edge with
     `terrain_grade` until it is `terrain_rise` higher, then flat;
  V: level up to `curve_start` metres ahead, then a parabolic vertical curve of
     `curve_length` metres to the grade `curve_grade` (a sag when > 0, a crest when < 0),
     then that grade.
Both are 0 with zero slope at the camera, so `Scene.plane_normal/offset` (the tangent plane) is
what a LiDAR fit of the road near the car gives, while the far road and the sidewalks depart
from it. The camera rotation (pitch, roll) follows
`ed_jax.geometry.plane_from_height_pitch_roll`: X_cam = R (X_road − C) with
R = R_z(roll) R_x(pitch), so the ground plane in the camera frame is n = R (0, 1, 0) and
offset = height.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.intrinsics import resize_intrinsics

# Cityscapes label ids (the `labelIds` of cityscapesScripts).
LABEL_GROUND = 6
LABEL_ROAD = 7
LABEL_SIDEWALK = 8
LABEL_PARKING = 9
LABEL_BUILDING = 11
LABEL_WALL = 12
LABEL_FENCE = 13
LABEL_POLE = 17
LABEL_TRAFFIC_LIGHT = 19
LABEL_TRAFFIC_SIGN = 20
LABEL_VEGETATION = 21
LABEL_TERRAIN = 22
LABEL_SKY = 23
LABEL_PERSON = 24
LABEL_CAR = 26
LABEL_TRUCK = 27
LABEL_BUS = 28

# Classes with instances in Cityscapes; their pixels get instance id label * 1000 + k.
THING_LABELS = frozenset({24, 25, 26, 27, 28, 29, 30, 31, 32, 33})

# KITTI raw 2011_09_26 P_rect_02 intrinsics at the full 375 x 1242 resolution.
KITTI_IMAGE_SIZE = (375, 1242)
KITTI_FX = 721.5377
KITTI_FY = 721.5377
KITTI_CX = 609.5593
KITTI_CY = 172.854

ValueRange = tuple[float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """What a split's scenes look like.

    Attributes:
      image_size: (H, W) pixels; the camera is the KITTI one resized to it.
      camera_height_ranges: metres; the height is drawn uniformly from the union of the ranges
        (weighted by their lengths).
      camera_pitch_ranges_deg: degrees, > 0 looks down; drawn like the height.
      camera_roll_ranges_deg: degrees; drawn like the height.
      kerb_probability: chance that the sidewalks are raised (else flush with the road).
      kerb_height_range: metres, the kerb's step when raised.
      camber_probability: chance that the road has a camber (else it is flat across).
      camber_range: cross slope at the road's edges (rise / run) when cambered.
      grade_change_probability: chance of a vertical curve ahead (else the road stays level).
      curve_start_range: metres ahead where the vertical curve begins.
      curve_length_range: metres, length of the vertical curve (> 0).
      max_grade: largest |grade| after the curve; |grade| is drawn from [max_grade / 4,
        max_grade] with a random sign (crest or sag).
      terrain_rise_probability: chance that the terrain beside the sidewalks rises.
      terrain_grade_range: rise / run of the rising terrain.
      terrain_rise_range: metres, how much higher the terrain gets before it levels off.
      lidar_beams: scan lines of the simulated LiDAR (HDL-64E like, +2° to −24.8°).
      lidar_dropout: fraction of LiDAR returns removed at random.
      lidar_max_range: metres; farther returns are dropped.
      max_cars: cars, trucks and buses ahead, at most.
      max_people: pedestrians on the sidewalks, at most.
    """

    image_size: tuple[int, int] = (96, 320)
    # The spread of the cameras fitted to LiDAR on real KITTI frames (KITTI_CAMERA_RANGES of
    # data_pipelines/synthetic/prior_camera.py, which gives the command and the fitted values).
    camera_height_ranges: tuple[ValueRange, ...] = ((1.58, 1.74),)
    camera_pitch_ranges_deg: tuple[ValueRange, ...] = ((-1.41, 1.09),)
    camera_roll_ranges_deg: tuple[ValueRange, ...] = ((-1.48, -0.12),)
    kerb_probability: float = 0.85
    kerb_height_range: ValueRange = (0.10, 0.15)
    camber_probability: float = 0.85
    camber_range: ValueRange = (0.01, 0.03)
    grade_change_probability: float = 0.75
    curve_start_range: ValueRange = (10.0, 35.0)
    curve_length_range: ValueRange = (20.0, 80.0)
    max_grade: float = 0.06
    terrain_rise_probability: float = 0.6
    terrain_grade_range: ValueRange = (0.02, 0.1)
    terrain_rise_range: ValueRange = (0.1, 0.8)
    lidar_beams: int = 64
    lidar_dropout: float = 0.1
    lidar_max_range: float = 120.0
    max_cars: int = 8
    max_people: int = 5

    def __post_init__(self):
        height, width = self.image_size
        if int(height) != height or int(width) != width or height < 8 or width < 8:
            raise InputError(f"image_size must be two integers >= 8, got {self.image_size}")
        for name in ("camera_height_ranges", "camera_pitch_ranges_deg", "camera_roll_ranges_deg"):
            ranges = getattr(self, name)
            if not ranges or any(len(r) != 2 or not r[0] <= r[1] for r in ranges):
                raise InputError(f"{name} must be non-empty (low, high) pairs, got {ranges}")
        if min(low for low, _ in self.camera_height_ranges) <= 0:
            raise InputError(f"camera_height_ranges must be > 0 m, got {self.camera_height_ranges}")
        for name in (
            "kerb_probability",
            "camber_probability",
            "grade_change_probability",
            "terrain_rise_probability",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise InputError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in (
            "kerb_height_range",
            "camber_range",
            "curve_start_range",
            "curve_length_range",
            "terrain_grade_range",
            "terrain_rise_range",
        ):
            low_high = getattr(self, name)
            if len(low_high) != 2 or not 0.0 <= low_high[0] <= low_high[1]:
                raise InputError(f"{name} must be a (low, high) pair with 0 <= low <= high, got"
                                 f" {low_high}")  # fmt: skip
        if self.curve_length_range[0] <= 0:
            raise InputError(f"curve_length_range must be > 0 m, got {self.curve_length_range}")
        if not 0.0 <= self.max_grade < 0.3:
            raise InputError(f"max_grade must be in [0, 0.3), got {self.max_grade}")
        if not 0.0 <= self.lidar_dropout < 1.0:
            raise InputError(f"lidar_dropout must be in [0, 1), got {self.lidar_dropout}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SplitSpec:
    """A split: its seed stream and its scene distribution."""

    seed_offset: int
    config_overrides: dict


# `test_shifted` puts every camera outside the training ranges in both height and pitch, to
# measure how a model that relies on the camera generalises (the paper's robustness question).
SPLITS = {
    "train": SplitSpec(seed_offset=0, config_overrides={}),
    "val": SplitSpec(seed_offset=1, config_overrides={}),
    "test": SplitSpec(seed_offset=2, config_overrides={}),
    "test_shifted": SplitSpec(
        seed_offset=3,
        config_overrides={
            "camera_height_ranges": ((1.0, 1.3), (2.0, 2.4)),
            "camera_pitch_ranges_deg": ((-5.0, -3.0), (3.0, 5.0)),
            "camera_roll_ranges_deg": ((-2.0, 2.0),),  # the roll of earlier versions
        },
    ),
}


def split_config(split: str, base: SceneConfig | None = None) -> SceneConfig:
    """The SceneConfig of `split` (train / val / test / test_shifted) built on `base`."""
    if split not in SPLITS:
        raise InputError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    base = base or SceneConfig()
    return dataclasses.replace(base, **SPLITS[split].config_overrides)


def split_seed(split: str, seed: int, index: int) -> np.random.SeedSequence:
    """Independent, reproducible random stream for example `index` of `split`."""
    if split not in SPLITS:
        raise InputError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    if index < 0:
        raise InputError(f"index must be >= 0, got {index}")
    return np.random.SeedSequence([int(seed), SPLITS[split].seed_offset, int(index)])


@dataclasses.dataclass(frozen=True)
class Primitive:
    """A box or a vertical cylinder of the scene (road frame).

    Attributes:
      shape: "box" or "cylinder".
      label: Cityscapes label id.
      instance: instance id (label * 1000 + k for thing classes, else 0).
      centre: [3] centre of the volume, metres.
      half_size: [3] half extents (width, height, length); a cylinder has (r, half height, r).
      yaw: radians (boxes only; > 0 turns the length axis towards +x).
      color: [3] albedo in [0, 1].
    """

    shape: str
    label: int
    instance: int
    centre: np.ndarray
    half_size: np.ndarray
    yaw: float
    color: np.ndarray


@dataclasses.dataclass(frozen=True)
class GroundLayout:
    """Lateral bands of the ground (metres of s) and the shape of its surface (module doc).

    Attributes (beyond the bands): camber: cross slope at the road's edges; kerb_height:
    metres (0 = flush sidewalks); curve_start, curve_length: metres of a (curve_start = inf:
    no curve); curve_grade: the grade after the curve; terrain_grade: rise / run of the
    terrain beyond the sidewalks; terrain_rise: metres it rises before levelling off.
    """

    road_yaw: float
    road_left: float
    road_right: float
    lane_width: float
    parking_side: int  # −1 left, +1 right, 0 none
    parking_width: float
    sidewalk_width: float
    camber: float
    kerb_height: float
    curve_start: float
    curve_length: float
    curve_grade: float
    terrain_grade: float
    terrain_rise: float
    road_color: np.ndarray
    sidewalk_color: np.ndarray
    terrain_color: np.ndarray

    def side_edges(self, side: int) -> tuple[float, float]:
        """(kerb, outer sidewalk edge) lateral positions on `side` (−1 left, +1 right)."""
        edge = self.road_right if side > 0 else self.road_left
        if self.parking_side == side:
            edge += side * self.parking_width
        return edge, edge + side * self.sidewalk_width

    @property
    def camber_coefficient(self) -> float:
        """q of the carriageway's elevation −q·s² (metres⁻¹)."""
        return self.camber / (self.road_right - self.road_left)

    def lateral_elevation(self, s) -> np.ndarray:
        """C(s): the lateral profile, metres up (module doc); s in metres, any shape."""
        s = np.asarray(s, np.float64)
        q = self.camber_coefficient
        out = -q * s * s
        for side in (-1, 1):
            kerb, outer = self.side_edges(side)
            beyond = side * (s - kerb) > 0
            top = -q * kerb * kerb + self.kerb_height
            away = np.maximum(side * (s - outer), 0.0)
            rise = np.minimum(self.terrain_grade * away, self.terrain_rise)
            out = np.where(beyond, top + rise, out)
        return out

    def along_elevation(self, a) -> np.ndarray:
        """V(a): the along-road profile, metres up (module doc); a in metres, any shape."""
        a = np.asarray(a, np.float64)
        if self.curve_grade == 0.0 or not math.isfinite(self.curve_start):
            return np.zeros_like(a)
        into = np.clip(a - self.curve_start, 0.0, self.curve_length)
        after = np.maximum(a - self.curve_start - self.curve_length, 0.0)
        return self.curve_grade * (into * into / (2.0 * self.curve_length) + after)

    def elevation(self, s, a) -> np.ndarray:
        """e(s, a) = C(s) + V(a), metres up (the road frame's y of the ground is −e)."""
        return self.lateral_elevation(s) + self.along_elevation(a)

    @functools.cached_property
    def _lateral_constants(self):
        return self.camber_coefficient, self.side_edges(-1), self.side_edges(1)

    def elevation_at(self, s: float, a: float) -> float:
        """`elevation` of one point in plain floats (placing primitives calls it ~200 times a
        scene, where NumPy's per-call overhead tripled the scene sampling time)."""
        q, (kerb_l, outer_l), (kerb_r, outer_r) = self._lateral_constants
        if s > kerb_r:
            rise = min(self.terrain_grade * max(s - outer_r, 0.0), self.terrain_rise)
            lateral = -q * kerb_r * kerb_r + self.kerb_height + rise
        elif s < kerb_l:
            rise = min(self.terrain_grade * max(outer_l - s, 0.0), self.terrain_rise)
            lateral = -q * kerb_l * kerb_l + self.kerb_height + rise
        else:
            lateral = -q * s * s
        along = 0.0
        if self.curve_grade != 0.0 and math.isfinite(self.curve_start):
            into = min(max(a - self.curve_start, 0.0), self.curve_length)
            after = max(a - self.curve_start - self.curve_length, 0.0)
            along = self.curve_grade * (into * into / (2.0 * self.curve_length) + after)
        return lateral + along

    def lowest_elevation(self, s_range: ValueRange, a_range: ValueRange) -> float:
        """The exact minimum of e over the rectangle s_range × a_range (metres).

        V is monotone and C, going out from the camera, falls (camber), steps up (kerb), then
        only rises, so the minimum lies at the rectangle's ends or just inside a kerb.
        """
        s_lo, s_hi = s_range
        a_lo, a_hi = a_range
        q = self.camber_coefficient
        lateral = min(self.elevation_at(s_lo, 0.0), self.elevation_at(s_hi, 0.0))
        for side in (-1, 1):
            kerb, _ = self.side_edges(side)
            if s_lo <= kerb <= s_hi:
                lateral = min(lateral, -q * kerb * kerb)
        along = min(self.elevation_at(0.0, a_lo), self.elevation_at(0.0, a_hi))
        return lateral + along

    def elevation_bounds(self) -> tuple[float, float]:
        """(lowest, highest) elevation of the ground where it can be seen (|s| <= 300 m,
        −50 <= a <= 250 m, behind the backdrop), metres."""
        s_range, a_range = (-300.0, 300.0), (-50.0, 250.0)
        edges = [self.side_edges(side)[0] for side in (-1, 1)]
        top = max(float(self.lateral_elevation(np.array(s_range)).max()), 0.0)
        along = self.along_elevation(np.array(a_range))
        high = top + float(along.max()) + max(self.kerb_height, 0.0)
        low = -self.camber_coefficient * max(e * e for e in edges) + float(along.min())
        return low, high


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything needed to render one example."""

    image_size: tuple[int, int]
    K: np.ndarray  # [3, 3] float64
    camera_height: float
    camera_pitch: float  # radians
    camera_roll: float  # radians
    rotation: np.ndarray  # [3, 3] road → camera
    ground: GroundLayout
    primitives: tuple[Primitive, ...]
    sun_direction: np.ndarray  # [3] unit, towards the sun (road frame, y < 0)
    ambient: float
    sky_horizon: np.ndarray
    sky_zenith: np.ndarray

    @property
    def camera_position(self) -> np.ndarray:
        return np.array([0.0, -self.camera_height, 0.0])

    @property
    def plane_normal(self) -> np.ndarray:
        """[3] unit ground normal in the camera frame (points from the camera to the ground)."""
        return self.rotation[:, 1].copy()

    @property
    def plane_offset(self) -> float:
        return self.camera_height


def kitti_intrinsics(image_size: tuple[int, int]) -> np.ndarray:
    """[3, 3] float64 KITTI image_02 intrinsics resized to `image_size` = (H, W).

    Computed in float64 (`resize_intrinsics` keeps a NumPy K's dtype), so that the ground
    truth stays exact.
    """
    K = np.array([[KITTI_FX, 0.0, KITTI_CX], [0.0, KITTI_FY, KITTI_CY], [0.0, 0.0, 1.0]])
    return resize_intrinsics(K, KITTI_IMAGE_SIZE, tuple(image_size))


def camera_rotation(pitch: float, roll: float) -> np.ndarray:
    """[3, 3] road → camera rotation R_z(roll) R_x(pitch) (radians; geometry's convention)."""
    cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    pitch_matrix = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    roll_matrix = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return roll_matrix @ pitch_matrix


def _uniform_from_ranges(rng: np.random.Generator, ranges) -> float:
    lengths = np.array([high - low for low, high in ranges], float)
    if lengths.sum() == 0:
        choice = int(rng.integers(len(ranges)))
    else:
        choice = int(rng.choice(len(ranges), p=lengths / lengths.sum()))
    low, high = ranges[choice]
    return float(rng.uniform(low, high))


# No primitive may stand within this distance (metres) of the camera's ground point: the
# camera would sit inside or on top of it.
_CAMERA_CLEARANCE = 1.0


class _Placer:
    """Turns road coordinates (lateral s, along a) into road-frame primitives."""

    def __init__(self, road_yaw: float, ground: GroundLayout):
        self.cos, self.sin = math.cos(road_yaw), math.sin(road_yaw)
        self.yaw = road_yaw
        self.ground = ground
        self.primitives: list[Primitive] = []
        self.counters: dict[int, int] = {}

    def ground_y(self, s: float, a: float) -> float:
        """Road-frame y of the ground at (s, a)."""
        return -self.ground.elevation_at(s, a)

    @staticmethod
    def _covers_camera(shape, centre, half, yaw, margin=_CAMERA_CLEARANCE) -> bool:
        """Whether the footprint (grown by `margin`) contains the camera's ground point."""
        dx, dz = -centre[0], -centre[2]
        if shape == "cylinder":
            return math.hypot(dx, dz) < half[0] + margin
        local_x = dx * math.cos(yaw) - dz * math.sin(yaw)
        local_z = dx * math.sin(yaw) + dz * math.cos(yaw)
        return abs(local_x) < half[0] + margin and abs(local_z) < half[2] + margin

    def add(self, shape, label, s, a, size, color, *, lift=0.0, yaw_jitter=0.0):
        """Adds a primitive standing on the ground at (s, a); size = (width, height, length)."""
        x = s * self.cos + a * self.sin
        z = -s * self.sin + a * self.cos
        width, height, length = size
        if lift < 0:
            # Sunk into the ground: stand on the lowest ground under the footprint, so that
            # no slope, camber or kerb leaves a gap under it.
            jitter = abs(yaw_jitter) if shape == "box" else 0.0
            half_s = 0.5 * (width * math.cos(jitter) + length * math.sin(jitter))
            half_a = 0.5 * (width * math.sin(jitter) + length * math.cos(jitter))
            lowest = self.ground.lowest_elevation(
                (s - half_s, s + half_s), (a - half_a, a + half_a)
            )
            base_y = -lowest - lift
        else:
            base_y = self.ground_y(s, a) - lift
        centre = np.array([x, base_y - height / 2.0, z])
        half = np.array([width / 2.0, height / 2.0, length / 2.0])
        yaw = self.yaw + yaw_jitter if shape == "box" else 0.0
        if self._covers_camera(shape, centre, half, yaw):
            return None
        instance = 0
        if label in THING_LABELS:
            instance = label * 1000 + self.counters.get(label, 0)
            self.counters[label] = self.counters.get(label, 0) + 1
        primitive = Primitive(shape, label, instance, centre, half, yaw, np.asarray(color, float))
        self.primitives.append(primitive)
        return primitive


_CAR_COLORS = np.array(
    [
        [0.75, 0.75, 0.78],
        [0.12, 0.12, 0.13],
        [0.55, 0.05, 0.05],
        [0.1, 0.2, 0.5],
        [0.9, 0.9, 0.88],
        [0.35, 0.36, 0.38],
        [0.2, 0.35, 0.2],
        [0.6, 0.5, 0.3],
    ]
)
_FACADE_COLORS = np.array(
    [[0.72, 0.66, 0.55], [0.55, 0.35, 0.28], [0.6, 0.6, 0.6], [0.8, 0.78, 0.7], [0.45, 0.42, 0.4]]
)


# Boxes are sunk into the ground (below its lowest point under them) so that the ground's
# relief never leaves a gap under them.
_SINK_SIDE = 1.0
_SINK_BACKDROP = 6.0

# Half the width of the camera's own vehicle plus a margin (m): nothing is placed inside
# the lateral corridor |s| < EGO_HALF_WIDTH closer than a car ahead in the camera's lane.
EGO_HALF_WIDTH = 1.2


def _jitter_color(rng, base, amount=0.06):
    return np.clip(base + rng.normal(0.0, amount, 3), 0.02, 0.98)


def sample_scene(rng: np.random.Generator, config: SceneConfig) -> Scene:
    """Draws one random scene.

    Args:
      rng: the example's generator (see `split_seed`).
      config: the split's scene distribution.

    Returns:
      A Scene; render it with `data_pipelines.synthetic.render.render_scene`.
    """
    height = _uniform_from_ranges(rng, config.camera_height_ranges)
    pitch = math.radians(_uniform_from_ranges(rng, config.camera_pitch_ranges_deg))
    roll = math.radians(_uniform_from_ranges(rng, config.camera_roll_ranges_deg))
    road_yaw = math.radians(rng.uniform(-8.0, 8.0))

    lane_width = rng.uniform(3.0, 3.8)
    n_lanes = int(rng.integers(1, 5))
    camera_lane = int(rng.integers(n_lanes))
    # The camera drives near the centre of its lane.
    road_left = -(camera_lane + 0.5) * lane_width + rng.normal(0.0, 0.2)
    road_right = road_left + n_lanes * lane_width
    # Every shape parameter is drawn, used or not, so that configs that differ only in the
    # probabilities give the same scenes otherwise.
    has_kerb = rng.random() < config.kerb_probability
    has_camber = rng.random() < config.camber_probability
    has_curve = rng.random() < config.grade_change_probability
    has_rise = rng.random() < config.terrain_rise_probability
    kerb_height = rng.uniform(*config.kerb_height_range)
    camber = rng.uniform(*config.camber_range)
    curve_start = rng.uniform(*config.curve_start_range)
    curve_length = rng.uniform(*config.curve_length_range)
    grade = rng.uniform(config.max_grade / 4.0, config.max_grade) * rng.choice([-1.0, 1.0])
    terrain_grade = rng.uniform(*config.terrain_grade_range)
    terrain_rise = rng.uniform(*config.terrain_rise_range)
    ground = GroundLayout(
        road_yaw=road_yaw,
        road_left=road_left,
        road_right=road_right,
        lane_width=lane_width,
        parking_side=int(rng.choice([-1, 0, 0, 1])),
        parking_width=rng.uniform(2.2, 2.6),
        sidewalk_width=rng.uniform(1.5, 4.0),
        camber=camber if has_camber else 0.0,
        kerb_height=kerb_height if has_kerb else 0.0,
        curve_start=curve_start if has_curve else math.inf,
        curve_length=curve_length,
        curve_grade=float(grade) if has_curve else 0.0,
        terrain_grade=terrain_grade if has_rise else 0.0,
        terrain_rise=terrain_rise if has_rise else 0.0,
        road_color=_jitter_color(rng, np.array([0.33, 0.33, 0.34]), 0.03),
        sidewalk_color=_jitter_color(rng, np.array([0.62, 0.6, 0.56]), 0.05),
        terrain_color=_jitter_color(rng, np.array([0.33, 0.42, 0.18]), 0.05),
    )
    placer = _Placer(road_yaw, ground)
    _place_sides(rng, placer, ground)
    _place_vehicles(rng, placer, ground, config)
    _place_people(rng, placer, ground, config)
    _place_backdrop(rng, placer)

    sun_elevation = math.radians(rng.uniform(25.0, 65.0))
    sun_azimuth = rng.uniform(-math.pi, math.pi)
    sun = np.array(
        [
            math.cos(sun_elevation) * math.sin(sun_azimuth),
            -math.sin(sun_elevation),
            math.cos(sun_elevation) * math.cos(sun_azimuth),
        ]
    )
    return Scene(
        image_size=tuple(int(v) for v in config.image_size),
        K=kitti_intrinsics(config.image_size),
        camera_height=height,
        camera_pitch=pitch,
        camera_roll=roll,
        rotation=camera_rotation(pitch, roll),
        ground=ground,
        primitives=tuple(placer.primitives),
        sun_direction=sun,
        ambient=rng.uniform(0.3, 0.5),
        sky_horizon=_jitter_color(rng, np.array([0.82, 0.86, 0.9]), 0.04),
        sky_zenith=_jitter_color(rng, np.array([0.35, 0.55, 0.85]), 0.06),
    )


def _side_edges(ground: GroundLayout, side: int) -> tuple[float, float]:
    """(road edge, outer sidewalk edge) lateral positions on `side` (−1 left, +1 right)."""
    return ground.side_edges(side)


def _place_sides(rng, placer: _Placer, ground: GroundLayout) -> None:
    """Buildings, walls, fences, trees and poles along both sides of the road."""
    for side in (-1, 1):
        curb, outer = _side_edges(ground, side)
        setback = rng.uniform(0.0, 6.0)
        line = outer + side * setback
        a = rng.uniform(-15.0, -5.0)
        has_buildings = rng.random() < 0.8
        while a < 95.0:
            length = rng.uniform(8.0, 30.0)
            if has_buildings and rng.random() < 0.8:
                depth = rng.uniform(8.0, 16.0)
                size = (depth, rng.uniform(6.0, 25.0) + _SINK_SIDE, length)
                color = _jitter_color(rng, _FACADE_COLORS[rng.integers(len(_FACADE_COLORS))])
                placer.add(
                    "box",
                    LABEL_BUILDING,
                    line + side * depth / 2,
                    a + length / 2,
                    size,
                    color,
                    lift=-_SINK_SIDE,
                )
            elif rng.random() < 0.5:
                label = LABEL_WALL if rng.random() < 0.5 else LABEL_FENCE
                thickness = 0.3 if label == LABEL_WALL else 0.1
                size = (thickness, rng.uniform(1.0, 2.2) + _SINK_SIDE, length)
                base = [0.6, 0.6, 0.58] if label == LABEL_WALL else [0.45, 0.35, 0.25]
                color = _jitter_color(rng, np.array(base))
                centre_s = line + side * thickness / 2
                placer.add("box", label, centre_s, a + length / 2, size, color, lift=-_SINK_SIDE)
            else:
                # A hedge: low vegetation box.
                size = (rng.uniform(1.0, 3.0), rng.uniform(1.0, 3.0) + _SINK_SIDE, length)
                color = _jitter_color(rng, np.array([0.2, 0.38, 0.12]))
                centre_s = line + side * size[0] / 2
                placer.add(
                    "box", LABEL_VEGETATION, centre_s, a + length / 2, size, color, lift=-_SINK_SIDE
                )
            a += length + rng.uniform(0.0, 8.0)

        a = rng.uniform(2.0, 15.0)
        while a < 70.0:
            s = outer - side * rng.uniform(0.3, 0.8)
            if rng.random() < 0.5:
                _add_tree(rng, placer, s, a)
            else:
                _add_pole(rng, placer, curb + side * 0.4, a)
            a += rng.uniform(6.0, 20.0)


def _add_tree(rng, placer: _Placer, s: float, a: float) -> None:
    trunk_radius = rng.uniform(0.12, 0.3)
    trunk_height = rng.uniform(2.0, 3.5)
    trunk_color = _jitter_color(rng, np.array([0.35, 0.25, 0.15]), 0.04)
    diameter = 2 * trunk_radius
    placer.add("cylinder", LABEL_VEGETATION, s, a, (diameter, trunk_height, diameter), trunk_color)
    crown_radius = rng.uniform(1.0, 2.5)
    crown_height = rng.uniform(2.0, 5.0)
    crown_color = _jitter_color(rng, np.array([0.18, 0.36, 0.1]), 0.05)
    crown_size = (2 * crown_radius, crown_height, 2 * crown_radius)
    lift = trunk_height - 0.3
    placer.add("cylinder", LABEL_VEGETATION, s, a, crown_size, crown_color, lift=lift)


def _add_pole(rng, placer: _Placer, s: float, a: float) -> None:
    radius = rng.uniform(0.06, 0.14)
    height = rng.uniform(3.0, 8.0)
    grey = _jitter_color(rng, np.array([0.5, 0.5, 0.52]), 0.05)
    placer.add("cylinder", LABEL_POLE, s, a, (2 * radius, height, 2 * radius), grey)
    kind = rng.random()
    if kind < 0.4:
        size = (rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9), 0.05)
        faces = np.array([[0.8, 0.1, 0.1], [0.1, 0.25, 0.7], [0.9, 0.8, 0.1], [0.9, 0.9, 0.9]])
        color = faces[rng.integers(len(faces))]
        lift = height - size[1] - 0.1
        placer.add("box", LABEL_TRAFFIC_SIGN, s, a - radius - 0.03, size, color, lift=lift)
    elif kind < 0.6:
        size = (0.35, 0.9, 0.35)
        lift = max(height - size[1], 2.0)
        placer.add(
            "box", LABEL_TRAFFIC_LIGHT, s, a - radius - 0.18, size, [0.1, 0.1, 0.1], lift=lift
        )


def _place_vehicles(rng, placer: _Placer, ground: GroundLayout, config: SceneConfig) -> None:
    """Cars, trucks and buses in the lanes ahead, and parked cars along the curbs."""
    n_lanes = round((ground.road_right - ground.road_left) / ground.lane_width)
    n_moving = int(rng.integers(0, config.max_cars + 1))
    lane_next_free = {lane: None for lane in range(n_lanes)}
    for _ in range(n_moving):
        lane = int(rng.integers(n_lanes))
        s = ground.road_left + (lane + 0.5) * ground.lane_width + rng.normal(0.0, 0.2)
        start = 7.0 if abs(s) < ground.lane_width / 2 else 3.0
        a = (lane_next_free[lane] or start) + rng.uniform(0.0, 20.0)
        if a > 70.0:
            continue
        kind = rng.random()
        if kind < 0.8:
            label, size = (
                LABEL_CAR,
                (rng.uniform(1.6, 1.9), rng.uniform(1.35, 1.6), rng.uniform(3.8, 4.8)),
            )
        elif kind < 0.93:
            label, size = (
                LABEL_TRUCK,
                (rng.uniform(2.3, 2.6), rng.uniform(2.8, 3.8), rng.uniform(6.0, 9.0)),
            )
        else:
            label, size = LABEL_BUS, (2.55, rng.uniform(3.0, 3.3), rng.uniform(10.0, 12.5))
        color = _jitter_color(rng, _CAR_COLORS[rng.integers(len(_CAR_COLORS))], 0.03)
        placer.add(
            "box", label, s, a + size[2] / 2, size, color, yaw_jitter=math.radians(rng.normal(0, 2))
        )
        lane_next_free[lane] = a + size[2] + 2.0
    for side in (-1, 1):
        if rng.random() < 0.5:
            continue
        curb = ground.road_right if side > 0 else ground.road_left
        width = rng.uniform(1.6, 1.9)
        if ground.parking_side == side:
            s = curb + side * ground.parking_width / 2
        else:
            s = curb - side * (width / 2 + 0.3)
        a = rng.uniform(-8.0, 10.0)
        if abs(s) - width / 2 < EGO_HALF_WIDTH:
            # Parked on the road in the camera's own lane: never beside or around the camera
            # (cars at ~1 m that cover half the image, or boxes that contain the camera);
            # the first one stands ahead, like a moving car in that lane.
            a = max(a, 7.0)
        while a < 60.0:
            if rng.random() < 0.7:
                size = (width, rng.uniform(1.35, 1.6), rng.uniform(3.8, 4.8))
                color = _jitter_color(rng, _CAR_COLORS[rng.integers(len(_CAR_COLORS))], 0.03)
                placer.add("box", LABEL_CAR, s, a + size[2] / 2, size, color)
            a += rng.uniform(5.5, 9.0)


def _place_people(rng, placer: _Placer, ground: GroundLayout, config: SceneConfig) -> None:
    for _ in range(int(rng.integers(0, config.max_people + 1))):
        side = int(rng.choice([-1, 1]))
        curb, outer = _side_edges(ground, side)
        s = curb + (outer - curb) * rng.uniform(0.2, 0.8)
        radius = rng.uniform(0.22, 0.32)
        size = (2 * radius, rng.uniform(1.5, 1.95), 2 * radius)
        color = _jitter_color(rng, rng.uniform(0.1, 0.8, 3), 0.0)
        placer.add("cylinder", LABEL_PERSON, s, rng.uniform(4.0, 40.0), size, color)


def _place_backdrop(rng, placer: _Placer) -> None:
    """A far row of buildings and woods that closes the view (no ground beyond the horizon)."""
    s = -260.0
    while s < 260.0:
        width = rng.uniform(15.0, 45.0)
        a = rng.uniform(95.0, 160.0)
        if rng.random() < 0.6:
            label = LABEL_BUILDING
            color = _jitter_color(rng, _FACADE_COLORS[rng.integers(len(_FACADE_COLORS))])
            height = rng.uniform(10.0, 35.0)
        else:
            label = LABEL_VEGETATION
            color = _jitter_color(rng, np.array([0.2, 0.34, 0.14]))
            height = rng.uniform(8.0, 20.0)
        # Every block reaches back to ~200 m and overlaps its neighbour by 1 m, so that no ray
        # slips between two blocks to the horizon; sunk 6 m below the lowest ground under it.
        depth = 200.0 - a + rng.uniform(0.0, 20.0)
        size = (width + 1.0, height + _SINK_BACKDROP, depth)
        placer.add("box", label, s + width / 2, a + depth / 2, size, color, lift=-_SINK_BACKDROP)
        s += width
