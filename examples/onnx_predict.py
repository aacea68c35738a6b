"""Metric depth of one image from an exported ONNX model, the network run by onnxruntime.

    python examples/onnx_predict.py --model model.onnx --image frame.png \
        --camera 2011_09_26/ --out depth.png [--labels labels.png | --segmenter onnx:PATH]

What each part needs:

- the network (``model.onnx`` from ``python -m experiments.export --format onnx``):
  ``onnxruntime`` and ``numpy`` only; no JAX, no jax2onnx.
- its inputs, built as in training: ``ed_jax`` (with its own dependencies: jax, opencv,
  numba, tokenizers, ...). `ed_jax.predict.read_frame` reads the image, the camera (JSON
  camera file, KITTI object calibration or KITTI raw date folder) and the Cityscapes labels
  (``--labels`` PNG, or a segmenter run by onnxruntime: ``--segmenter espnetv2``, the default,
  is the ESPNetv2 model that ships inside ed_jax; ``onnx:PATH`` any other);
  `ed_jax.predict.frame_inputs` resizes the image to the model's size and computes the
  embodied depth (and, for a model with text, the caption and depth sentences) there.
- the text feature, for a model with text (``uses_text`` in ``model.onnx.json``): the run's
  frozen text encoder, which is JAX code in ed_jax (`ed_jax.text.featurizer.make_featurizer`
  on the run's config, then `ed_jax.text.text_features.encode_texts`); it is not part of the
  ONNX file. A run whose config names CLIP weights (``text.weights``, the ``paper`` preset)
  needs that weights file at the same path.

The run's config comes from the sidecar ``model.onnx.json`` that the export wrote. The
output is KITTI's depth format, a uint16 PNG of metres × 256 (0 = invalid), at the input
image's resolution (outside the KB crop 0 for a run trained on KITTI Eigen), as
``python -m experiments.predict`` writes it.
"""

from __future__ import annotations

import argparse
import pathlib

import cv2
import numpy as np
import onnxruntime as ort

from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.experiment.config import config_from_dict
from ed_jax.export import read_sidecar
from ed_jax.geometry.kb_crop import KB_CROP_HW, uncrop_kb
from ed_jax.predict import frame_inputs, read_camera, read_frame, write_depth_png


def _frame_without_labels(image, camera, camera_height: float) -> dict:
    """A `read_frame` frame with no labels, for a model that reads neither depth nor text."""
    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"--image {str(image)!r} is not a readable image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    K, normal, offset, _ = read_camera(pathlib.Path(camera), camera_height)
    return {"rgb": rgb, "K": K, "plane_normal": normal, "plane_offset": offset, "labels": None}


def predict(model, image, camera, *, labels=None, segmenter="espnetv2", camera_height=1.65) -> dict:
    """{"depth": float32 [H, W] metres at the image's size, "inputs": the model inputs}."""
    meta = read_sidecar(model)
    if meta.get("format") != "onnx":
        raise InputError(f"--model {str(model)!r}: its sidecar says format {meta.get('format')!r}")
    config = config_from_dict(meta["config"])
    if config.model.use_esd or config.model.uses_text:
        frame = read_frame(
            image, camera, labels=labels, segmenter=segmenter, camera_height=camera_height
        )
    else:  # an image-only model (Table 6 row 1): no labels needed, none computed
        frame = _frame_without_labels(image, camera, camera_height)
    featurizer = None
    if meta["uses_text"]:
        from ed_jax.text.featurizer import make_featurizer
        from ed_jax.text.text_features import encode_texts

        featurizer = make_featurizer(config)
    inputs = frame_inputs(
        frame, config, tokenizer=None if featurizer is None else featurizer.tokenizer
    )
    feed = {"image": inputs["image"][None], "embodied_depth": inputs["embodied_depth"][None]}
    if featurizer is not None:
        feed["text_feature"] = encode_texts(
            featurizer.encoder, featurizer.tokenizer, [inputs["text"]], batch_size=1
        )
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    depth = session.run(["depth"], feed)[0][0]  # [h, w] metres at the model's size
    height0, width0 = frame["rgb"].shape[:2]
    target_hw = KB_CROP_HW if meta["crop"] == "kb" else (height0, width0)
    depth = cv2.resize(depth, target_hw[::-1], interpolation=cv2.INTER_LINEAR)
    if meta["crop"] == "kb":
        depth = uncrop_kb(depth, (height0, width0))
    return {"depth": depth, "inputs": inputs}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="ONNX file from experiments.export")
    parser.add_argument("--image", required=True)
    parser.add_argument("--camera", required=True, help="camera JSON or KITTI calibration")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--labels", help="Cityscapes label-id PNG")
    group.add_argument(
        "--segmenter",
        default="espnetv2",
        help="espnetv2 (bundled, default) or onnx:PATH of a Cityscapes segmenter",
    )
    parser.add_argument("--out", required=True, help="uint16 depth PNG (metres × 256)")
    parser.add_argument("--camera-height", type=float, default=1.65, help="metres (KITTI files)")
    args = parser.parse_args(argv)
    if not pathlib.Path(args.model).is_file():
        raise InputError(f"--model {args.model!r} is not a file")
    out = predict(
        args.model,
        args.image,
        args.camera,
        labels=args.labels,
        segmenter=args.segmenter,
        camera_height=args.camera_height,
    )
    write_depth_png(args.out, out["depth"])
    valid = out["depth"][out["depth"] > 0]
    print(
        f"depth {out['depth'].shape[1]}x{out['depth'].shape[0]}: {valid.min():.2f}–"
        f"{valid.max():.2f} m, median {np.median(valid):.2f} m -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    cli.run(main)
