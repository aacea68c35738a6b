"""The JSON camera file for users' own cameras."""

import json
import math

import numpy as np
import pytest

from ed_jax import geometry as g
from tests.helpers import REPO_ROOT


def test_example_camera_file_reads():
    camera = g.read_camera_file(REPO_ROOT / "examples/camera.json")
    np.testing.assert_allclose(
        camera.K, [[721.5377, 0, 609.5593], [0, 721.5377, 172.854], [0, 0, 1]]
    )
    normal, offset = camera.plane()
    np.testing.assert_allclose(normal, [0, 1, 0], atol=1e-7)
    assert offset == pytest.approx(1.65)


def test_pitch_and_roll_in_degrees(tmp_path):
    data = dict(image_height=96, image_width=320, fx=186.0, fy=186.0, cx=159.5, cy=47.5)
    data.update(height=1.5, pitch_deg=2.0, roll_deg=-1.0)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(data))
    normal, offset = g.read_camera_file(path).plane()
    ref, _ = g.plane_from_height_pitch_roll(1.5, math.radians(2.0), math.radians(-1.0))
    np.testing.assert_allclose(normal, ref, atol=1e-7)


def test_extrinsics_replace_height(tmp_path):
    R = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # vehicle (x fwd, y left, z up) → camera
    data = dict(image_height=384, image_width=640, fx=500.0, fy=500.0, cx=320.0, cy=192.0)
    data["extrinsics"] = dict(rotation=R, translation=[0.0, 1.55, 0.0], world_normal=[0, 0, -1])
    camera = g.camera_from_dict(data)
    normal, offset = camera.plane()
    np.testing.assert_allclose(normal, [0, 1, 0], atol=1e-7)
    assert offset == pytest.approx(1.55)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"fx": -3.0}, r"fx must be > 0, got -3.0"),
        ({"height": -1.6}, r"camera height must be > 0, got -1.6"),
        ({"image_width": 0}, r"image_width must be a positive integer, got 0"),
        ({"cx": "x"}, r"cx must be a finite number, got 'x'"),
        ({"zoom": 2}, r"unknown keys \['zoom'\]"),
        (
            {
                "extrinsics": {
                    "rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]],
                    "translation": [0, 0, 0],
                }
            },
            "not a rotation",
        ),
    ],
)
def test_bad_camera_files_raise(tmp_path, change, message):
    data = dict(image_height=375, image_width=1242, fx=721.0, fy=721.0, cx=609.0, cy=172.0)
    data["height"] = 1.65
    data.update(change)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        g.read_camera_file(path)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ValueError, match="camera file not found"):
        g.read_camera_file(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        g.read_camera_file(bad)
