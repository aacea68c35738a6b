"""Reader for TRI's DGP SceneDataset layout (DDAD) using only the standard library and NumPy.

The ``dgp`` package on PyPI is an unrelated project, so the JSON is parsed here directly.
Layout (DGP v1, as shipped by DDAD)::

    <root>/ddad.json                      scene dataset: {"scene_splits": {"0": {"filenames"..}}}
    <root>/<scene>/scene_<sha>.json       samples (one per LiDAR sweep) and their datums
    <root>/<scene>/calibration/<sha>.json intrinsics + extrinsics (sensor → vehicle) per sensor
    <root>/<scene>/rgb/CAMERA_XX/<ts>.png images (the unit-test scene ships JPEG)
    <root>/<scene>/point_cloud/LIDAR/<ts>.npz  key "data": [N, 4] X, Y, Z, intensity

Frames: vehicle x forward, y left, z up (origin on the ground); camera optical frame
x right, y down, z forward; LiDAR frame = vehicle frame on DDAD. Poses follow
:mod:`data_pipelines.ddad.poses` (``pose``: sensor → world; ``extrinsics``: sensor → vehicle).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Mapping

import cv2
import numpy as np

from data_pipelines.ddad.poses import pose_from_json
from ed_jax.errors import InputError

#: DGP's ``DatasetSplit`` enum (dgp/proto/dataset.proto): JSON keys are these numbers.
SPLIT_IDS = {"train": "0", "val": "1", "test": "2", "train_overfit": "3"}


@dataclasses.dataclass(frozen=True)
class DgpDatum:
    """One sensor reading of a sample.

    Attributes:
      name: sensor name, e.g. "CAMERA_01" or "LIDAR".
      key: the datum's unique key in the scene JSON.
      kind: "image" or "point_cloud".
      filename: path relative to the scene directory (its extension is the file format).
      pose: [4, 4] float64 sensor → world at the reading's timestamp.
      timestamp: the datum's ``id.timestamp`` string (not a usable calendar date on DDAD).
      image_size: (height, width) for images, None for point clouds.
      point_format: column names of the point cloud (e.g. X, Y, Z, INTENSITY); () for images.
    """

    name: str
    key: str
    kind: str
    filename: str
    pose: np.ndarray
    timestamp: str
    image_size: tuple[int, int] | None = None
    point_format: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class DgpCalibration:
    """A scene calibration table.

    Attributes:
      intrinsics: sensor name → K [3, 3] float64 at full resolution (cameras only).
      extrinsics: sensor name → [4, 4] float64 sensor → vehicle.
    """

    intrinsics: dict[str, np.ndarray]
    extrinsics: dict[str, np.ndarray]

    def camera_height(self, camera: str) -> float:
        """Height of a camera above the road (m): z of its translation in the vehicle frame."""
        return float(self.extrinsics[camera][2, 3])


@dataclasses.dataclass(frozen=True)
class DgpSample:
    """One synchronised sample: a LiDAR sweep and the camera images nearest to it.

    Attributes:
      index: position of the sample in the scene (0-based).
      calibration_key: key of the calibration table in the scene's ``calibration/`` folder.
      datums: sensor name → datum.
    """

    index: int
    calibration_key: str
    datums: dict[str, DgpDatum]


@dataclasses.dataclass(frozen=True)
class DgpScene:
    """A parsed ``scene_<sha>.json`` with its calibration tables.

    Attributes:
      directory: the scene's folder (datum filenames are relative to it).
      name: the folder name (e.g. "000150" on DDAD).
      samples: samples in file order.
      calibrations: calibration key → table.
    """

    directory: pathlib.Path
    name: str
    samples: list[DgpSample]
    calibrations: dict[str, DgpCalibration]

    def path(self, datum: DgpDatum) -> pathlib.Path:
        """Absolute path of a datum's file."""
        return self.directory / datum.filename

    def calibration(self, sample: DgpSample) -> DgpCalibration:
        """The calibration table of a sample."""
        return self.calibrations[sample.calibration_key]


def contained_path(root: pathlib.Path, relative: str, *, source: pathlib.Path) -> pathlib.Path:
    """``root / relative``, refused unless it lies inside ``root``.

    A downloaded data set names its own files; one that names ``../../etc/passwd`` or an
    absolute path must not make the reader open files outside the data root.

    Args:
      root: the folder the names are relative to.
      relative: a file name from the data set's JSON.
      source: the JSON file that holds the name (for the message).

    Raises:
      InputError: the name is absolute or climbs out of ``root``.
    """
    if not isinstance(relative, str) or not relative:
        raise InputError(f"{source}: file name must be a non-empty string, got {relative!r}")
    # Judged on the name alone (not through symbolic links): a manual-download folder whose
    # scene folders are links to where the data lies is the user's own arrangement.
    normalised = os.path.normpath(relative)
    if os.path.isabs(normalised) or normalised == ".." or normalised.startswith("../"):
        raise InputError(
            f"{source}: file name {relative!r} points outside the data folder {str(root)!r}"
        )
    return root / relative


def _read_json(path: pathlib.Path) -> dict:
    try:
        with open(path, encoding="utf-8") as stream:
            return json.load(stream)
    except FileNotFoundError as error:
        raise InputError(f"path does not exist: {path}") from error
    except json.JSONDecodeError as error:
        raise InputError(f"path is not valid JSON: {path} ({error})") from error


def read_scene_dataset(path) -> dict[str, list[pathlib.Path]]:
    """Scene JSON paths of each split of a scene dataset JSON (e.g. ``ddad.json``).

    Args:
      path: the scene dataset JSON.

    Returns:
      split name ("train", "val", "test", "train_overfit", or the raw key when unknown) →
      absolute scene JSON paths in file order.

    Raises:
      ValueError: if the file is missing, not JSON, or has no ``scene_splits``.
    """
    path = pathlib.Path(path)
    content = _read_json(path)
    splits = content.get("scene_splits")
    if not isinstance(splits, Mapping):
        raise InputError(f"path has no 'scene_splits' object (not a DGP scene dataset): {path}")
    names = {number: name for name, number in SPLIT_IDS.items()}
    return {
        names.get(str(key), str(key)): [
            contained_path(path.parent, name, source=path) for name in value.get("filenames", [])
        ]
        for key, value in splits.items()
    }


def _parse_calibration(content: Mapping) -> DgpCalibration:
    names = content["names"]
    intrinsics, extrinsics = {}, {}
    for name, intrinsic, extrinsic in zip(
        names, content["intrinsics"], content["extrinsics"], strict=True
    ):
        extrinsics[name] = pose_from_json(extrinsic)
        fx, fy = float(intrinsic.get("fx", 0.0)), float(intrinsic.get("fy", 0.0))
        # Non-camera sensors (the LiDAR) carry all-zero intrinsics.
        if fx > 0 and fy > 0:
            K = np.eye(3)
            K[0, 0], K[1, 1] = fx, fy
            K[0, 1] = float(intrinsic.get("skew", 0.0))
            K[0, 2], K[1, 2] = float(intrinsic.get("cx", 0.0)), float(intrinsic.get("cy", 0.0))
            intrinsics[name] = K
    return DgpCalibration(intrinsics=intrinsics, extrinsics=extrinsics)


def _parse_datum(entry: Mapping, scene_json: pathlib.Path) -> DgpDatum:
    (kind, body), *_ = entry["datum"].items()
    if kind not in ("image", "point_cloud"):
        raise InputError(f"datum kind must be 'image' or 'point_cloud', got {kind!r}")
    size = (int(body["height"]), int(body["width"])) if kind == "image" else None
    return DgpDatum(
        name=entry["id"]["name"],
        key=entry["key"],
        kind=kind,
        # Checked here, so a scene that names files outside its folder fails when it is read.
        filename=contained_path(scene_json.parent, body["filename"], source=scene_json)
        .relative_to(scene_json.parent)
        .as_posix(),
        pose=pose_from_json(body["pose"]),
        timestamp=str(entry["id"].get("timestamp", "")),
        image_size=size,
        point_format=tuple(body.get("point_format", ())),
    )


def read_scene(path) -> DgpScene:
    """Parses a ``scene_<sha>.json`` and the calibration tables its samples refer to.

    Args:
      path: the scene JSON (its folder holds ``calibration/`` and the datum files).

    Returns:
      The scene.

    Raises:
      ValueError: if a file is missing or malformed, or a sample names an unknown datum.
    """
    path = pathlib.Path(path)
    content = _read_json(path)
    try:
        datums = {entry["key"]: _parse_datum(entry, path) for entry in content["data"]}
        samples, calibrations = [], {}
        for index, sample in enumerate(content["samples"]):
            key = sample["calibration_key"]
            if key not in calibrations:
                table = _read_json(
                    contained_path(path.parent / "calibration", f"{key}.json", source=path)
                )
                calibrations[key] = _parse_calibration(table)
            members = {datums[k].name: datums[k] for k in sample["datum_keys"]}
            samples.append(DgpSample(index=index, calibration_key=key, datums=members))
    except KeyError as error:
        raise InputError(f"scene JSON {path} lacks field or datum {error}") from error
    return DgpScene(
        directory=path.parent, name=path.parent.name, samples=samples, calibrations=calibrations
    )


def load_point_cloud(path) -> np.ndarray:
    """LiDAR sweep of a DGP ``.npz`` (key ``data``), without unpickling. [N, C] float64."""
    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(f"path does not exist: {path}")
    with np.load(path, allow_pickle=False) as archive:
        if "data" not in archive:
            raise InputError(f"point cloud file {path} has no 'data' array: {list(archive)}")
        points = np.asarray(archive["data"], np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise InputError(f"point cloud in {path} must have shape [N, >=3], got {points.shape}")
    return points


def load_image(path) -> np.ndarray:
    """RGB image of any format OpenCV reads (DDAD: PNG; the test scene: JPEG). [H, W, 3] uint8."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"path is not a readable image: {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
