"""Metric depth for your own images or video from a trained run.

``python -m experiments.predict --image PATH [--camera FILE] [--labels PNG | --segmenter
espnetv2|onnx:PATH] [--plane camera|estimated] --checkpoint DIR --out OUT [--batch-size N]
[--preview out.mp4] [--npy] [--figure fig.png]``

PATH is one image, a folder of images, a quoted glob (``'frames/*.png'``) or a video file
(anything OpenCV's ``VideoCapture`` reads). For one image, OUT is the depth PNG; for more, OUT
is a folder with one ``<stem>.png`` per frame (video frames ``000000.png``, ...): uint16 PNGs
of metres × 256 (KITTI's format; 0 = invalid), with ``--npy`` also float32 ``<stem>.npy``
metres. ``--preview`` writes a video of each frame beside its colourised depth and
uncertainty. Frames go through the model ``--batch-size`` at a time; it compiles once (the
output says so). A frame that cannot be read is reported by name and skipped; the last line
reads ``N frames, K skipped, X frames/s``.

FILE is the JSON camera file (``ed_jax.geometry.read_camera_file``: intrinsics, height,
pitch, roll or extrinsics), a KITTI object calibration file (``calib/000123.txt``) or a
KITTI raw date folder (``2011_09_26/`` with ``calib_cam_to_cam.txt``); it serves every frame.
Without ``--camera`` each KITTI image's own calibration is found (raw or object layout). KITTI
files hold no ground plane, so the camera sits ``--camera-height`` (default 1.65 m) above a
level road. Labels are Cityscapes label ids (``--labels``, one image only), or come from a
segmenter: the ESPNetv2 Cityscapes model that ships with the package (``espnetv2``, the
default) or any Cityscapes ONNX model (``onnx:PATH``).

``--plane estimated`` corrects that plane per frame from the frame's own labels
(``ed_jax.embodied.plane_estimation``: the pitch from the road edges' vanishing point; the
roll and height stay the camera's) and keeps the camera's plane where the estimate is not
confident. Each frame's plane is written beside its depth as ``<stem>.json`` (one image:
OUT with ``.json``): ``{"plane": "estimated", "pitch_deg", "roll_deg", "height_m",
"fallback", "reason"}`` (``reason`` only for a fallback; the image's camera frame), and a
last line says on how many frames it fell back.

The model inputs are built as in training (``ed_jax.model_inputs``: the KB crop first for a
run trained on KITTI Eigen, the image resized to the model's input size with K, the embodied
depth and, for models with text, the caption and depth sentences computed there), and the
prediction is resized back to the input resolution (``ed_jax.predict.DepthEstimator``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import tqdm

from ed_jax import cli
from ed_jax.embodied.segmenter import read_label_png
from ed_jax.errors import InputError, output_directory
from ed_jax.frame_sources import frame_files, is_video, iter_frames, kitti_calibration_for
from ed_jax.predict import (
    PREDICT_PLANES,
    DepthEstimator,
    camera_of,
    make_frame,
    save_figure,
    write_depth_png,
)
from ed_jax.viz.preview_video import PreviewVideo


def predict_frames(args, log=print) -> dict:
    """Runs the model over every frame of ``args.image``; returns the counts."""
    single = not is_video(args.image) and pathlib.Path(args.image).is_file()
    frames = iter_frames(args.image)  # checks the path before the checkpoint is restored
    first = next(frames)
    if args.labels and not single:
        raise InputError("--labels takes one image's label map; give --image one image file")
    if args.camera is None and first.path is None:
        raise InputError("--camera is required for a video (its frames carry no calibration)")
    out = pathlib.Path(args.out)
    if single:
        if out.suffix.lower() != ".png":
            raise InputError(f"--out for one image must be a .png path, got {args.out!r}")
    else:
        out = output_directory(out, what="--out")
    preview = PreviewVideo(args.preview) if args.preview else None
    # The --camera file and the --labels map are read once, when the first frame needs them
    # (so their errors come after the image's, camera before labels).
    once: dict = {}

    def prepare(item):
        """(name, frame) of a readable frame; InputError when it cannot be used."""
        if item.rgb is None:
            raise InputError(item.error)
        if args.camera:
            if "camera" not in once:
                once["camera"] = camera_of(args.camera, args.camera_height)
            camera = once["camera"]
        else:
            camera = camera_of(kitti_calibration_for(item.path), args.camera_height)
        if args.labels and "labels" not in once:
            once["labels"] = read_label_png(args.labels)
        frame = make_frame(
            item.rgb, camera, labels=once.get("labels"), segmenter=args.segmenter,
            camera_height=args.camera_height, plane=args.plane,
        )  # fmt: skip
        return item.name, frame

    done, skipped, pending, fallbacks = 0, [], [], 0
    # The first frame is checked (camera, labels, segmenter) before the checkpoint is restored.
    try:
        pending.append(prepare(first))
    except InputError as error:
        if single:
            raise
        skipped.append(first.name)
        log(f"skipped {first.name}: {error}")
    estimator = DepthEstimator.from_checkpoint(
        args.checkpoint, segmenter=args.segmenter, batch_size=args.batch_size, log=log
    )
    began = time.perf_counter()

    def flush():
        nonlocal done, fallbacks
        if not pending:
            return
        results = estimator.predict_frames([frame for _, frame in pending])
        for (name, frame), result in zip(pending, results, strict=True):
            path = out if single else out / f"{name}.png"
            write_depth_png(path, result.depth)
            if args.plane == "estimated":
                # Per frame: which plane its embodied depth came from, and why not the
                # estimate where it fell back.
                path.with_suffix(".json").write_text(json.dumps(frame["plane"], indent=1))
                fallbacks += bool(frame["plane"]["fallback"])
            if args.npy:
                np.save(path.with_suffix(".npy"), result.depth, allow_pickle=False)
            if preview is not None:
                preview.write(frame["rgb"], result.depth, result.std, args.max_preview_depth)
            if args.figure:
                save_figure(
                    args.figure, frame["rgb"], result.embodied_depth, result.depth, result.std,
                    estimator.config.model.max_depth, result.inputs["text"],
                )  # fmt: skip
            done += 1
        pending.clear()

    total = None if is_video(args.image) else len(frame_files(args.image))
    bar = tqdm.tqdm(total=total, unit="frame", disable=args.no_progress, file=sys.stderr)
    bar.update(1)
    try:
        for item in frames:
            if len(pending) == args.batch_size:
                flush()
            bar.update(1)
            try:
                pending.append(prepare(item))
            except InputError as error:
                skipped.append(item.name)
                log(f"skipped {item.name}: {error}")
        flush()
    finally:
        bar.close()
        if preview is not None:
            preview.close()
    seconds = time.perf_counter() - began
    return {
        "frames": done,
        "skipped": skipped,
        "seconds": seconds,
        "compile_seconds": estimator.compile_seconds,
        "out": str(out),
        "plane_fallbacks": fallbacks if args.plane == "estimated" else None,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--image", required=True, help="an image, a folder, a glob or a video")
    parser.add_argument("--camera", help="camera JSON or KITTI calibration (default: per frame)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--labels", help="Cityscapes label-id PNG (one image only)")
    group.add_argument(
        "--segmenter",
        default="espnetv2",
        help="espnetv2 (the bundled ESPNetv2 Cityscapes model, default) or onnx:PATH",
    )
    parser.add_argument(
        "--plane",
        choices=PREDICT_PLANES,
        default="camera",
        help="camera: the camera's plane (default); estimated: per frame from its labels, "
        "the camera's plane where not confident (writes <stem>.json with the plane)",
    )
    parser.add_argument("--checkpoint", required=True, help="training workdir")
    parser.add_argument("--out", required=True, help="depth PNG (one image) or output folder")
    parser.add_argument("--batch-size", type=cli.positive_int, default=4, help="frames per call")
    parser.add_argument("--npy", action="store_true", help="also write float32 <stem>.npy")
    parser.add_argument("--preview", help="preview video (.mp4): frame | depth | uncertainty")
    parser.add_argument(
        "--max-preview-depth", type=float, default=80.0, help="metres at the end of the colours"
    )
    parser.add_argument("--figure", help="figure PNG (one image)")
    parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI files)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    args = parser.parse_args(argv)
    if not args.camera_height > 0:
        parser.error(f"--camera-height must be > 0, got {args.camera_height}")
    if not args.max_preview_depth > 0:
        parser.error(f"--max-preview-depth must be > 0, got {args.max_preview_depth}")
    if args.labels:
        args.segmenter = None
    result = predict_frames(args, log=lambda line: print(line, file=sys.stderr))
    if result["frames"] == 0:
        raise InputError(f"no frame of --image {args.image!r} could be predicted")
    print(f"depth -> {result['out']}" + (f", preview -> {args.preview}" if args.preview else ""))
    print(f"{result['seconds']:.1f} s, of which {result['compile_seconds']:.1f} s compiling")
    print(
        f"{result['frames']} frames, {len(result['skipped'])} skipped, "
        f"{result['frames'] / result['seconds']:.2f} frames/s"
    )
    if result["plane_fallbacks"] is not None:
        print(
            f"estimated plane: {result['frames'] - result['plane_fallbacks']} frames, "
            f"the camera's plane (fallback) on {result['plane_fallbacks']}"
        )
    return 0


if __name__ == "__main__":
    cli.run(main)
