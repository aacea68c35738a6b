"""Evaluate a run: ``python -m experiments.evaluate --workdir DIR [--split S] --out m.json``.

The run's own data set (default; synthetic roads or KITTI Eigen, from ``DIR/config.json``)::

    python -m experiments.evaluate --workdir DIR [--split test|test_shifted|val] --out m.json

Rebuilds the model from ``DIR/config.json``, restores the newest checkpoint and
computes the metrics of the run's protocol (``data.eval_protocol``) on the
split. The output JSON records the protocol (crop, Garg variant, depth range),
the checkpoint step and the number of images. A KITTI run (``data.dataset=kitti_eigen``)
is scored on its prepared TFDS data set (splits ``test``, default, and ``train``; no
``test_shifted``): frames are cut to the KB crop and resized to the model's input as in
training, and the prediction is resized back to the crop and pasted into the full-resolution
ground truth (``data_pipelines.kitti.source.evaluate_kitti``); the JSON also records which
ground truth was scored (annotated maps; frames with only a raw scan are counted, not scored).

DDAD (a DGP root holding ``ddad.json`` or one ``scene_dataset*.json``)::

    python -m experiments.evaluate --workdir DIR --dataset ddad --ddad-root DIR \\
        [--segmenter espnetv2|onnx:PATH|files:DIR] [--split val] [--cameras CAMERA_01 ...] \\
        [--scenes NAME ...] [--masks DIR] [--batch-size 8] [--save-predictions DIR] \\
        --out m.json

Model inputs follow the checkpoint, not DDAD (``data_pipelines.ddad.run_evaluation``): the
image is resized to the model's input size, K with it, the embodied depth and text are
computed there as in training, and the prediction is resized to the LiDAR ground truth. The
JSON records the protocol, the input conventions, per-camera and pooled metrics, per-frame
metrics and the frame count.

Synthetic and KITTI Eigen results also hold ``"embodied_prior"`` ({metric: value}: the
embodied depth the model reads, scored with the same protocol, crop and depth range; KITTI
only for models with ESD), and the synthetic ones per-class abs_rel against the renderer's
true labels (``ed_jax.eval.per_class``): ``"per_class"`` and ``"embodied_prior_per_class"``
({road, sidewalk, building, vegetation, pole, person, car, truck: abs_rel}, null for a class
absent from the split) and ``"per_class_images"`` (images holding each class). Synthetic
results also hold ``"uncertainty"`` (AUSE and AURG of the latent-sample std for abs_rel and
rmse; ``ed_jax.eval.sparsification``, docs/uncertainty.md) and, for models with text,
``"text_branch"`` (the metrics of the depth decoded from the text's posterior mean alone) and
``"text_swapped"`` (the model's metrics when each example reads the next example's text), and
``"text_branch_swapped"`` (the text branch decoded from the next example's text: against
``"text_branch"``, what the sentences tell about their own image).

Real KITTI frames with LiDAR (raw and object layouts under ROOT, as ``embodied_eval`` finds
them)::

    python -m experiments.evaluate --workdir DIR --dataset kitti_frames --kitti-root ROOT \\
        [--labels-root DIR | --segmenter espnetv2|onnx:PATH] [--camera-height 1.65] \\
        --out m.json

Any trained run, inputs built as ``ed_jax.predict.DepthEstimator`` builds them (the frame's
calibration with the nominal plane), scored against the projected LiDAR with the Eigen
protocol (Garg crop, 1e-3–80 m; ``data_pipelines.kitti.run_frames_evaluation``). The JSON has
``"model"`` and ``"embodied_prior"`` ({metric: per-image mean}), ``"per_class"`` and
``"embodied_prior_per_class"`` ({class: abs_rel} on the pixels of each class of the labels the
inputs were built from: the segmenter's or the label files', not ground truth),
``"per_class_images"``, and ``"frames"`` (each frame's id, both metric dicts and both per-class
dicts).
"""

from __future__ import annotations

import argparse
import json
import pathlib

from data_pipelines.ddad.run_evaluation import (
    DDAD_BATCH_SIZE,
    DDAD_DEFAULT_SPLIT,
    evaluate_ddad_workdir,
)
from data_pipelines.kitti.run_frames_evaluation import evaluate_frames_workdir
from data_pipelines.kitti.source import KITTI_SPLITS
from data_pipelines.sources import open_source
from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.experiment.trained import evaluate_workdir, read_run_config

DATASETS = ("synthetic", "kitti_eigen", "ddad", "kitti_frames")
#: ``data.dataset`` of a run → its name for ``--dataset``.
TRAINED_DATASETS = {"synthetic_roads": "synthetic", "kitti_eigen": "kitti_eigen"}
#: Splits of the built-in synthetic roads that ``--split`` accepts (default: test).
SYNTHETIC_SPLITS = ("test", "test_shifted", "val")


_DDAD_ONLY = (
    "ddad_root",
    "cameras",
    "scenes",
    "masks",
    "batch_size",
    "save_predictions",
)
_FRAMES_ONLY = ("kitti_root", "labels_root", "camera_height")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", required=True)
    parser.add_argument(
        "--dataset",
        default=None,
        choices=DATASETS,
        help="default: the run's own data set (synthetic or kitti_eigen, from config.json)",
    )
    parser.add_argument(
        "--split",
        default=None,
        help=f"synthetic: one of {', '.join(SYNTHETIC_SPLITS)} (default test); kitti_eigen: "
        f"test (default) or train; ddad: a split of the DGP JSON (default {DDAD_DEFAULT_SPLIT})",
    )
    parser.add_argument("--out", default="metrics.json", help="output JSON path")
    ddad = parser.add_argument_group("DDAD (--dataset ddad)")
    ddad.add_argument("--ddad-root", default=None, help="DGP root or its scene dataset JSON")
    ddad.add_argument("--cameras", nargs="+", default=None, help="default: 01, 05, 06, 09")
    ddad.add_argument("--scenes", nargs="+", default=None, help="scene folder names to keep")
    ddad.add_argument("--masks", default=None, help="self-occlusion masks folder")
    ddad.add_argument(
        "--segmenter",
        default=None,
        help="espnetv2 (bundled; default when needed), onnx:PATH, files:DIR (ddad); "
        "espnetv2 or onnx:PATH with --dataset kitti_frames",
    )
    # Checked by evaluate_ddad_workdir (one line naming the value).
    ddad.add_argument("--batch-size", type=int, default=None, help=f"default {DDAD_BATCH_SIZE}")
    ddad.add_argument("--save-predictions", default=None, help="folder for <key>.npy depths")
    frames = parser.add_argument_group("KITTI frames with LiDAR (--dataset kitti_frames)")
    frames.add_argument("--kitti-root", default=None, help="raw and/or object layout folder")
    frames.add_argument("--labels-root", default=None, help="label maps (instead of --segmenter)")
    frames.add_argument(
        "--camera-height", type=float, default=None, help="nominal plane, metres (default 1.65)"
    )
    args = parser.parse_args(argv)

    out = pathlib.Path(args.out)
    dataset = args.dataset
    for only, owner in ((_DDAD_ONLY, "ddad"), (_FRAMES_ONLY, "kitti_frames")):
        given = [f"--{n.replace('_', '-')}" for n in only if getattr(args, n) is not None]
        if dataset != owner and given:
            raise InputError(
                f"{', '.join(given)} only apply to --dataset {owner}, got them with "
                f"--dataset {dataset or 'synthetic'}"
            )
    if dataset not in ("ddad", "kitti_frames") and args.segmenter is not None:
        raise InputError(
            f"--segmenter only applies to --dataset ddad or kitti_frames, got it with "
            f"--dataset {dataset or 'synthetic'}"
        )
    if dataset == "kitti_frames":
        if args.kitti_root is None:
            raise InputError("--kitti-root is required with --dataset kitti_frames, got none")
        if args.split is not None:
            raise InputError(
                f"--split does not apply to --dataset kitti_frames, got {args.split!r}"
            )
        result = evaluate_frames_workdir(
            args.workdir,
            args.kitti_root,
            labels_root=args.labels_root,
            segmenter=args.segmenter,
            camera_height=1.65 if args.camera_height is None else args.camera_height,
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        for name in ("model", "embodied_prior"):
            metrics = result[name]
            if metrics is None:  # a model without embodied depth has no prior
                continue
            print(
                f"kitti_frames {name} (step {result['step']}, {result['num_frames']} frames): "
                f"abs_rel {metrics['abs_rel']:.4f} rmse {metrics['rmse']:.3f} "
                f"d1 {metrics['d1']:.4f}"
            )
        prior_classes = result["embodied_prior_per_class"] or {}
        cells = [
            f"{name} {value:.3f}"
            + (f" / {prior_classes[name]:.3f}" if prior_classes.get(name) is not None else "")
            for name, value in result["per_class"].items()
            if value is not None
        ]
        print("kitti_frames per class abs_rel, model / prior: " + ", ".join(cells))
        print(f"-> {out}")
        return 0
    if dataset != "ddad":
        # The run's own data set: its config says which one (and where KITTI was built).
        config = read_run_config(args.workdir)
        source = open_source(config)
        trained = TRAINED_DATASETS[config.data.dataset]
        if dataset is not None and dataset != trained:
            raise InputError(
                f"--dataset {dataset} does not match the run: {args.workdir!r} was trained on "
                f"{trained}; leave --dataset out (or pass --dataset {trained} or ddad)"
            )
        dataset = trained
    if dataset in ("synthetic", "kitti_eigen"):
        split = args.split or "test"
        if dataset == "kitti_eigen":
            if split not in KITTI_SPLITS:
                raise InputError(
                    f"--split {split!r} is not a split of kitti_eigen, the run's data set "
                    f"(choose from {', '.join(KITTI_SPLITS)}; test_shifted and val exist only "
                    "for synthetic_roads)"
                )
            result = evaluate_workdir(args.workdir, source, split)
        else:
            if split not in SYNTHETIC_SPLITS:
                parser.error(
                    f"argument --split: invalid choice: {split!r} (choose from "
                    f"{', '.join(repr(s) for s in SYNTHETIC_SPLITS)})"
                )
            result = evaluate_workdir(args.workdir, source, split)
    else:
        if args.ddad_root is None:
            raise InputError("--ddad-root is required with --dataset ddad, got none")
        split = args.split or DDAD_DEFAULT_SPLIT
        result = evaluate_ddad_workdir(
            args.workdir,
            args.ddad_root,
            split=split,
            cameras=args.cameras,
            scenes=args.scenes,
            masks=args.masks,
            segmenter=args.segmenter or "espnetv2",  # the bundled model by default
            batch_size=DDAD_BATCH_SIZE if args.batch_size is None else args.batch_size,
            save_predictions=args.save_predictions,
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    if dataset in ("synthetic", "kitti_eigen"):
        metrics = result["metrics"]
        print(
            f"{split} (step {result['step']}, {result['num_images']} images, "
            f"{result['protocol']['name']}): abs_rel {metrics['abs_rel']:.4f} rmse "
            f"{metrics['rmse']:.3f} d1 {metrics['d1']:.4f} -> {out}"
        )
        if "embodied_prior" in result:
            prior = result["embodied_prior"]
            print(
                f"{split} embodied prior alone: abs_rel {prior['abs_rel']:.4f} rmse "
                f"{prior['rmse']:.3f} d1 {prior['d1']:.4f}"
            )
        if "text_branch" in result:
            text = result["text_branch"]
            print(
                f"{split} text branch alone (z = mu): abs_rel {text['abs_rel']:.4f} rmse "
                f"{text['rmse']:.3f} d1 {text['d1']:.4f}"
            )
        if "text_branch_swapped" in result:
            other = result["text_branch_swapped"]
            print(
                f"{split} text branch alone from the next example's text: abs_rel "
                f"{other['abs_rel']:.4f} silog {other['silog']:.2f} (own text: silog "
                f"{result['text_branch']['silog']:.2f})"
            )
        if "text_swapped" in result:
            swapped = result["text_swapped"]
            print(
                f"{split} with each example given the next one's text: abs_rel "
                f"{swapped['abs_rel']:.4f} rmse {swapped['rmse']:.3f} d1 {swapped['d1']:.4f}"
            )
        if "uncertainty" in result:
            u = result["uncertainty"]
            print(
                f"{split} uncertainty (latent-sample std): AUSE abs_rel "
                f"{u['abs_rel']['ause']:.4f} rmse {u['rmse']['ause']:.3f}; AURG abs_rel "
                f"{u['abs_rel']['aurg']:+.4f} rmse {u['rmse']['aurg']:+.3f}"
            )
        return 0
    rows = [*result["per_camera"].items(), ("pooled", result["pooled"])]
    for name, metrics in rows:
        print(
            f"ddad {split} {name} (step {result['step']}, {metrics['count']} frames): abs_rel "
            f"{metrics['abs_rel']:.4f} rmse {metrics['rmse']:.3f} d1 {metrics['d1']:.4f}"
        )
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    cli.run(main)
