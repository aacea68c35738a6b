"""Scoring the five embodied depth stages against LiDAR, for any dataset (paper Tables 2-4).

A dataset adapter (``data_pipelines.kitti.embodied_eval``, ``data_pipelines.ddad.embodied_eval``)
turns its frames into :class:`PreparedFrame` records (image, labels, ground truth, K, road
plane); :func:`evaluate_prepared` computes the stages of each and accumulates, per stage, over
the pixels where both the stage and the ground truth are valid (0 < gt <= max_depth):
``pixels``, ``within_5`` / ``within_10`` (fraction with |d - gt| / gt below 5 % / 10 %),
``abs_rel`` and ``rmse`` (metres). Pooled numbers weigh every pixel the same.
:func:`markdown_tables` prints them as the paper's tables and :func:`save_frame_figures`
draws the paper's Figs. 2-3 for one frame.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable, Iterable

import numpy as np

from ed_jax.embodied.accuracy import ErrorSums, error_sums
from ed_jax.embodied.label_sets import LabelGroups
from ed_jax.embodied.plane_choice import plane_description
from ed_jax.embodied.stages import STAGES, EmbodiedStages, embodied_depth_stages

# Cheap: ed_jax.viz imports matplotlib only when a figure is drawn.
from ed_jax.viz.embodied_figures import save_error_distribution, save_nine_panel

#: Column titles of the stages in the paper's Table 2, by stage name.
STAGE_TITLES = {
    "surface": "Embodied Surface Depth",
    "road": "Embodied Road Depth",
    "ground": "Embodied Ground Depth",
    "extended_ground": "Extended Embodied Ground Depth",
    "scene": "Embodied Scene Depth",
}


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """One image with everything :func:`evaluate_prepared` needs, from any dataset.

    Attributes:
        frame_id: unique id, e.g. "raw/.../0000000005" or "scene_02/00001/CAMERA_01".
        group: pooling group ("object", the drive, or the DDAD camera).
        image: uint8 RGB [H, W, 3] (only drawn in figures).
        labels: uint8 [H, W] Cityscapes label ids.
        gt: [H, W] LiDAR depth, metres, 0 = none.
        K: [3, 3] intrinsics of the image, pixels.
        normal: [3] unit road normal in the camera frame (towards the road).
        offset: camera height above the road plane, metres.
        plane_source: where the plane came from (e.g. "nominal", "extrinsics", "lidar").
        extra: further JSON fields of the frame's record (e.g. the ground-truth kind).
        plane_estimate: for an estimated plane, the estimate's own fields
            (``PlaneEstimate.description()``), which join the record's ``plane``.
    """

    frame_id: str
    group: str
    image: np.ndarray = dataclasses.field(repr=False)
    labels: np.ndarray = dataclasses.field(repr=False)
    gt: np.ndarray = dataclasses.field(repr=False)
    K: np.ndarray
    normal: np.ndarray
    offset: float
    plane_source: str
    extra: dict = dataclasses.field(default_factory=dict)
    plane_estimate: dict | None = None


def save_frame_figures(
    figures: pathlib.Path, frame: PreparedFrame, stages: EmbodiedStages, *, max_depth: float
) -> None:
    """Writes ``<id>_stages.png`` (paper Fig. 2) and ``<id>_errors.png`` (Fig. 3).

    Args:
        figures: existing folder; ``/`` in the frame id becomes ``__`` in the file names.
        frame: the frame (image, labels and ground truth are drawn).
        stages: its five stages ([H, W] metres, 0 = invalid).
        max_depth: colour-scale cap, metres.
    """
    stem = frame.frame_id.replace("/", "__")
    save_nine_panel(
        figures / f"{stem}_stages.png",
        frame.image,
        frame.labels,
        stages,
        max_depth=max_depth,
        title=frame.frame_id,
    )
    save_error_distribution(
        figures / f"{stem}_errors.png",
        stages,
        frame.gt,
        max_depth=max_depth,
        title=frame.frame_id,
    )


def evaluate_prepared(
    frames: Iterable[PreparedFrame],
    *,
    max_depth: float,
    fill: str = "fast",
    groups: LabelGroups | None = None,
    figures: pathlib.Path | None = None,
    log: Callable[[dict], None] | None = None,
) -> dict:
    """Computes the five stages of every frame and scores them against its ground truth.

    Args:
        frames: prepared frames (consumed lazily, one image in memory at a time).
        max_depth: stage depth cap and ground-truth range (0, max_depth], metres.
        fill: hole-filling method of the scene stage (``FILL_METHODS``).
        groups: label groups (default: the paper's Cityscapes groups).
        figures: folder for the per-frame figures (created), or None for none.
        log: optional ``log(frame_record)`` called after each frame (progress output).

    Returns:
        {"frames": [{"id", "group", **extra, "plane", "stages"}], "pooled": {stage: stats},
        "pooled_by_group": {group: {stage: stats}}}; stats = ``ErrorSums.summary()``
        (``pixels``, ``within_5``, ``within_10``, ``abs_rel``, ``rmse`` in metres; None
        where a stage has no valid pixel).
    """
    groups = groups or LabelGroups()
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
    results = []
    pooled = {stage: ErrorSums() for stage in STAGES}
    by_group: dict[str, dict[str, ErrorSums]] = {}
    for frame in frames:
        stages = embodied_depth_stages(
            frame.K,
            frame.normal,
            frame.offset,
            frame.labels,
            max_depth=max_depth,
            fill=fill,
            groups=groups,
        )
        sums = {s: error_sums(stages.stage(s), frame.gt, max_depth=max_depth) for s in STAGES}
        group = by_group.setdefault(frame.group, {s: ErrorSums() for s in STAGES})
        for s in STAGES:
            pooled[s] = pooled[s] + sums[s]
            group[s] = group[s] + sums[s]
        results.append(
            {
                "id": frame.frame_id,
                "group": frame.group,
                **frame.extra,
                "plane": {
                    **plane_description(frame.normal, frame.offset),
                    "source": frame.plane_source,
                    **(frame.plane_estimate or {}),
                },
                "stages": {s: sums[s].summary() for s in STAGES},
            }
        )
        if figures is not None:
            save_frame_figures(figures, frame, stages, max_depth=max_depth)
        if log is not None:
            log(results[-1])
    return {
        "frames": results,
        "pooled": {s: pooled[s].summary() for s in STAGES},
        "pooled_by_group": {
            name: {s: sums[s].summary() for s in STAGES} for name, sums in by_group.items()
        },
    }


def markdown_tables(pooled: dict, by_group: dict, *, group_title: str = "frames") -> str:
    """The paper's Table 2 (stages) and Tables 3/4 (road / ground per group) in Markdown.

    Args:
        pooled: {stage: stats} (``evaluate_prepared``'s ``"pooled"``).
        by_group: {group: {stage: stats}} (its ``"pooled_by_group"``).
        group_title: header of the per-group table's first column ("frames", "camera").

    Returns:
        The two tables, separated by an empty line, without a trailing newline.
    """

    def pct(value):
        return "—" if value is None else f"{100 * value:.2f}%"

    lines = [
        "| | " + " | ".join(STAGE_TITLES[s] for s in STAGES) + " |",
        "|---" * (len(STAGES) + 1) + "|",
    ]
    for key, title in (("within_5", "+/- 5% error"), ("within_10", "+/- 10% error")):
        lines.append(f"| {title} | " + " | ".join(pct(pooled[s][key]) for s in STAGES) + " |")
    lines.append(
        "| abs rel | "
        + " | ".join(
            "—" if pooled[s]["abs_rel"] is None else f"{pooled[s]['abs_rel']:.3f}" for s in STAGES
        )
        + " |"
    )
    lines.append(
        "| RMSE (m) | "
        + " | ".join(
            "—" if pooled[s]["rmse"] is None else f"{pooled[s]['rmse']:.2f}" for s in STAGES
        )
        + " |"
    )
    lines.append("| pixels | " + " | ".join(str(pooled[s]["pixels"]) for s in STAGES) + " |")
    lines += [
        "",
        f"| {group_title} | Road +/- 5% | Road +/- 10% | Ground +/- 5% | Ground +/- 10% |",
        "|---|---|---|---|---|",
    ]
    for name, stages in list(by_group.items()) + [("all", pooled)]:
        lines.append(
            f"| {name} | {pct(stages['road']['within_5'])} | {pct(stages['road']['within_10'])}"
            f" | {pct(stages['ground']['within_5'])} | {pct(stages['ground']['within_10'])} |"
        )
    return "\n".join(lines)
