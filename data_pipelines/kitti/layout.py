"""Where the files of a KITTI Eigen frame live in the manual-download folder.

Expected tree (what unzipping the official archives gives; `raw/` may also be the root itself):

    <root>/
      raw/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt      (<date>_calib.zip)
      raw/<date>/<drive>/image_02/data/<frame>.png                (<drive>.zip)
      raw/<date>/<drive>/velodyne_points/data/<frame>.bin         (optional, for projection)
      data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_02/<frame>.png
      labels/<date>/<drive>/image_02/data/<frame>.png             (optional: uint8 Cityscapes ids)
      captions/<date>/<drive>/image_02/data/<frame>.txt           (optional: one caption each)

The ground truth is also found without the train/val level, or next to the images
(`raw/<date>/<drive>/proj_depth/groundtruth/...`, the layout some repositories use), and the
projected raw scans of `data_depth_velodyne` (`.../proj_depth/velodyne_raw/...`) the same way.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import pathlib

from ed_jax.errors import InputError

SPLIT_FILES = {
    "train": "eigen_train_files_with_gt.txt",
    "test": "eigen_test_files_with_gt.txt",
}
ANNOTATED_DEPTH_URL = "https://s3.eu-central-1.amazonaws.com/avg-kitti/data_depth_annotated.zip"
ARCHIVES_FILE = "kitti_archives_to_download.txt"
DEPTH_SOURCES = ("auto", "annotated", "velodyne_raw", "velodyne_projected")


@dataclasses.dataclass(frozen=True)
class SplitEntry:
    """One line of an Eigen split file.

    Attributes:
      image: image path relative to the raw root, e.g.
        "2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png".
      groundtruth: ground-truth path relative to the annotated-depth root, or None.
      focal: focal length in pixels (as listed).
    """

    image: str
    groundtruth: str | None
    focal: float

    @property
    def date(self) -> str:
        return self.image.split("/")[0]

    @property
    def drive(self) -> str:
        return self.image.split("/")[1]

    @property
    def frame(self) -> str:
        return pathlib.PurePosixPath(self.image).stem


def packaged_split_file(split: str) -> pathlib.Path:
    """Path of the shipped Eigen list for `split` ("train" or "test")."""
    if split not in SPLIT_FILES:
        raise InputError(f"split must be one of {sorted(SPLIT_FILES)}, got {split!r}")
    return (
        pathlib.Path(str(importlib.resources.files("data_pipelines") / "splits"))
        / (SPLIT_FILES[split])
    )


def read_split_file(path) -> list[SplitEntry]:
    """Parses an Eigen split file (three fields a line; ground truth 'None' = no depth)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"split file {path} does not exist")
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 3:
            raise InputError(f"{path}:{number}: expected 3 fields, got {len(fields)}: {line!r}")
        image, groundtruth, focal = fields
        if image.count("/") != 4:
            raise InputError(
                f"{path}:{number}: image path must be <date>/<drive>/image_02/data/<frame>.png, "
                f"got {image!r}"
            )
        entries.append(
            SplitEntry(image, None if groundtruth == "None" else groundtruth, float(focal))
        )
    return entries


class KittiLayout:
    """Finds a frame's files under a manual-download root (see module doc)."""

    def __init__(self, root):
        self.root = pathlib.Path(root)
        if not self.root.is_dir():
            raise InputError(f"root {self.root} is not a directory")
        raw = self.root / "raw"
        self.raw = raw if raw.is_dir() else self.root
        self.annotated_roots = [
            self.root / "data_depth_annotated" / "train",
            self.root / "data_depth_annotated" / "val",
            self.root / "data_depth_annotated",
        ]
        self.velodyne_roots = [
            self.root / "data_depth_velodyne" / "train",
            self.root / "data_depth_velodyne" / "val",
            self.root / "data_depth_velodyne",
        ]

    def image(self, entry: SplitEntry) -> pathlib.Path:
        return self.raw / entry.image

    def calibration_dir(self, entry: SplitEntry) -> pathlib.Path:
        return self.raw / entry.date

    def annotated_depth(self, entry: SplitEntry) -> pathlib.Path | None:
        """The annotated ground-truth PNG, None if absent or not listed."""
        if entry.groundtruth is None:
            return None
        candidates = [r / entry.groundtruth for r in self.annotated_roots]
        candidates.append(self.raw / entry.date / entry.groundtruth)
        return _first_file(candidates)

    def velodyne_raw_depth(self, entry: SplitEntry) -> pathlib.Path | None:
        """The projected raw scan PNG (`proj_depth/velodyne_raw`), None if absent."""
        relative = f"{entry.drive}/proj_depth/velodyne_raw/image_02/{entry.frame}.png"
        candidates = [r / relative for r in self.velodyne_roots]
        candidates.append(self.raw / entry.date / relative)
        return _first_file(candidates)

    def velodyne_scan(self, entry: SplitEntry) -> pathlib.Path | None:
        path = self.raw / entry.date / entry.drive / "velodyne_points" / "data"
        return _first_file([path / f"{entry.frame}.bin"])

    def labels(self, entry: SplitEntry) -> pathlib.Path | None:
        return _first_file([self.root / "labels" / entry.image])

    def caption(self, entry: SplitEntry) -> pathlib.Path | None:
        return _first_file([(self.root / "captions" / entry.image).with_suffix(".txt")])

    def depth(self, entry: SplitEntry, source: str = "auto") -> tuple[str, pathlib.Path | None]:
        """(kind, path) of the depth to use: annotated, else raw scan PNG, else scan .bin.

        Args:
          entry: the frame.
          source: "auto" (first available in that order), or one kind only.

        Returns:
          kind in ("annotated", "velodyne_raw", "velodyne_projected", "none") and its path.
        """
        if source not in DEPTH_SOURCES:
            raise InputError(f"depth source must be one of {DEPTH_SOURCES}, got {source!r}")
        finders = {
            "annotated": self.annotated_depth,
            "velodyne_raw": self.velodyne_raw_depth,
            "velodyne_projected": self.velodyne_scan,
        }
        kinds = list(finders) if source == "auto" else [source]
        for kind in kinds:
            path = finders[kind](entry)
            if path is not None:
                return kind, path
        return "none", None


def _first_file(candidates) -> pathlib.Path | None:
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return None


def archive_urls() -> dict[str, str]:
    """Archive name (e.g. "2011_09_26_drive_0002_sync", "2011_09_26_calib") → download URL."""
    path = pathlib.Path(str(importlib.resources.files("data_pipelines") / "splits")) / ARCHIVES_FILE
    urls = {}
    for line in path.read_text().split():
        urls[pathlib.PurePosixPath(line).stem] = line
    return urls
