"""The camera the synthetic embodied prior assumes: nominal, estimated, noisy or true.

The renderer knows each frame's true camera plane; a camera-only system does not. The
embodied depth and the text of a synthetic example are computed from a *prior camera*
(``data.prior_camera``):

* ``nominal``: the paper's KITTI practice, one fixed mounting for every frame: height
  `NOMINAL_HEIGHT` (1.65 m) and a level camera (normal (0, 1, 0));
* ``estimated``: the nominal plane corrected per example from what a camera-only system has,
  the example's image and its segmenter's labels (``ed_jax.embodied.plane_estimation``'s image
  path, whose settings were chosen on this benchmark's ``val`` split: the vanishing point of
  the near road's line segments, which corrects the pitch; the roll and the height stay
  nominal, and an unsure estimate falls back to the nominal plane). On real KITTI frames the
  image path is worse than the nominal plane, so ``--plane estimated`` of the command-line
  tools uses the labels-only path there (docs/results.md, "Plane estimation");
* ``noisy``: the true plane with per-example height, pitch and roll errors drawn from zero-mean
  normals whose standard deviations (`NOISY_ERROR_STD`) are those of a plane fitted to LiDAR
  on one half of a real frame's road (near or far) against the other half;
* ``true``: the renderer's plane (the oracle of earlier versions, kept for comparison).

The true camera of the train/val/test splits varies over `KITTI_CAMERA_RANGES`, the spread of
the planes fitted to LiDAR on the real KITTI frames (``data_pipelines.synthetic.scene``'s
defaults).

Calibrated by
  python -m experiments.calibrate_synthetic_prior --kitti-root ../shared/data/kitti_samples
on the 9 KITTI frames with LiDAR in kitti_samples (`ed_jax.embodied.plane_choice.lidar_plane`
through the LiDAR points on ESPNetv2's road pixels, rectified camera-0 frame; pitch > 0 looks
down), which printed, per frame (height m, pitch °, roll °):
  object/testing 000007          1.652  -0.69  -0.22
  object/training 000000         1.711  +1.49  -0.50
  object/training 000001         1.672  +0.04  -0.69
  object/training 000002         1.546  -1.42  -1.15
  raw drive 0000 frame 0         1.629  -0.29  -0.16
  raw drive 0023 frames 0-3      1.687  -0.26  -1.05 | 1.689 -0.23 -1.06 | 1.690 -0.11 -1.19
                                 | 1.692 +0.01 -1.18
  mean ± std                     1.663 ± 0.047   -0.16 ± 0.72   -0.80 ± 0.39
  near/far half-road fits: RMS of (near − far) / sqrt(2) = 0.041 m, 0.31°, 0.57°.
KITTI's mean roll is not 0 (the camera leans against the road under it, perhaps the crown of
the road seen from the right-hand lane); the level nominal camera is wrong by that much on
KITTI, and so it is here.
"""

from __future__ import annotations

import math

import numpy as np

from ed_jax.embodied.plane_estimation import estimate_plane
from ed_jax.errors import InputError
from ed_jax.experiment.config import PRIOR_CAMERAS  # the setting's values, defined once there
from ed_jax.geometry.ground_plane import plane_from_height_pitch_roll, plane_to_height_pitch_roll

#: The paper's fixed KITTI mounting: metres above the road, level camera.
NOMINAL_HEIGHT = 1.65

#: Standard deviations of the noisy prior's errors: height metres, pitch and roll degrees.
NOISY_ERROR_STD = {"height": 0.041, "pitch_deg": 0.31, "roll_deg": 0.57}

#: (low, high) of the true camera on the train/val/test splits, drawn uniformly: height
#: metres, pitch and roll degrees (the uniform range of the fitted KITTI values' mean and
#: standard deviation, mean ± sqrt(3) std).
KITTI_CAMERA_RANGES = {
    "height": (1.58, 1.74),
    "pitch_deg": (-1.41, 1.09),
    "roll_deg": (-1.48, -0.12),
}


def prior_plane(
    mode: str,
    plane_normal,
    plane_offset,
    rng: np.random.Generator | None = None,
    *,
    image: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    K=None,
) -> tuple[np.ndarray, np.float32]:
    """The ground plane the embodied prior of one example uses.

    Args:
      mode: one of `PRIOR_CAMERAS`.
      plane_normal: [3] the true unit normal (camera frame, towards the ground).
      plane_offset: the true camera height, metres.
      rng: the example's generator; ``noisy`` draws its three errors from it (the other modes
        draw nothing).
      image, labels, K: ``estimated`` only (the others ignore them): the example's uint8
        [H, W, 3] RGB, the uint8 [H, W] labels the prior reads (the segmenter's, not the
        truth) and its [3, 3] intrinsics in pixels.

    Returns:
      (normal float32 [3], offset float32 metres).
    """
    if mode not in PRIOR_CAMERAS:
        raise InputError(f"prior_camera must be one of {PRIOR_CAMERAS}, got {mode!r}")
    if mode in ("nominal", "estimated"):
        normal, offset = plane_from_height_pitch_roll(NOMINAL_HEIGHT, 0.0, 0.0)
        if mode == "estimated":  # the nominal plane, corrected
            missing = [
                name for name, v in (("image", image), ("labels", labels), ("K", K)) if v is None
            ]
            if missing:
                raise InputError(
                    f"prior_camera 'estimated' needs the example's {missing}, got None"
                )
            estimate = estimate_plane(
                np.asarray(labels),
                np.asarray(K, np.float64),
                np.asarray(normal, np.float64),
                float(offset),
                image=np.asarray(image),
            )
            normal, offset = estimate.normal, estimate.offset
    elif mode == "true":
        normal, offset = plane_normal, plane_offset
    else:
        if rng is None:
            raise InputError("prior_camera 'noisy' needs the example's rng, got None")
        height, pitch, roll = (
            float(v) for v in plane_to_height_pitch_roll(plane_normal, plane_offset)
        )
        errors = rng.standard_normal(3)
        height += NOISY_ERROR_STD["height"] * errors[0]
        pitch += math.radians(NOISY_ERROR_STD["pitch_deg"]) * errors[1]
        roll += math.radians(NOISY_ERROR_STD["roll_deg"]) * errors[2]
        normal, offset = plane_from_height_pitch_roll(max(height, 0.1), pitch, roll)
    return np.asarray(normal, np.float32), np.float32(offset)
