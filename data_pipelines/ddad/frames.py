"""DDAD camera frames for evaluation scripts: image, camera, road plane, ground truth.

``iter_ddad_frames(root, split, cameras)`` is the entry point that ``experiments.evaluate``
and ``experiments.embodied_eval`` use for ``--dataset ddad``; the TFDS builder uses it too.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Iterator, Sequence

import cv2
import numpy as np

from data_pipelines.ddad import ground_truth
from data_pipelines.ddad.camera_plane import camera_ground_plane
from data_pipelines.ddad.dgp_reader import DgpScene, load_image, read_scene, read_scene_dataset
from ed_jax.errors import InputError
from ed_jax.eval.ddad_protocol import DDAD_CAMERAS
from ed_jax.geometry.intrinsics import resize_intrinsics

#: The training and evaluation input size of the DDAD benchmark (height, width).
DDAD_INPUT_SIZE = (384, 640)
#: DDAD's full camera resolution (height, width).
DDAD_FULL_SIZE = (1216, 1936)

#: Name of the scene dataset JSON in the official DDAD archive (``ddad_train_val/ddad.json``).
DDAD_SCENE_DATASET = "ddad.json"


def find_scene_dataset(root) -> pathlib.Path:
    """The scene dataset JSON of a DGP root.

    Args:
      root: the JSON itself, or a folder holding ``ddad.json`` or a single
        ``scene_dataset*.json`` (DGP's generic name).

    Raises:
      ValueError: if none or several candidates are found.
    """
    root = pathlib.Path(root)
    if root.is_file():
        return root
    if not root.is_dir():
        raise InputError(f"root does not exist: {root}")
    if (root / DDAD_SCENE_DATASET).is_file():
        return root / DDAD_SCENE_DATASET
    candidates = sorted(root.glob("scene_dataset*.json"))
    if len(candidates) != 1:
        raise InputError(
            f"root must hold {DDAD_SCENE_DATASET} or one scene_dataset*.json, found "
            f"{[c.name for c in candidates]} in {root}"
        )
    return candidates[0]


def resize_rgb(image, image_size: tuple[int, int]) -> np.ndarray:
    """Resizes an RGB image [H, W, 3] to (height, width) as the builder does (uint8).

    INTER_AREA averages the ~3×3 source pixels behind each target pixel when shrinking
    DDAD's 1936×1216 to 640×384 (no aliasing); its pixel grid matches
    :func:`ed_jax.geometry.resize_intrinsics` (half-pixel centres).
    """
    image = np.asarray(image)
    if tuple(image.shape[:2]) == tuple(image_size):
        return image
    height, width = image_size
    return cv2.resize(image, (int(width), int(height)), interpolation=cv2.INTER_AREA)


@dataclasses.dataclass(frozen=True)
class DdadFrame:
    """One camera image of one DDAD sample, with everything needed to evaluate on it.

    Attributes:
      scene: the parsed scene (for the LiDAR sweep).
      sample_index: the sample's position in its scene.
      camera: camera name, e.g. "CAMERA_01".
      image_path: the RGB file (PNG on DDAD; JPEG in the unit-test scene).
      K: [3, 3] float64 intrinsics at full resolution.
      image_size: (height, width) at full resolution (1216, 1936 on DDAD).
      camera_to_vehicle: [4, 4] float64 extrinsics.
      plane_normal: [3] float32 road normal in the camera frame (towards the road).
      plane_offset: camera height above the road, metres.
      mask_path: the camera's self-occlusion mask, or None when no masks folder was given.
      timestamp: the camera datum's timestamp string.
    """

    scene: DgpScene = dataclasses.field(repr=False)
    sample_index: int
    camera: str
    image_path: pathlib.Path
    K: np.ndarray
    image_size: tuple[int, int]
    camera_to_vehicle: np.ndarray
    plane_normal: np.ndarray
    plane_offset: float
    mask_path: pathlib.Path | None
    timestamp: str

    @property
    def key(self) -> str:
        """Unique id "<scene>/<sample index>/<camera>"."""
        return f"{self.scene.name}/{self.sample_index:05d}/{self.camera}"

    def load_image(self, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """RGB uint8 [H, W, 3] at full resolution, or resized to ``image_size``."""
        image = load_image(self.image_path)
        return image if image_size is None else resize_rgb(image, image_size)

    def intrinsics(self, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """K [3, 3] float64 for the image resized to ``image_size`` (default: full size)."""
        if image_size is None or tuple(image_size) == tuple(self.image_size):
            return self.K
        return np.asarray(resize_intrinsics(self.K, self.image_size, image_size), np.float64)

    def valid_mask(self, image_size: tuple[int, int] | None = None) -> np.ndarray | None:
        """Self-occlusion mask (True = not the ego car) at ``image_size``, None without masks."""
        if self.mask_path is None:
            return None
        return ground_truth.read_self_occlusion_mask(self.mask_path, image_size or self.image_size)

    def ground_truth(
        self, image_size: tuple[int, int] | None = None, *, use_extrinsics: bool = False
    ) -> np.ndarray:
        """Projected LiDAR depth [H, W] float32 metres (0 = none), self-occlusion masked.

        Args:
          image_size: render at this (height, width); the benchmark uses full size.
          use_extrinsics: static extrinsics instead of the per-datum poses.
        """
        return ground_truth.camera_ground_truth(
            self.scene,
            self.sample_index,
            self.camera,
            use_extrinsics=use_extrinsics,
            image_size=image_size,
            valid_mask=self.valid_mask(image_size),
        )


def iter_ddad_frames(
    root,
    split: str = "val",
    cameras: Sequence[str] = DDAD_CAMERAS,
    *,
    masks_dir=None,
    scenes: Sequence[str] | None = None,
) -> Iterator[DdadFrame]:
    """Yields the camera frames of a DDAD split, scene by scene, sample by sample.

    Args:
      root: a DGP root (``ddad_train_val/``) or its scene dataset JSON.
      split: "train" or "val" (or any split key of the JSON).
      cameras: cameras to yield; a camera missing from a sample is skipped.
      masks_dir: folder of self-occlusion masks (``01.png`` ...), applied to the ground
        truth when given (the benchmark does).
      scenes: optional scene folder names to keep (e.g. ["000150"]).

    Yields:
      :class:`DdadFrame` objects.

    Raises:
      ValueError: on an unknown split, a missing folder, or an empty camera list.
    """
    splits = read_scene_dataset(find_scene_dataset(root))
    if split not in splits:
        raise InputError(f"split must be one of {sorted(splits)}, got {split!r}")
    cameras = tuple(cameras)
    if not cameras:
        raise InputError("cameras must name at least one camera, got none")
    if masks_dir is not None and not pathlib.Path(masks_dir).is_dir():
        raise InputError(f"masks_dir is not a folder: {masks_dir}")
    for scene_path in splits[split]:
        if scenes is not None and scene_path.parent.name not in scenes:
            continue
        scene = read_scene(scene_path)
        for sample in scene.samples:
            calibration = scene.calibration(sample)
            for camera in cameras:
                datum = sample.datums.get(camera)
                if datum is None or datum.kind != "image":
                    continue
                extrinsics = calibration.extrinsics[camera]
                normal, offset = camera_ground_plane(extrinsics)
                mask_path = None
                if masks_dir is not None:
                    mask_path = ground_truth.self_occlusion_mask_path(masks_dir, camera)
                yield DdadFrame(
                    scene=scene,
                    sample_index=sample.index,
                    camera=camera,
                    image_path=scene.path(datum),
                    K=calibration.intrinsics[camera],
                    image_size=datum.image_size,
                    camera_to_vehicle=extrinsics,
                    plane_normal=normal,
                    plane_offset=offset,
                    mask_path=mask_path,
                    timestamp=datum.timestamp,
                )
