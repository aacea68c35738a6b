"""Embodied depth on KITTI frames against their LiDAR (paper Tables 2-4, Figs. 2-3).

Frames come from :func:`data_pipelines.kitti.frames.discover_frames` (raw and object
layouts), labels from any :class:`ed_jax.embodied.segmenter.Segmenter`, and the road plane
of each frame from one of :data:`KITTI_PLANES`:

* ``nominal``: a fixed mounting (1.65 m under rectified camera 0 by default, optional
  pitch and roll), moved to image_02's origin;
* ``calib``: KITTI road's ``Tr_cam_to_road`` (frames without it are skipped);
* ``lidar``: a robust RANSAC plane through the ground-truth points on road pixels (an
  oracle diagnostic, not a camera-only method; falls back to the nominal plane when too few);
* ``estimated``: the nominal plane corrected from the image's road labels
  (``ed_jax.embodied.plane_estimation``; the nominal plane when not confident). Its
  per-frame ``plane`` record adds ``height_m``, ``fallback`` and ``reason``.

The scoring is :func:`ed_jax.embodied.evaluation.evaluate_prepared`, shared with DDAD.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from data_pipelines.kitti.frames import KittiFrame, discover_frames, load_ground_truth, read_rgb
from ed_jax.embodied.evaluation import PreparedFrame, evaluate_prepared
from ed_jax.embodied.label_sets import LabelGroups, label_mask
from ed_jax.embodied.plane_choice import (
    KITTI_CAMERA_HEIGHT,
    PLANE_CHOICES,
    calib_plane,
    lidar_plane,
    nominal_plane,
)
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.embodied.segmenter import LabelFileSegmenter, OnnxSegmenter, Segmenter
from ed_jax.errors import InputError

#: Plane choices on KITTI ("nominal", "calib", "lidar"); the first is the default.
KITTI_PLANES = PLANE_CHOICES
#: Ground-truth depth cap of the KITTI Eigen protocol, metres.
KITTI_MAX_DEPTH = 80.0


def load_kitti_frames(kitti_root: str | pathlib.Path) -> list[KittiFrame]:
    """Every frame under ``kitti_root`` with calibration and LiDAR, sorted by frame id.

    Raises:
        InputError: ``kitti_root`` is not a folder or holds no such frame.
    """
    frames = discover_frames(kitti_root)
    if not frames:
        raise InputError(f"no KITTI frames with calibration and LiDAR under {kitti_root}")
    return frames


def kitti_segmenter(
    kitti_root: str | pathlib.Path,
    *,
    labels_root: str | pathlib.Path | None = None,
    onnx_path: str | pathlib.Path | None = None,
) -> Segmenter:
    """Label maps at each image's path relative to ``kitti_root`` under ``labels_root``, or
    a Cityscapes ONNX model at ``onnx_path`` (exactly one of the two)."""
    if (labels_root is None) == (onnx_path is None):
        raise InputError(
            f"give exactly one of labels_root and onnx_path, got {labels_root!r} and {onnx_path!r}"
        )
    if labels_root is not None:
        return LabelFileSegmenter(pathlib.Path(kitti_root), pathlib.Path(labels_root))
    return OnnxSegmenter(onnx_path)


def choose_plane(
    frame: KittiFrame,
    gt: np.ndarray,
    labels: np.ndarray,
    *,
    plane: str,
    groups: LabelGroups,
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    max_depth: float = KITTI_MAX_DEPTH,
    seed: int = 0,
) -> tuple[np.ndarray, float, str, dict | None] | None:
    """The road plane of one KITTI frame in image_02's frame, or None to skip the frame.

    Args:
        frame: the frame (calibration, ``camera_to_road``).
        gt: [H, W] its LiDAR depth, metres, 0 = none (``plane="lidar"`` fits to it).
        labels: uint8 [H, W] Cityscapes label ids (road pixels for the fit).
        plane: one of :data:`KITTI_PLANES`.
        groups: label groups (``groups.road`` selects the points of the fit).
        camera_height: nominal plane: metres above the road, rectified camera-0 frame.
        pitch_deg, roll_deg: nominal plane's mounting angles, degrees.
        max_depth: farthest ground-truth point used by the fit, metres.
        seed: RANSAC seed of ``plane="lidar"``.

    Returns:
        (normal [3] towards the road, offset in metres, source, estimate), or None for
        ``calib`` on a frame without ``Tr_cam_to_road``. ``source`` is the plane used:
        "nominal", "calib", "lidar", "nominal (lidar fit failed)", "estimated" or "nominal
        (estimate not confident)"; ``estimate`` is ``PlaneEstimate.description()`` for
        ``plane="estimated"`` ({"pitch_deg", "roll_deg", "height_m", "fallback", ...}), else
        None.
    """
    offset2 = frame.calibration.cam2_offset
    if plane == "calib":
        if frame.camera_to_road is None:
            return None
        return (*calib_plane(frame.camera_to_road, offset2), "calib", None)
    if plane == "lidar":
        fitted = lidar_plane(
            frame.calibration.K,
            gt,
            label_mask(labels, groups.road),
            seed=seed,
            max_depth=max_depth,
        )
        if fitted is not None:
            return (*fitted, "lidar", None)
    normal, offset = nominal_plane(
        offset2, height=camera_height, pitch_deg=pitch_deg, roll_deg=roll_deg
    )
    if plane == "estimated":
        estimate = estimate_plane(labels, frame.calibration.K, normal, offset, groups=groups)
        source = "nominal (estimate not confident)" if estimate.fallback else "estimated"
        return estimate.normal, estimate.offset, source, estimate.description()
    source = "nominal" if plane == "nominal" else "nominal (lidar fit failed)"
    return normal, offset, source, None


def prepare_kitti_frames(
    frames: Iterable[KittiFrame],
    segmenter: Segmenter,
    *,
    plane: str,
    groups: LabelGroups,
    skipped: list[dict],
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    max_depth: float = KITTI_MAX_DEPTH,
    seed: int = 0,
) -> Iterator[PreparedFrame]:
    """Yields a :class:`PreparedFrame` per KITTI frame, grouped by drive (or "object").

    Frames without a plane (see :func:`choose_plane`) are appended to ``skipped`` as
    ``{"id", "reason"}``; the other arguments are :func:`choose_plane`'s.
    """
    for frame in frames:
        image = read_rgb(frame.image_path)
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        gt = load_ground_truth(frame, image.shape[:2])
        choice = choose_plane(
            frame,
            gt,
            labels,
            plane=plane,
            groups=groups,
            camera_height=camera_height,
            pitch_deg=pitch_deg,
            roll_deg=roll_deg,
            max_depth=max_depth,
            seed=seed,
        )
        if choice is None:
            skipped.append({"id": frame.frame_id, "reason": "no Tr_cam_to_road in calibration"})
            continue
        normal, offset, source, estimate = choice
        yield PreparedFrame(
            frame_id=frame.frame_id,
            group=frame.group,
            image=image,
            labels=labels,
            gt=gt,
            K=frame.calibration.K,
            normal=normal,
            offset=offset,
            plane_source=source,
            extra={"ground_truth": frame.gt_kind},
            plane_estimate=estimate,
        )


def evaluate_kitti_frames(
    frames: Iterable[KittiFrame],
    segmenter: Segmenter,
    *,
    plane: str = "nominal",
    camera_height: float = KITTI_CAMERA_HEIGHT,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    max_depth: float = KITTI_MAX_DEPTH,
    fill: str = "fast",
    seed: int = 0,
    figures: pathlib.Path | None = None,
    log: Callable[[dict], None] | None = None,
) -> dict:
    """Per-frame, per-group and pooled stage statistics of KITTI frames.

    Args:
        frames: KITTI frames (:func:`load_kitti_frames`).
        segmenter: any ``ed_jax.embodied.Segmenter`` (full-resolution label ids);
            :func:`kitti_segmenter` builds the usual two.
        plane: one of :data:`KITTI_PLANES` (see :func:`choose_plane`).
        camera_height: nominal plane: metres above the road, rectified camera-0 frame.
        pitch_deg, roll_deg: nominal plane's mounting angles, degrees.
        max_depth: stage cap and ground-truth range (0, max_depth], metres.
        fill: scene-stage hole filling (``FILL_METHODS``).
        seed: RANSAC seed of ``plane="lidar"``.
        figures: folder for the nine-panel and error figures of each frame, or None.
        log: optional ``log(frame_record)`` after each frame.

    Returns:
        {"frames", "pooled", "pooled_by_group", "skipped"}: ``evaluate_prepared``'s result
        (groups: the raw drive or "object") and the frames left out, as {"id", "reason"}.
        "frames" is empty when every frame was skipped.
    """
    if plane not in KITTI_PLANES:
        raise InputError(f"plane must be one of {KITTI_PLANES}, got {plane!r}")
    if not max_depth > 0:
        raise InputError(f"max_depth must be > 0, got {max_depth}")
    groups = LabelGroups()
    skipped: list[dict] = []
    prepared = prepare_kitti_frames(
        frames,
        segmenter,
        plane=plane,
        groups=groups,
        skipped=skipped,
        camera_height=camera_height,
        pitch_deg=pitch_deg,
        roll_deg=roll_deg,
        max_depth=max_depth,
        seed=seed,
    )
    evaluation = evaluate_prepared(
        prepared, max_depth=max_depth, fill=fill, groups=groups, figures=figures, log=log
    )
    return {**evaluation, "skipped": skipped}
