"""Embodied depth on DDAD camera frames against the projected LiDAR, per frame and pooled.

For every camera frame: the road plane from the extrinsics (DDAD's vehicle frame has the
road at z = 0; DDAD's counterpart of KITTI's nominal plane) or, with ``plane="lidar"``, a
RANSAC plane fitted to the ground-truth LiDAR points on road pixels
(``ed_jax.embodied.lidar_plane``; an oracle diagnostic, not a camera-only method), or, with
``plane="estimated"``, the extrinsics plane corrected from the frame's road labels
(``ed_jax.embodied.plane_estimation``, as KITTI's ``--plane estimated``; the extrinsics plane
where the estimate is not confident, each frame's ``plane`` record saying which); labels
from the segmenter (ESPNetv2 at 1024×640 for an ONNX spec); the five stages at full
resolution, scored by :func:`ed_jax.embodied.evaluation.evaluate_prepared` (the code of the
KITTI tables) over 0 < gt <= 200 m by default, grouped by camera.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Iterable, Iterator, Sequence

import numpy as np

from data_pipelines.ddad.embodied import DDAD_MAX_DEPTH, ddad_segmenter_from_spec
from data_pipelines.ddad.frames import DdadFrame, iter_ddad_frames
from ed_jax.embodied.evaluation import PreparedFrame, evaluate_prepared
from ed_jax.embodied.label_sets import LabelGroups, label_mask
from ed_jax.embodied.plane_choice import lidar_plane
from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.embodied.segmenter import Segmenter
from ed_jax.errors import InputError

#: Plane choices on DDAD; the first is the default. DDAD has no nominal mounting.
DDAD_PLANES = ("extrinsics", "lidar", "estimated")


def lidar_road_plane(
    frame: DdadFrame,
    gt: np.ndarray,
    labels: np.ndarray,
    *,
    max_depth: float = DDAD_MAX_DEPTH,
    seed: int = 0,
    groups: LabelGroups | None = None,
) -> tuple[np.ndarray, float] | None:
    """RANSAC plane through the ground-truth points on road pixels of one frame.

    Args:
        frame: the frame (its intrinsics).
        gt: [H, W] projected LiDAR depth, metres, 0 = none.
        labels: uint8 [H, W] Cityscapes label ids.
        max_depth: farthest point used, metres.
        seed: RANSAC seed.
        groups: label groups (``groups.road`` selects the points; default the paper's).

    Returns:
        (normal [3] float32 towards the road, offset in metres) in the camera frame, or
        None when too few road points have ground truth.
    """
    road = label_mask(labels, (groups or LabelGroups()).road)
    plane = lidar_plane(frame.K, gt, road, seed=seed, max_depth=max_depth)
    return None if plane is None else (np.asarray(plane[0], np.float32), float(plane[1]))


def load_frames(
    root, split: str, cameras: Sequence[str], *, masks=None, scenes=None
) -> list[DdadFrame]:
    """The split's camera frames (``iter_ddad_frames``); InputError when there are none.

    Args:
        root: DGP root holding ``ddad.json`` or one ``scene_dataset*.json``.
        split: e.g. "val".
        cameras: camera names, e.g. ("CAMERA_01",).
        masks: folder of self-occlusion masks (``01.png`` ...), or None.
        scenes: scene folder names to keep, or None for all.
    """
    frames = list(iter_ddad_frames(root, split, cameras, masks_dir=masks, scenes=scenes))
    if not frames:
        raise InputError(
            f"no frames for cameras {list(cameras)} and scenes {scenes} in split {split!r} "
            f"of {root}"
        )
    return frames


def build_segmenter(spec: str, frames: Sequence[DdadFrame]) -> Segmenter:
    """``espnetv2`` (bundled) or ``onnx:PATH`` (ESPNetv2-style, at DDAD's 1024×640 input), or
    ``files:DIR`` of label maps at each image's path relative to the folder holding the scene
    folders."""
    return ddad_segmenter_from_spec(spec, frames[0].scene.directory.parent)


def prepare_ddad_frames(
    frames: Iterable[DdadFrame],
    segmenter: Segmenter,
    *,
    plane: str,
    max_depth: float,
    seed: int,
    groups: LabelGroups,
) -> Iterator[PreparedFrame]:
    """Yields each frame's image, labels, ground truth and plane, grouped by camera.

    The extra JSON fields of each frame are ``camera_height`` (metres above the vehicle
    frame's z = 0) and ``road_label_fraction`` (of the image's pixels); for
    ``plane="estimated"`` the frame's ``plane`` record also holds the estimate's fields
    (``PlaneEstimate.description()``: pitch, roll and height of the plane used, and whether it
    fell back to the extrinsics plane).
    """
    for frame in frames:
        gt = frame.ground_truth()
        image = frame.load_image()
        labels = segmenter.segment(image, image_path=str(frame.image_path))
        normal, offset, source = frame.plane_normal, frame.plane_offset, "extrinsics"
        if plane == "lidar":
            fitted = lidar_road_plane(
                frame, gt, labels, max_depth=max_depth, seed=seed, groups=groups
            )
            if fitted is None:  # keep the extrinsics plane, and say so
                source = "extrinsics (lidar fit failed)"
            else:
                (normal, offset), source = fitted, "lidar"
        description = None
        if plane == "estimated":
            estimate = estimate_plane(labels, frame.K, normal, float(offset), groups=groups)
            if estimate.fallback:  # the extrinsics plane as it is, not a renormalised copy
                source = "extrinsics (estimate not confident)"
            else:
                normal, offset, source = estimate.normal, estimate.offset, "estimated"
            description = estimate.description()
        yield PreparedFrame(
            frame_id=frame.key,
            group=frame.camera,
            image=image,
            labels=labels,
            gt=gt,
            K=frame.K.astype(np.float32),
            normal=np.asarray(normal, np.float32),
            offset=np.float32(offset),
            plane_source=source,
            extra={
                "camera_height": float(frame.camera_to_vehicle[2, 3]),
                "road_label_fraction": float(np.mean(label_mask(labels, groups.road))),
            },
            plane_estimate=description,
        )


def evaluate_frames(
    frames: Sequence[DdadFrame],
    segmenter: Segmenter,
    *,
    plane: str = "extrinsics",
    max_depth: float = DDAD_MAX_DEPTH,
    fill: str = "fast",
    seed: int = 0,
    figures: pathlib.Path | None = None,
    log: Callable[[dict], None] | None = None,
) -> dict:
    """Per-frame, per-camera and pooled stage statistics of DDAD frames.

    Args:
        frames: DDAD frames (``iter_ddad_frames`` / :func:`load_frames`).
        segmenter: any ``ed_jax.embodied.Segmenter`` (full-resolution label ids).
        plane: one of :data:`DDAD_PLANES`: "extrinsics", "lidar" (RANSAC on the road's
            LiDAR points; falls back to the extrinsics when too few) or "estimated" (the
            extrinsics plane corrected from the road labels, or kept when unsure).
        max_depth: stage cap and ground-truth range (0, max_depth], metres.
        fill: scene-stage hole filling.
        seed: RANSAC seed of ``plane="lidar"``.
        figures: folder for the nine-panel and error figures of each frame, or None.
        log: optional ``log(frame_record)`` after each frame.

    Returns:
        {"plane", "frames", "pooled", "pooled_by_group"} (see ``evaluate_prepared``).
    """
    if plane not in DDAD_PLANES:
        raise InputError(f"plane must be one of {DDAD_PLANES}, got {plane!r}")
    if not max_depth > 0:
        raise InputError(f"max_depth must be > 0, got {max_depth}")
    groups = LabelGroups()
    prepared = prepare_ddad_frames(
        frames, segmenter, plane=plane, max_depth=max_depth, seed=seed, groups=groups
    )
    result = evaluate_prepared(
        prepared, max_depth=max_depth, fill=fill, groups=groups, figures=figures, log=log
    )
    return {"plane": plane, **result}
