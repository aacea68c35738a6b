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
from data_pipelines.kitti.source import KITTI_SPLITS
from data_pipelines.sources import open_source
from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.experiment.trained import evaluate_workdir, read_run_config

DATASETS = ("synthetic", "kitti_eigen", "ddad")
#: ``data.dataset`` of a run → its name for ``--dataset``.
TRAINED_DATASETS = {"synthetic_roads": "synthetic", "kitti_eigen": "kitti_eigen"}
#: Splits of the built-in synthetic roads that ``--split`` accepts (default: test).
SYNTHETIC_SPLITS = ("test", "test_shifted", "val")


_DDAD_ONLY = (
    "ddad_root",
    "cameras",
    "scenes",
    "masks",
    "segmenter",
    "batch_size",
    "save_predictions",
)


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
        help="espnetv2 (bundled; default when needed), onnx:PATH, files:DIR",
    )
    # Checked by evaluate_ddad_workdir (one line naming the value).
    ddad.add_argument("--batch-size", type=int, default=None, help=f"default {DDAD_BATCH_SIZE}")
    ddad.add_argument("--save-predictions", default=None, help="folder for <key>.npy depths")
    args = parser.parse_args(argv)

    out = pathlib.Path(args.out)
    dataset = args.dataset
    if dataset != "ddad":
        given = [
            f"--{name.replace('_', '-')}" for name in _DDAD_ONLY if getattr(args, name) is not None
        ]
        if given:
            raise InputError(
                f"{', '.join(given)} only apply to --dataset ddad, got them with "
                f"--dataset {dataset or 'synthetic'}"
            )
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
