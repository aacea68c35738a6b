"""A preview video of predictions: each frame beside its colourised depth and uncertainty."""

from __future__ import annotations

import pathlib

import cv2
import numpy as np

from ed_jax.errors import InputError
from ed_jax.viz.colormaps import colorize, colorize_depth


def preview_panel(rgb: np.ndarray, depth: np.ndarray, std: np.ndarray, max_depth: float):
    """uint8 RGB [H, 3W, 3]: the frame | depth (turbo, 0–max_depth m) | std (viridis, 0–its
    99th percentile, at least 0.1 m). Invalid depth (0) is black."""
    depth_rgb = colorize_depth(depth, max_depth, invalid_color=(0, 0, 0))
    top = max(float(np.percentile(std, 99)), 0.1)
    std_rgb = colorize(std, 0.0, top, cmap="viridis", valid=depth > 0)
    return np.concatenate([rgb, depth_rgb, std_rgb], axis=1)


class PreviewVideo:
    """Writes `preview_panel` frames to an mp4 (OpenCV's mp4v codec) at ``fps``.

    The size is fixed by the first frame; later frames of another size are resized to it.
    """

    def __init__(self, path, *, fps: float = 10.0, max_width: int = 1920):
        self.path = pathlib.Path(path)
        if self.path.suffix.lower() not in (".mp4", ".avi"):
            raise InputError(f"--preview must be an .mp4 or .avi path, got {str(path)!r}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps, self.max_width = float(fps), int(max_width)
        self._writer = None
        self._size = None
        self.frames = 0

    def write(self, rgb, depth, std, max_depth: float) -> None:
        panel = preview_panel(rgb, depth, std, max_depth)
        if self._writer is None:
            h, w = panel.shape[:2]
            scale = min(1.0, self.max_width / w)
            # Even sizes: most mp4 players refuse odd ones.
            self._size = (int(w * scale) // 2 * 2, int(h * scale) // 2 * 2)
            fourcc = cv2.VideoWriter_fourcc(*("mp4v" if self.path.suffix == ".mp4" else "MJPG"))
            self._writer = cv2.VideoWriter(str(self.path), fourcc, self.fps, self._size)
            if not self._writer.isOpened():
                raise InputError(f"--preview {str(self.path)!r} cannot be written by OpenCV")
        panel = cv2.resize(panel, self._size, interpolation=cv2.INTER_AREA)
        self._writer.write(cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
