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
ground truth (``experiments.train.evaluate_kitti``); the JSON also records which ground truth
was scored (annotated maps; frames with only a raw scan are counted, not scored).

DDAD (a DGP root holding ``ddad.json`` or one ``scene_dataset*.json``)::

    python -m experiments.evaluate --workdir DIR --dataset ddad --ddad-root DIR \\
        --segmenter onnx:PATH|files:DIR [--split val] [--cameras CAMERA_01 ...] \\
        [--scenes NAME ...] [--masks DIR] [--batch-size 8] [--save-predictions DIR] \\
        --out m.json

Model inputs follow the checkpoint, not DDAD: every camera image is resized to the model's
``model.image_size`` (cv2 INTER_AREA, as the DDAD builder does; DDAD's 1216×1936 is squeezed
to the model's aspect ratio when it differs), K is resized to match (half-pixel centres,
``resize_intrinsics``), the segmenter labels the full-resolution image and the labels are
resized (nearest) to the input size, and the embodied depth (five stages, road plane from
the camera's extrinsics) is computed at the input size with the resized K and capped at
``model.max_depth`` (the cap the model normalises its depth input by). The text is the
trainer's: caption and per-object depth sentences from the labels and the embodied depth
(``data_pipelines.derived_fields``), combined by the run's TD / DD switches
(``ed_jax.train.data_sources.combined_texts``) and encoded by the run's frozen text encoder
(``experiments.train.make_featurizer``). The image branch predicts depth at the input size;
the DDAD protocol (``ed_jax.eval.ddad_protocol``) resizes it bilinearly to the full-resolution
LiDAR ground truth (self-occlusion masked with ``--masks``), keeps depths in (1e-3, 200] m
without a crop and averages per image, per camera and pooled. The JSON records the protocol,
the input conventions, per-camera and pooled metrics, per-frame metrics and the frame count.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence

import numpy as np

from ed_jax import cli
from ed_jax.errors import InputError, read_json_file
from experiments.configs import config_from_dict

DATASETS = ("synthetic", "kitti_eigen", "ddad")
#: ``--dataset`` names of the data sets a run can be trained on (config ``data.dataset``).
TRAINED_DATASETS = {"synthetic_roads": "synthetic", "kitti_eigen": "kitti_eigen"}
#: Splits of the built-in synthetic roads that ``--split`` accepts (default: test).
SYNTHETIC_SPLITS = ("test", "test_shifted", "val")
#: Default DDAD split.
DDAD_DEFAULT_SPLIT = "val"
#: Frames per prediction batch on DDAD (segmentation, text encoding and the image branch).
DDAD_BATCH_SIZE = 8


def read_run_config(workdir: pathlib.Path):
    """The ``ExperimentConfig`` of a training workdir (its ``config.json``)."""
    config_path = pathlib.Path(workdir) / "config.json"
    if not config_path.is_file():
        raise InputError(f"{config_path} not found: is {str(workdir)!r} a training workdir?")
    try:
        return config_from_dict(read_json_file(config_path, what="run config"))
    except InputError as error:
        if str(config_path) in str(error):
            raise
        raise InputError(f"run config {str(config_path)!r}: {error}") from None


def load_trained(workdir: pathlib.Path):
    """(Run, restored state, config) of the newest checkpoint in ``workdir``."""
    from experiments.train import Run, enable_compilation_cache

    config = read_run_config(workdir)
    enable_compilation_cache()
    run = Run(config)
    checkpointer = run.checkpointer(workdir)
    try:
        if checkpointer.latest_step() is None:
            raise InputError(f"no checkpoint in {str(workdir / 'checkpoints')!r}")
        restored = checkpointer.restore(run.state)
    finally:
        checkpointer.close()
    return run, restored.state, config


def evaluate_workdir(workdir, split: str = "test") -> dict:
    """Metrics of the newest checkpoint of ``workdir`` on ``split`` of the run's data set."""
    from experiments.train import evaluate_arrays, load_split, make_featurizer

    if split not in ("train", "val", "test", "test_shifted"):
        raise InputError(f"split must be train, val, test or test_shifted, got {split!r}")
    workdir = pathlib.Path(workdir)
    if read_run_config(workdir).data.dataset == "kitti_eigen":
        return evaluate_kitti_workdir(workdir, split)
    run, state, config = load_trained(workdir)
    arrays = load_split(config, split, make_featurizer(config))
    result, _ = evaluate_arrays(run, state, arrays)
    result["split"] = split
    result["step"] = int(state.step)
    result["workdir"] = str(workdir)
    return result


def evaluate_kitti_workdir(workdir, split: str = "test") -> dict:
    """KITTI Eigen metrics of the newest checkpoint of a run trained on ``kitti_eigen``.

    Returns:
      ``experiments.train.evaluate_kitti``'s result plus "split", "step" and "workdir".

    Raises:
      ValueError: ``split`` is not a kitti_eigen split (train, test), or the data set lacks
        it or a field the model reads (checked before the checkpoint is restored).
    """
    from ed_jax.train import kitti_source
    from experiments.train import evaluate_kitti, load_kitti, make_featurizer

    workdir = pathlib.Path(workdir)
    config = read_run_config(workdir)
    kitti_source.check_dataset(config.data, config.model, (split,))
    run, state, config = load_trained(workdir)
    result, _, _ = evaluate_kitti(run, state, load_kitti(config, split, make_featurizer(config)))
    result["split"] = split
    result["step"] = int(state.step)
    result["workdir"] = str(workdir)
    return result


# ------------------------------------------------------------------------------------ DDAD


def needs_labels(model_config) -> bool:
    """Whether the model reads anything computed from labels (embodied depth or text)."""
    return bool(model_config.use_esd or model_config.uses_text)


def ddad_model_inputs(
    frames, config, *, segmenter=None, featurizer=None, text_batch_size: int | None = None
) -> dict:
    """The image-branch inputs of DDAD frames at the checkpoint's input size.

    Args:
      frames: ``DdadFrame`` objects (``data_pipelines.ddad.iter_ddad_frames``).
      config: the run's ``ExperimentConfig`` (``model.image_size``, ``model.max_depth``,
        ``model.use_td`` / ``use_dd``).
      segmenter: a ``Segmenter`` giving Cityscapes label ids of the full-resolution image;
        required when :func:`needs_labels` (otherwise the embodied depth is all 0, unread).
      featurizer: the run's frozen ``TextFeaturizer`` (``make_featurizer(config)``);
        required for models with text.
      text_batch_size: texts per encoder call (default: all frames); a fixed value keeps
        one compiled encoder program across calls with fewer frames.

    Returns:
      {"image": uint8 [N, H, W, 3], "embodied_depth": float32 [N, H, W] metres (0 = invalid),
      "labels": uint8 [N, H, W]} at (H, W) = ``model.image_size``, plus for models with text
      "caption", "depth_text", "text" ([N] str) and "text_feature" float32 [N, F].

    Raises:
      ValueError: if a needed segmenter or featurizer is missing.
    """
    from data_pipelines.ddad.embodied import frame_embodied_stages, resize_labels
    from data_pipelines.ddad.frames import resize_rgb
    from data_pipelines.derived_fields import compute_text_fields

    model = config.model
    size = tuple(model.image_size)
    frames = list(frames)
    if needs_labels(model) and segmenter is None:
        raise InputError(
            "segmenter is required: the model reads embodied depth or text, which need labels "
            "(pass --segmenter onnx:PATH or files:DIR), got None"
        )
    if model.uses_text and featurizer is None:
        raise InputError("featurizer is required for a model with text, got None")
    n = len(frames)
    images = np.zeros((n, *size, 3), np.uint8)
    embodied = np.zeros((n, *size), np.float32)
    labels = np.zeros((n, *size), np.uint8)
    captions, depth_texts = [], []
    for i, frame in enumerate(frames):
        if segmenter is None:
            images[i] = frame.load_image(size)
            continue
        full = frame.load_image()
        images[i] = resize_rgb(full, size)  # what frame.load_image(size) does, decoded once
        labels[i] = resize_labels(segmenter.segment(full, image_path=str(frame.image_path)), size)
        stages = frame_embodied_stages(frame, labels[i], size, max_depth=model.max_depth)
        embodied[i] = stages.scene
        if model.uses_text:
            fields = compute_text_fields({"labels": labels[i]}, embodied[i])
            captions.append(fields["caption"])
            depth_texts.append(fields["depth_text"])
    out = {"image": images, "embodied_depth": embodied, "labels": labels}
    if model.uses_text:
        from ed_jax.text.text_features import encode_texts
        from ed_jax.train.data_sources import combined_texts

        texts = combined_texts(
            {"caption": captions, "depth_text": depth_texts},
            use_caption=model.use_td,
            use_depth=model.use_dd,
            tokenizer=featurizer.tokenizer,
        )
        out["caption"] = np.asarray(captions, dtype=str)
        out["depth_text"] = np.asarray(depth_texts, dtype=str)
        out["text"] = np.asarray(texts, dtype=str)
        # Encoded without the trainer's .npz cache: these texts come from a fresh
        # segmentation of each frame, so a cache would only add one file per batch.
        out["text_feature"] = encode_texts(
            featurizer.encoder, featurizer.tokenizer, texts, batch_size=text_batch_size or max(n, 1)
        )
    return out


class BatchedDdadPredictions:
    """A ``predict(image, K, frame)`` callback for ``evaluate_predictions`` that batches.

    ``evaluate_predictions`` asks for one frame at a time, in the order of ``frames``; the
    first request of a batch prepares the inputs of the next ``batch_size`` frames
    (:func:`ddad_model_inputs`) and runs the image branch on them at once (one compiled
    program; the last batch is padded by the predictor).

    Args:
      run, state, config: the restored run (``load_trained``).
      frames: all frames, in evaluation order.
      segmenter, featurizer: as in :func:`ddad_model_inputs`.
      batch_size: frames per batch.
      save_dir: when given, each prediction [H, W] float32 metres is written to
        ``save_dir/<scene>/<sample>/<camera>.npy``.
    """

    def __init__(
        self,
        run,
        state,
        config,
        frames,
        *,
        segmenter=None,
        featurizer=None,
        batch_size: int = DDAD_BATCH_SIZE,
        save_dir=None,
    ):
        from ed_jax.eval.inference import Predictor

        if not isinstance(batch_size, int) or batch_size < 1:
            raise InputError(f"batch_size must be an int >= 1, got {batch_size!r}")
        self.state, self.config = state, config
        self.frames = list(frames)
        self.segmenter, self.featurizer = segmenter, featurizer
        self.batch_size = min(batch_size, max(len(self.frames), 1))
        self.predictor = Predictor(run.graphdef, batch_size=self.batch_size)
        self.save_dir = None if save_dir is None else pathlib.Path(save_dir)
        self._index = {frame.key: i for i, frame in enumerate(self.frames)}
        self._ready: dict[str, np.ndarray] = {}
        self.texts: dict[str, str] = {}

    def _predict_batch(self, start: int) -> None:
        batch = self.frames[start : start + self.batch_size]
        inputs = ddad_model_inputs(
            batch,
            self.config,
            segmenter=self.segmenter,
            featurizer=self.featurizer,
            text_batch_size=self.batch_size,
        )
        depth = self.predictor.image_depth(self.state, inputs)  # [B, H, W] metres
        for i, frame in enumerate(batch):
            self._ready[frame.key] = depth[i]
            if "text" in inputs:
                self.texts[frame.key] = str(inputs["text"][i])
            if self.save_dir is not None:
                path = self.save_dir / f"{frame.key}.npy"
                path.parent.mkdir(parents=True, exist_ok=True)
                np.save(path, depth[i].astype(np.float32), allow_pickle=False)

    def __call__(self, image, K, frame) -> np.ndarray:
        if frame.key not in self._ready:
            if frame.key not in self._index:
                raise InputError(f"frame {frame.key!r} is not one of the frames to predict")
            self._predict_batch(self._index[frame.key])
        return self._ready.pop(frame.key)


def evaluate_ddad_workdir(
    workdir,
    ddad_root,
    *,
    split: str = DDAD_DEFAULT_SPLIT,
    cameras: Sequence[str] | None = None,
    scenes: Sequence[str] | None = None,
    masks=None,
    segmenter: str | None = None,
    batch_size: int = DDAD_BATCH_SIZE,
    save_predictions=None,
) -> dict:
    """DDAD metrics (per camera and pooled) of the newest checkpoint of ``workdir``.

    Args:
      workdir: a training run directory (``config.json`` and ``checkpoints/``).
      ddad_root: DGP root (``ddad_train_val/``) or its scene dataset JSON.
      split: DDAD split ("val" for the benchmark; any split of the JSON).
      cameras: cameras to evaluate (default: the benchmark's CAMERA_01, 05, 06, 09).
      scenes: optional scene folder names to keep.
      masks: folder of self-occlusion masks applied to the ground truth (the benchmark does).
      segmenter: "onnx:PATH" (ESPNetv2-style, at DDAD's 1024×640) or "files:DIR" of label
        maps; required when the model reads embodied depth or text.
      batch_size: frames per prediction batch.
      save_predictions: folder for the predictions (``<scene>/<sample>/<camera>.npy``).

    Returns:
      {"dataset": "ddad", "protocol", "per_camera", "pooled", "skipped", "frames" (per-frame
      metrics by key), "num_frames", "texts" (each frame's T_combined; empty without text),
      "split", "cameras", "scenes", "masks", "segmenter", "input" (the input conventions),
      "step", "workdir"}.
    """
    from data_pipelines.ddad.evaluation import evaluate_predictions
    from ed_jax.eval.ddad_protocol import DDAD_CAMERAS
    from experiments.ddad_embodied import build_segmenter, load_frames
    from experiments.train import make_featurizer

    cameras = tuple(DDAD_CAMERAS if cameras is None else cameras)
    workdir = pathlib.Path(workdir)
    if not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size must be an int >= 1, got {batch_size!r}")
    # Every user error is found before the checkpoint is restored (seconds of compiling).
    if segmenter is None and needs_labels(read_run_config(workdir).model):
        raise InputError(
            "segmenter is required (onnx:PATH or files:DIR): the model of "
            f"{str(workdir)!r} reads embodied depth or text, which need labels; got None"
        )
    frames = load_frames(ddad_root, split, cameras, masks=masks, scenes=scenes)
    segmenter_fn = None if segmenter is None else build_segmenter(segmenter, frames)
    run, state, config = load_trained(workdir)
    featurizer = make_featurizer(config)
    predict = BatchedDdadPredictions(
        run,
        state,
        config,
        frames,
        segmenter=segmenter_fn,
        featurizer=featurizer,
        batch_size=batch_size,
        save_dir=save_predictions,
    )
    size = tuple(config.model.image_size)
    result = evaluate_predictions(frames, predict, input_size=size)
    return {
        "dataset": "ddad",
        **result,
        "num_frames": len(frames),
        "texts": predict.texts,
        "split": split,
        "cameras": list(cameras),
        "scenes": None if scenes is None else list(scenes),
        "masks": None if masks is None else str(masks),
        "segmenter": segmenter,
        "input": {
            "image_size": list(size),
            "image_resize": "cv2.INTER_AREA from the full resolution",
            "intrinsics": "resize_intrinsics (half-pixel centres)",
            "labels": "segmented at full resolution, nearest resize to image_size",
            "embodied_depth": (
                f"scene stage at image_size, road plane from the extrinsics, cap "
                f"{config.model.max_depth} m"
                if config.model.use_esd
                else "unused (use_esd off)"
            ),
            "text": (
                f"caption {'on' if config.model.use_td else 'off'}, depth sentences "
                f"{'on' if config.model.use_dd else 'off'}, encoder {config.text.preset}"
                if config.model.uses_text
                else "unused (no text)"
            ),
        },
        "step": int(state.step),
        "workdir": str(workdir),
    }


# ------------------------------------------------------------------------------------ CLI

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
    ddad.add_argument("--segmenter", default=None, help="onnx:PATH or files:DIR")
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
        trained = TRAINED_DATASETS[read_run_config(args.workdir).data.dataset]
        if dataset is not None and dataset != trained:
            raise InputError(
                f"--dataset {dataset} does not match the run: {args.workdir!r} was trained on "
                f"{trained}; leave --dataset out (or pass --dataset {trained} or ddad)"
            )
        dataset = trained
    if dataset in ("synthetic", "kitti_eigen"):
        split = args.split or "test"
        if dataset == "kitti_eigen":
            from ed_jax.train.kitti_source import KITTI_SPLITS

            if split not in KITTI_SPLITS:
                raise InputError(
                    f"--split {split!r} is not a split of kitti_eigen, the run's data set "
                    f"(choose from {', '.join(KITTI_SPLITS)}; test_shifted and val exist only "
                    "for synthetic_roads)"
                )
            result = evaluate_kitti_workdir(args.workdir, split)
        else:
            if split not in SYNTHETIC_SPLITS:
                parser.error(
                    f"argument --split: invalid choice: {split!r} (choose from "
                    f"{', '.join(repr(s) for s in SYNTHETIC_SPLITS)})"
                )
            result = evaluate_workdir(args.workdir, split)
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
            segmenter=args.segmenter,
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
