"""A small JSON file describing a user's own camera.

Example (`examples/camera.json`)::

    {
      "image_height": 375, "image_width": 1242,
      "fx": 721.5377, "fy": 721.5377, "cx": 609.5593, "cy": 172.854,
      "height": 1.65, "pitch_deg": 0.0, "roll_deg": 0.0
    }

`height` is the camera's mounting height above the road in metres; pitch and roll
follow `plane_from_height_pitch_roll` (degrees here). Optionally `"extrinsics":
{"rotation": [[...], [...], [...]], "translation": [tx, ty, tz], "world_normal":
[0, 0, -1], "world_offset": 0}` (world → camera, ground n_w·X_w = h_w in the world
frame) replaces height/pitch/roll for the ground plane.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.ground_plane import plane_from_extrinsics, plane_from_height_pitch_roll
from ed_jax.geometry.intrinsics import make_intrinsics

_REQUIRED = ("image_height", "image_width", "fx", "fy", "cx", "cy")
_OPTIONAL = ("height", "pitch_deg", "roll_deg", "extrinsics")
_EXTRINSIC_KEYS = ("rotation", "translation", "world_normal", "world_offset")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CameraSpec:
    """A pinhole camera mounted above the ground.

    Attributes:
      image_height, image_width: pixels.
      fx, fy, cx, cy: intrinsics in pixels (integer pixel-centre convention).
      height: mounting height above the ground, metres (used when no extrinsics).
      pitch_deg, roll_deg: mounting angles, degrees.
      rotation, translation: optional world → camera extrinsics ([3, 3], [3]).
      world_normal, world_offset: the ground in the world frame when extrinsics are given.
    """

    image_height: int
    image_width: int
    fx: float
    fy: float
    cx: float
    cy: float
    height: float | None = None
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    rotation: tuple | None = None
    translation: tuple | None = None
    world_normal: tuple = (0.0, 1.0, 0.0)
    world_offset: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """[3, 3] float32 intrinsics."""
        return np.asarray(make_intrinsics(self.fx, self.fy, self.cx, self.cy))

    def plane(self) -> tuple[np.ndarray, float]:
        """Ground plane (normal [3], offset m) in the camera frame."""
        if self.rotation is not None:
            n, h = plane_from_extrinsics(
                self.rotation, self.translation, self.world_normal, self.world_offset
            )
        else:
            n, h = plane_from_height_pitch_roll(
                self.height, math.radians(self.pitch_deg), math.radians(self.roll_deg)
            )
        return np.asarray(n), float(h)


def read_camera_file(path) -> CameraSpec:
    """Reads and validates a camera JSON file (see the module docstring for the format)."""
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"camera file not found: {path}") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    return camera_from_dict(data, source=str(path))


def camera_from_dict(data: dict, source: str = "camera") -> CameraSpec:
    """Validates a camera dictionary; errors name the source, the key and the value."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a JSON object, got {type(data).__name__}")
    unknown = set(data) - set(_REQUIRED) - set(_OPTIONAL)
    if unknown:
        raise InputError(f"{source}: unknown keys {sorted(unknown)}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise InputError(f"{source}: missing keys {missing}")

    def number(key, positive=False):
        value = data[key]
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise InputError(f"{source}: {key} must be a finite number, got {value!r}")
        if positive and value <= 0:
            raise InputError(f"{source}: {key} must be > 0, got {value!r}")
        return float(value)

    for key in ("image_height", "image_width"):
        if not isinstance(data[key], int) or isinstance(data[key], bool) or data[key] <= 0:
            raise InputError(f"{source}: {key} must be a positive integer, got {data[key]!r}")
    fields = dict(
        image_height=data["image_height"],
        image_width=data["image_width"],
        fx=number("fx", positive=True),
        fy=number("fy", positive=True),
        cx=number("cx"),
        cy=number("cy"),
    )
    if "pitch_deg" in data:
        fields["pitch_deg"] = number("pitch_deg")
    if "roll_deg" in data:
        fields["roll_deg"] = number("roll_deg")
    if "extrinsics" in data:
        ext = data["extrinsics"]
        if not isinstance(ext, dict) or not {"rotation", "translation"} <= set(ext):
            raise InputError(f"{source}: extrinsics must hold 'rotation' and 'translation'")
        bad = set(ext) - set(_EXTRINSIC_KEYS)
        if bad:
            raise InputError(f"{source}: unknown extrinsics keys {sorted(bad)}")
        R = np.asarray(ext["rotation"], np.float64)
        T = np.asarray(ext["translation"], np.float64)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise InputError(
                f"{source}: extrinsics.rotation must be a finite 3x3, got {R.tolist()}"
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
            raise InputError(f"{source}: extrinsics.rotation is not a rotation: {R.tolist()}")
        if T.shape != (3,) or not np.all(np.isfinite(T)):
            raise InputError(
                f"{source}: extrinsics.translation must be 3 numbers, got {T.tolist()}"
            )
        fields["rotation"] = tuple(map(tuple, R.tolist()))
        fields["translation"] = tuple(T.tolist())
        fields["world_normal"] = tuple(ext.get("world_normal", (0.0, 1.0, 0.0)))
        fields["world_offset"] = float(ext.get("world_offset", 0.0))
    elif "height" not in data:
        raise InputError(f"{source}: give the mounting 'height' (metres) or 'extrinsics'")
    if "height" in data:
        fields["height"] = number("height")
        if fields["height"] <= 0:
            raise InputError(f"camera height must be > 0, got {data['height']!r} ({source})")
    return CameraSpec(**fields)
