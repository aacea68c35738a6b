"""A trained run scored on DDAD: its inputs built at the checkpoint's resolution, the DDAD protocol.

Model inputs follow the checkpoint, not DDAD: every camera image is resized to the model's
``model.image_size`` (cv2 INTER_AREA, as the DDAD builder does; DDAD's 1216×1936 is squeezed
to the model's aspect ratio when it differs), K is resized to match (half-pixel centres,
``resize_intrinsics``), the segmenter labels the full-resolution image and the labels are
resized (nearest) to the input size, and the embodied depth (five stages, road plane from
the camera's extrinsics) is computed at the input size with the resized K and capped at
``model.max_depth`` (the cap the model normalises its depth input by). The text is the
trainer's: caption and per-object depth sentences from the labels and the embodied depth
(``data_pipelines.synthetic.derived_fields``), combined by the run's TD / DD switches
(``ed_jax.text.featurizer.combined_texts``) and encoded by the run's frozen text encoder.
The image branch predicts depth at the input size; the DDAD protocol
(``ed_jax.eval.ddad_protocol``) resizes it bilinearly to the full-resolution LiDAR ground
truth (self-occlusion masked with ``masks``), keeps depths in (1e-3, 200] m without a crop
and averages per image, per camera and pooled.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

import numpy as np

from data_pipelines.ddad.embodied_eval import build_segmenter, load_frames
from data_pipelines.ddad.evaluation import evaluate_predictions
from ed_jax.errors import InputError
from ed_jax.eval.ddad_protocol import DDAD_CAMERAS
from ed_jax.eval.inference import Predictor
from ed_jax.experiment.trained import load_trained, read_run_config
from ed_jax.model_inputs import model_inputs
from ed_jax.text.featurizer import make_featurizer

#: Default DDAD split.
DDAD_DEFAULT_SPLIT = "val"
#: Frames per prediction batch on DDAD (segmentation, text encoding and the image branch).
DDAD_BATCH_SIZE = 8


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
    texts = []
    tokenizer = featurizer.tokenizer if model.uses_text else None
    for i, frame in enumerate(frames):
        if segmenter is None:
            images[i] = frame.load_image(size)
            continue
        full = frame.load_image()
        inputs = model_inputs(
            full,
            frame.intrinsics(),
            frame.plane_normal,
            frame.plane_offset,
            segmenter.segment(full, image_path=str(frame.image_path)),
            model,
            tokenizer=tokenizer,
        )
        images[i], labels[i] = inputs["image"], inputs["labels"]
        embodied[i] = inputs["embodied_depth"]
        if model.uses_text:
            captions.append(inputs["caption"])
            depth_texts.append(inputs["depth_text"])
            texts.append(inputs["text"])
    out = {"image": images, "embodied_depth": embodied, "labels": labels}
    if model.uses_text:
        out["caption"] = np.asarray(captions, dtype=str)
        out["depth_text"] = np.asarray(depth_texts, dtype=str)
        out["text"] = np.asarray(texts, dtype=str)
        # Encoded without the trainer's .npz cache: these texts come from a fresh
        # segmentation of each frame, so a cache would only add one file per batch.
        # Features of the frozen encoder, or token ids for a trained one.
        out["text_feature"] = featurizer.encode(texts, batch_size=text_batch_size or max(n, 1))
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
    cameras = tuple(DDAD_CAMERAS if cameras is None else cameras)
    workdir = pathlib.Path(workdir)
    if not isinstance(batch_size, int) or batch_size < 1:
        raise InputError(f"batch_size must be an int >= 1, got {batch_size!r}")
    # Every user error is found before the checkpoint is restored (seconds of compiling).
    if segmenter is None and needs_labels(read_run_config(workdir).model):
        raise InputError(
            "segmenter is required (espnetv2, onnx:PATH or files:DIR): the model of "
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
