"""Metric depth for one image from a trained run.

``python -m experiments.predict --image PNG --camera FILE [--labels PNG | --segmenter onnx:PATH]
--checkpoint DIR --out depth.png [--figure fig.png]``

FILE is the JSON camera file (``ed_jax.geometry.read_camera_file``: intrinsics, height,
pitch, roll or extrinsics), a KITTI object calibration file (``calib/000123.txt``) or a
KITTI raw date folder (``2011_09_26/`` with ``calib_cam_to_cam.txt``); KITTI files hold no
ground plane, so the camera sits ``--camera-height`` (default 1.65 m) above a level road.
Labels are Cityscapes label ids (``--labels``), or come from an ONNX segmenter.

The image is resized to the model's input size (intrinsics scaled with it), the
embodied scene depth and, for models with text, the caption and depth sentences are
computed as in training, and the prediction is resized back to the input resolution.
Outputs: a uint16 PNG of metres × 256 (KITTI's format; 0 = invalid) and, with
``--figure``, RGB / embodied depth / depth / uncertainty (std of latent samples).
"""

from __future__ import annotations

import argparse
import pathlib

import cv2
import numpy as np

from ed_jax import cli
from ed_jax.errors import InputError


def read_camera(path: pathlib.Path, camera_height: float):
    """(K [3,3], plane normal [3], offset, (H, W) or None) from a camera or calibration file."""
    from ed_jax import geometry
    from ed_jax.embodied.plane_choice import nominal_plane

    # KITTI heights are given in the rectified camera-0 frame; the plane is moved into
    # image_02's frame (X2 = X0 + cam2_offset), as embodied_eval and the KITTI builder do.
    if path.is_dir():
        calib = geometry.read_kitti_raw_calibration(path)
        n, h = nominal_plane(calib.cam2_offset, height=camera_height)
        return np.asarray(calib.K), np.asarray(n), float(h), calib.image_size
    if path.suffix.lower() == ".json":
        spec = geometry.read_camera_file(path)
        n, h = spec.plane()
        return spec.K, n, h, (spec.image_height, spec.image_width)
    calib = geometry.read_kitti_object_calibration(path)
    n, h = nominal_plane(calib.cam2_offset, height=camera_height)
    return np.asarray(calib.K), np.asarray(n), float(h), calib.image_size


def read_labels(args, rgb: np.ndarray) -> np.ndarray:
    from ed_jax.embodied.segmenter import OnnxSegmenter, read_label_png

    if args.labels:
        labels = read_label_png(args.labels)
    elif args.segmenter:
        if not args.segmenter.startswith("onnx:"):
            raise InputError(f"--segmenter must be onnx:PATH, got {args.segmenter!r}")
        labels = OnnxSegmenter(args.segmenter[len("onnx:") :]).segment(rgb)
    else:
        raise InputError("give --labels PNG or --segmenter onnx:PATH")
    if labels.shape != rgb.shape[:2]:
        raise InputError(f"labels shape {labels.shape} differs from the image's {rgb.shape[:2]}")
    return labels


def predict_depth(args) -> dict:
    """Runs the whole prediction; returns the arrays written."""
    from ed_jax.embodied import embodied_depth_stages
    from ed_jax.eval.inference import Predictor
    from ed_jax.geometry import resize_intrinsics
    from experiments.evaluate import load_trained
    from experiments.train import make_featurizer

    bgr = cv2.imread(str(args.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"--image {args.image!r} is not a readable image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    height0, width0 = rgb.shape[:2]
    K, normal, offset, camera_hw = read_camera(pathlib.Path(args.camera), args.camera_height)
    if camera_hw is not None and tuple(camera_hw) != (height0, width0):
        K = np.asarray(resize_intrinsics(K, tuple(camera_hw), (height0, width0)))
    labels = read_labels(args, rgb)

    run, state, config = load_trained(pathlib.Path(args.checkpoint))
    height, width = config.model.image_size
    K_model = np.asarray(resize_intrinsics(K, (height0, width0), (height, width)), np.float32)
    rgb_model = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    labels_model = cv2.resize(labels, (width, height), interpolation=cv2.INTER_NEAREST)
    stages = embodied_depth_stages(
        K_model,
        np.asarray(normal, np.float32),
        np.float32(offset),
        labels_model,
        max_depth=config.model.max_depth,
    )
    embodied = np.asarray(stages.scene, np.float32)
    arrays = {"image": rgb_model[None], "embodied_depth": embodied[None]}
    text = ""
    featurizer = make_featurizer(config)
    if featurizer is not None:
        from ed_jax.text import (
            SceneCaptioner,
            combine_text,
            depth_sentences,
            describe_objects,
            encode_texts,
        )

        caption = SceneCaptioner().caption(labels_model, None)
        sentences = depth_sentences(describe_objects(embodied, labels_model, None))
        text = combine_text(
            caption,
            sentences,
            use_caption=config.model.use_td,
            use_depth=config.model.use_dd,
            tokenizer=featurizer.tokenizer,
        )
        arrays["text_feature"] = encode_texts(
            featurizer.encoder, featurizer.tokenizer, [text], batch_size=1
        )
    import jax

    predictor = Predictor(run.graphdef, batch_size=1)
    depth = predictor.image_depth(state, arrays)[0]
    _, std = predictor.uncertainty(state, arrays, jax.random.key(0), config.uncertainty_samples)
    depth_full = cv2.resize(depth, (width0, height0), interpolation=cv2.INTER_LINEAR)
    std_full = cv2.resize(std[0], (width0, height0), interpolation=cv2.INTER_LINEAR)
    png = np.clip(np.round(depth_full * 256.0), 0, 65535).astype(np.uint16)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), png):
        raise InputError(f"--out {str(out)!r} could not be written (use a .png path)")
    if args.figure:
        from ed_jax.eval.figures import save_result_figure

        embodied_full = cv2.resize(embodied, (width0, height0), interpolation=cv2.INTER_NEAREST)
        save_figure(args.figure, rgb, embodied_full, depth_full, std_full, config, text)
        del save_result_figure
    return {"depth": depth_full, "std": std_full, "embodied_depth": embodied, "text": text}


def save_figure(path, rgb, embodied, depth, std, config, text: str):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 12 * rgb.shape[0] / rgb.shape[1] * 2 + 0.6), layout="constrained")
    axes = fig.subplots(2, 2)
    panels = [
        ("RGB", rgb, None),
        ("embodied scene depth (m)", embodied, "depth"),
        ("predicted depth (m)", depth, "depth"),
        ("uncertainty: std of latent samples (m)", std, "std"),
    ]
    for ax, (name, value, kind) in zip(axes.ravel(), panels, strict=True):
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        if kind is None:
            ax.imshow(value)
            continue
        if kind == "depth":
            im = ax.imshow(
                np.ma.masked_less_equal(value, 0),
                cmap="turbo_r",
                vmin=0,
                vmax=config.model.max_depth,
            )
        else:
            im = ax.imshow(value, cmap="viridis")
        fig.colorbar(im, ax=ax, fraction=0.03, pad=0.01)
    if text:
        fig.suptitle(text[:160] + ("…" if len(text) > 160 else ""), fontsize=7)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--image", required=True)
    parser.add_argument("--camera", required=True, help="camera JSON or KITTI calibration")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--labels", help="Cityscapes label-id PNG")
    group.add_argument("--segmenter", help="onnx:PATH of a Cityscapes segmenter")
    parser.add_argument("--checkpoint", required=True, help="training workdir")
    parser.add_argument("--out", required=True, help="uint16 depth PNG (metres × 256)")
    parser.add_argument("--figure", help="optional figure PNG")
    parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI files)")
    args = parser.parse_args(argv)
    if not args.camera_height > 0:
        parser.error(f"--camera-height must be > 0, got {args.camera_height}")
    out = predict_depth(args)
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
