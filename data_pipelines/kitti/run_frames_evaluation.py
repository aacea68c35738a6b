"""A trained run on real KITTI frames with LiDAR: the model against its own embodied prior.

``python -m experiments.evaluate --workdir DIR --dataset kitti_frames --kitti-root ROOT``
scores every frame :func:`data_pipelines.kitti.embodied_eval.load_kitti_frames` finds under
ROOT (raw and object layouts) against its projected LiDAR with the KITTI Eigen protocol
(Garg crop on the full-resolution ground truth, depth 1e-3–80 m:
``ed_jax.eval.protocols.KITTI_GARG_FULL``).

The inputs are built the way `ed_jax.predict.DepthEstimator` builds them for any image: the
frame's own calibration with the nominal plane (``camera_height`` metres under rectified
camera 0, a level camera, moved to image_02's origin), the labels of the segmenter or the
label files, the whole image resized to the model's input (the KB crop first for a run
trained on KITTI Eigen), and the prediction resized back to the image. The embodied prior
is the embodied depth the network read (at its input size, resized to the image by nearest
neighbour, as ``Prediction.embodied_depth``), scored with the same protocol, so the two rows
say whether the network improves on its own input on frames it never saw.

Per class (``ed_jax.eval.per_class``: road, sidewalk, building, ...), both rows are also scored
on the pixels of each class of the labels the inputs were built from: the segmenter's, not
ground truth, so a class's number mixes its pixels with the segmenter's mistakes. It still says
where on real frames the network loses to its prior.
"""

from __future__ import annotations

import pathlib
from collections.abc import Callable

from data_pipelines.kitti.embodied_eval import kitti_segmenter, load_kitti_frames
from data_pipelines.kitti.frames import load_ground_truth, read_rgb
from ed_jax.embodied.plane_choice import KITTI_CAMERA_HEIGHT
from ed_jax.errors import InputError
from ed_jax.eval.crops import crop_mask
from ed_jax.eval.metrics import MetricAverager
from ed_jax.eval.per_class import PerClassAverager, score_per_class
from ed_jax.eval.protocols import KITTI_GARG_FULL, evaluate_image
from ed_jax.eval.sparsification import protocol_sparsification
from ed_jax.predict import DepthEstimator, image_segmenter

#: The protocol of this evaluation (Garg crop, full-resolution ground truth, 1e-3–80 m).
FRAMES_PROTOCOL = KITTI_GARG_FULL


def frames_segmenter(kitti_root, *, labels_root=None, segmenter: str | None = None):
    """Label files under ``labels_root`` or a segmenter spec (``espnetv2``, ``onnx:PATH``;
    the bundled ESPNetv2 when neither is given), as ``experiments.embodied_eval`` reads them."""
    if labels_root is not None and segmenter is not None:
        raise InputError(
            f"give --labels-root or --segmenter, not both; got {str(labels_root)!r} and "
            f"{segmenter!r}"
        )
    if labels_root is not None:
        return kitti_segmenter(kitti_root, labels_root=labels_root), f"files:{labels_root}"
    spec = segmenter or "espnetv2"
    return image_segmenter(spec), spec  # predict's parser: the spec is checked there


def evaluate_frames_workdir(
    workdir,
    kitti_root,
    *,
    labels_root=None,
    segmenter: str | None = None,
    camera_height: float = KITTI_CAMERA_HEIGHT,
    log: Callable[[str], None] | None = None,
) -> dict:
    """The newest checkpoint of ``workdir`` and its embodied prior on KITTI frames with LiDAR.

    Args:
      workdir: a training run directory (any data set it was trained on).
      kitti_root: folder holding raw and/or object layout frames.
      labels_root: label maps at each image's path relative to ``kitti_root``, or None.
      segmenter: ``espnetv2`` (default) or ``onnx:PATH`` when ``labels_root`` is None.
      camera_height: nominal plane, metres above the road in rectified camera 0's frame.
      log: optional progress lines (one per frame).

    Returns:
      {"dataset": "kitti_frames", "kitti_root", "workdir", "step", "protocol", "input",
      "num_frames", "model": {metric: per-image mean}, "embodied_prior": {metric: per-image
      mean} (null for a model without embodied depth), "uncertainty" (AUSE / AURG of the
      latent-sample std for abs_rel and rmse, ``ed_jax.eval.sparsification``: per frame,
      then averaged), "per_class" and "embodied_prior_per_class" ({class: abs_rel, per-image
      mean over the frames holding the class in the labels the inputs were built from, or
      None}; the prior's null without embodied depth), "per_class_images" ({class: frames}),
      "frames": [{"id", "group", "ground_truth", "model", "embodied_prior", "per_class",
      "embodied_prior_per_class"}], "skipped": [{"id", "reason"}]} (frames with no valid
      LiDAR pixel in the crop are skipped).

    Raises:
      InputError: a bad root, label folder or segmenter, a workdir without a checkpoint, or
        no frame with LiDAR in the crop.
    """
    if not camera_height > 0:
        raise InputError(f"camera height must be > 0, got {camera_height}")
    kitti_root = pathlib.Path(kitti_root)
    frames = load_kitti_frames(kitti_root)
    labeller, label_source = frames_segmenter(
        kitti_root, labels_root=labels_root, segmenter=segmenter
    )
    estimator = DepthEstimator.from_checkpoint(workdir, log=log)
    protocol = FRAMES_PROTOCOL
    model_avg, prior_avg = MetricAverager(), MetricAverager()
    model_class_avg, prior_class_avg = PerClassAverager(), PerClassAverager()
    # A model without ESD (Table 6 row 1) reads no embodied depth: it has no prior to beat.
    has_prior = estimator.config.model.use_esd
    records, skipped = [], []
    uncertainty_inputs = ([], [], [])  # depth, std, gt per scored frame
    for frame in frames:
        rgb = read_rgb(frame.image_path)
        gt = load_ground_truth(frame, rgb.shape[:2])
        valid = (gt > protocol.min_depth) & (gt < protocol.max_depth)
        if not (valid & crop_mask(protocol.crop, *gt.shape)).any():
            skipped.append({"id": frame.frame_id, "reason": "no LiDAR depth inside the crop"})
            continue
        labels = labeller.segment(rgb, image_path=str(frame.image_path))
        # The KITTI calibration with the nominal plane, exactly as DepthEstimator.predict
        # builds a KittiCalibration's camera.
        out = estimator.predict(rgb, frame.calibration, labels=labels, camera_height=camera_height)
        model = evaluate_image(protocol, out.depth, gt)
        prior = evaluate_image(protocol, out.embodied_depth, gt) if has_prior else None
        model_classes = score_per_class(protocol, [out.depth], [gt], [labels]).result()
        prior_classes = (
            score_per_class(protocol, [out.embodied_depth], [gt], [labels]).result()
            if has_prior
            else None
        )
        model_avg.add(model)
        model_class_avg.add_scores(model_classes)
        if has_prior:
            prior_avg.add(prior)
            prior_class_avg.add_scores(prior_classes)
        for store, array in zip(uncertainty_inputs, (out.depth, out.std, gt), strict=True):
            store.append(array)
        records.append(
            {
                "id": frame.frame_id,
                "group": frame.group,
                "ground_truth": frame.gt_kind,
                "model": model,
                "embodied_prior": prior,
                "per_class": model_classes,
                "embodied_prior_per_class": prior_classes,
            }
        )
        if log is not None:
            log(
                f"{frame.frame_id}: abs_rel model {model['abs_rel']:.4f}"
                + (f" prior {prior['abs_rel']:.4f}" if has_prior else "")
            )
    if not records:
        raise InputError(f"no KITTI frame under {str(kitti_root)!r} has LiDAR inside the crop")
    config = estimator.config
    return {
        "dataset": "kitti_frames",
        "kitti_root": str(kitti_root),
        "workdir": str(workdir),
        "step": int(estimator.state.step),
        "protocol": protocol.describe(),
        "input": {
            "plane": "nominal",
            "camera_height": camera_height,
            "labels": label_source,
            "image_size": list(config.model.image_size),
            "trained_on": config.data.dataset,
            "model_reads_embodied_depth": bool(config.model.use_esd),
            "embodied_prior": "the model's embodied-depth input, nearest-resized to the image",
        },
        "num_frames": len(records),
        "model": model_avg.result(),
        "embodied_prior": prior_avg.result() if has_prior else None,
        "uncertainty": protocol_sparsification(protocol, *uncertainty_inputs, with_curves=False),
        "per_class": model_class_avg.result(),
        "embodied_prior_per_class": prior_class_avg.result() if has_prior else None,
        "per_class_images": dict(model_class_avg.counts),
        "frames": records,
        "skipped": skipped,
    }
