"""Evaluate any depth predictor on DDAD frames with the benchmark protocol.

This is what ``experiments.evaluate --dataset ddad`` needs: it loads each frame, resizes
the image to the network input (384×640), asks ``predict`` for a depth map, and scores
it against the full-resolution LiDAR ground truth (self-occlusion masked when the frames
carry masks) with :class:`ed_jax.eval.ddad_protocol.DdadEvaluator`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from data_pipelines.ddad.frames import DDAD_INPUT_SIZE, DdadFrame
from ed_jax.errors import InputError
from ed_jax.eval.ddad_protocol import DdadEvaluator

#: predict(image uint8 [h, w, 3], K [3, 3] at (h, w), frame) -> depth [h', w'] metres.
Predictor = Callable[[np.ndarray, np.ndarray, DdadFrame], np.ndarray]


def evaluate_predictions(
    frames: Iterable[DdadFrame],
    predict: Predictor,
    *,
    input_size: tuple[int, int] = DDAD_INPUT_SIZE,
    evaluator: DdadEvaluator | None = None,
) -> dict:
    """Per-camera and pooled DDAD metrics of ``predict`` over ``frames``.

    Args:
      frames: e.g. ``iter_ddad_frames(root, "val", masks_dir=...)``.
      predict: the model; receives the resized RGB image, its intrinsics and the frame
        (for the plane, camera name ...); returns depth at any resolution.
      input_size: (height, width) the image is resized to before ``predict``.
      evaluator: accumulates across calls; a new one when None.

    Returns:
      :meth:`DdadEvaluator.result`, plus ``"frames"``: the per-image metrics by frame key.
    """
    evaluator = evaluator or DdadEvaluator()
    per_frame = {}
    for frame in frames:
        image = frame.load_image(input_size)
        depth = np.asarray(predict(image, frame.intrinsics(input_size), frame), np.float32)
        if depth.ndim != 2:
            raise InputError(f"predict must return depth [H, W], got shape {depth.shape}")
        per_frame[frame.key] = evaluator.add(frame.camera, depth, frame.ground_truth())
    return {**evaluator.result(), "frames": per_frame}
