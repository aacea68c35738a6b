"""Metric depth for one image from a trained run.

``python -m experiments.predict --image PNG --camera FILE [--labels PNG | --segmenter
espnetv2|onnx:PATH] --checkpoint DIR --out depth.png [--figure fig.png]``

FILE is the JSON camera file (``ed_jax.geometry.read_camera_file``: intrinsics, height,
pitch, roll or extrinsics), a KITTI object calibration file (``calib/000123.txt``) or a
KITTI raw date folder (``2011_09_26/`` with ``calib_cam_to_cam.txt``); KITTI files hold no
ground plane, so the camera sits ``--camera-height`` (default 1.65 m) above a level road.
Labels are Cityscapes label ids (``--labels``), or come from a segmenter: the ESPNetv2
Cityscapes model that ships with the package (``espnetv2``, the default) or any Cityscapes
ONNX model (``onnx:PATH``).

The model inputs are built as in training (``ed_jax.model_inputs``: the KB crop first for a
run trained on KITTI Eigen, the image resized to the model's input size with K, the embodied
depth and, for models with text, the caption and depth sentences computed there), and the
prediction is resized back to the input resolution (``ed_jax.predict``).
Outputs: a uint16 PNG of metres × 256 (KITTI's format; 0 = invalid) and, with
``--figure``, RGB / embodied depth / depth / uncertainty (std of latent samples).
"""

from __future__ import annotations

import argparse

import numpy as np

from ed_jax import cli
from ed_jax.predict import predict_depth, save_figure, write_depth_png


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--image", required=True)
    parser.add_argument("--camera", required=True, help="camera JSON or KITTI calibration")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--labels", help="Cityscapes label-id PNG")
    group.add_argument(
        "--segmenter",
        default="espnetv2",
        help="espnetv2 (the bundled ESPNetv2 Cityscapes model, default) or onnx:PATH",
    )
    parser.add_argument("--checkpoint", required=True, help="training workdir")
    parser.add_argument("--out", required=True, help="uint16 depth PNG (metres × 256)")
    parser.add_argument("--figure", help="optional figure PNG")
    parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI files)")
    args = parser.parse_args(argv)
    if not args.camera_height > 0:
        parser.error(f"--camera-height must be > 0, got {args.camera_height}")
    out = predict_depth(
        args.image,
        args.camera,
        args.checkpoint,
        labels=args.labels,
        segmenter=args.segmenter,
        camera_height=args.camera_height,
    )
    write_depth_png(args.out, out["depth"])
    if args.figure:
        save_figure(
            args.figure,
            out["rgb"],
            out["embodied_depth"],
            out["depth"],
            out["std"],
            out["config"].model.max_depth,
            out["inputs"]["text"],
        )
    valid = out["depth"][out["depth"] > 0]
    print(
        f"depth {out['depth'].shape[1]}x{out['depth'].shape[0]}: {valid.min():.2f}–"
        f"{valid.max():.2f} m, median {np.median(valid):.2f} m -> {args.out}"
    )
    if args.figure:
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    cli.run(main)
