"""Frames of a user's footage: one image, a folder, a glob pattern or a video file.

`iter_frames(path)` yields `Frame(name, rgb, path)` in a stable order (sorted file names;
video frames in stream order, named ``000000``, ``000001``, ...). A frame that cannot be read
is yielded with ``rgb=None`` and the reason, so a caller reports it and goes on.
`kitti_calibration_for(path)` finds the KITTI calibration of an image in the raw or
object layout.
"""

from __future__ import annotations

import dataclasses
import functools
import glob
import pathlib
from collections.abc import Iterator

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.geometry.kitti_calibration import (
    KittiCalibration,
    read_kitti_object_calibration,
    read_kitti_raw_calibration,
)

#: File suffixes read as images, and as videos.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


@dataclasses.dataclass
class Frame:
    """One frame: its output name (a file stem or a video frame number), its pixels or why
    they could not be read, and the image file (None for video frames)."""

    name: str
    rgb: np.ndarray | None
    path: pathlib.Path | None = None
    error: str | None = None


def frame_files(path: str | pathlib.Path) -> list[pathlib.Path]:
    """The image files of ``path``: itself, the images in a folder, or a glob's matches."""
    text = str(path)
    candidate = pathlib.Path(text)
    if candidate.is_dir():
        files = [p for p in candidate.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
    elif candidate.is_file():
        files = [candidate]
    elif glob.has_magic(text):
        files = [pathlib.Path(p) for p in glob.glob(text, recursive=True)]
        files = [p for p in files if p.is_file()]
    else:
        raise InputError(f"--image {text!r} is neither a file, a folder nor a glob pattern")
    if not files:
        raise InputError(f"--image {text!r} holds no image files ({', '.join(IMAGE_SUFFIXES)})")
    return sorted(files)


def is_video(path: str | pathlib.Path) -> bool:
    return pathlib.Path(str(path)).suffix.lower() in VIDEO_SUFFIXES


def iter_frames(path: str | pathlib.Path) -> Iterator[Frame]:
    """Frames of an image, a folder of images, a glob pattern or a video file."""
    if is_video(path):
        yield from _video_frames(pathlib.Path(path))
        return
    files = frame_files(path)
    stems = [p.stem for p in files]
    # Distinct output names even when two folders of a glob hold the same file name.
    unique = len(set(stems)) == len(stems)
    for file in files:
        name = file.stem if unique else "_".join(file.with_suffix("").parts[-3:])
        bgr = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if bgr is None:
            yield Frame(name, None, file, f"{file} is not a readable image")
        else:
            yield Frame(name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), file)


def _video_frames(path: pathlib.Path) -> Iterator[Frame]:
    if not path.is_file():
        raise InputError(f"--image {str(path)!r}: no such video file")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"--image {str(path)!r} is not a video OpenCV can read")
    try:
        index = 0
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            yield Frame(f"{index:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            index += 1
    finally:
        capture.release()
    if index == 0:
        raise InputError(f"--image {str(path)!r}: the video holds no readable frame")


@functools.lru_cache(maxsize=16)
def _raw_calibration(date_dir: pathlib.Path) -> KittiCalibration:
    return read_kitti_raw_calibration(date_dir)


def kitti_calibration_for(image: str | pathlib.Path) -> KittiCalibration:
    """The calibration of a KITTI image: raw layout ``<date>/<drive>/image_02/data/x.png``
    (``<date>/calib_cam_to_cam.txt``) or object layout ``.../image_2/x.png``
    (``.../calib/x.txt``).

    Raises:
      InputError: no calibration found for ``image``.
    """
    image = pathlib.Path(image)
    for parent in image.parents:
        if (parent / "calib_cam_to_cam.txt").is_file():
            return _raw_calibration(parent)  # one date folder serves all its drives' frames
    object_calib = image.parent.parent / "calib" / f"{image.stem}.txt"
    if object_calib.is_file():
        return read_kitti_object_calibration(object_calib)
    raise InputError(
        f"no KITTI calibration found for {str(image)!r} (calib_cam_to_cam.txt above it, or "
        "../calib/<frame>.txt): pass --camera FILE"
    )
