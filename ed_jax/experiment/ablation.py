"""Paper Table 6 as a library: the five rows' switches, their runs, and the tables.

Rows (ESD, EFF, TD, DD switches; see ``ed_jax.models.depth_model``) train with identical
seeds, data and step budget, each in ``workdir/row<k>``; ``ablation.md`` and
``ablation.json`` hold the flags and all metrics on every split evaluated.
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Callable

from ed_jax.errors import output_directory
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.experiment.config import ExperimentConfig
from ed_jax.experiment.data_source import DataSource
from ed_jax.experiment.run import run_experiment
from ed_jax.models import ablation_switches

FLAGS = (("ESD", "use_esd"), ("EFF", "use_eff"), ("TD", "use_td"), ("DD", "use_dd"))


def ablation_overrides(row: int, overrides: dict | None = None) -> dict:
    """Dotted overrides of Table 6 row ``row``: ``overrides`` with the row's switches on top."""
    switches = {f"model.{k}": v for k, v in ablation_switches(row).items()}
    return {**(overrides or {}), **switches}


def markdown_table(rows: list[dict], split: str) -> str:
    head = "| ID | " + " | ".join(f for f, _ in FLAGS) + " | " + " | ".join(METRIC_NAMES) + " |"
    lines = [head, "|---" * (1 + len(FLAGS) + len(METRIC_NAMES)) + "|"]
    for r in rows:
        flags = " | ".join("✓" if r["flags"][f] else " " for f, _ in FLAGS)
        values = " | ".join(f"{r[split][m]:.4f}" for m in METRIC_NAMES)
        lines.append(f"| {r['row']} | {flags} | {values} |")
    return "\n".join(lines)


def row_entry(row: int, config, workdir, out: dict, splits) -> dict:
    """The ablation.json entry of one trained row (``out``: its ``run_experiment`` result)."""
    entry = {
        "row": row,
        "flags": {f: bool(getattr(config.model, k)) for f, k in FLAGS},
        "workdir": str(workdir),
        "protocol": out[splits[0]]["protocol"],
        "steps": config.total_steps,
        "seed": config.seed,
    }
    for split in splits:
        entry[split] = out[split]["metrics"]
    return entry


def write_tables(name: str, workdir, results: list[dict], splits) -> None:
    """``workdir/ablation.json`` and ``workdir/ablation.md`` from the row entries."""
    workdir = pathlib.Path(workdir)
    (workdir / "ablation.json").write_text(json.dumps(results, indent=2) + "\n")
    parts = [f"# Ablation (paper Table 6), preset `{name}`\n"]
    for split in splits:
        parts.append(f"## {split}\n\n{markdown_table(results, split)}\n")
    (workdir / "ablation.md").write_text("\n".join(parts))


def run_ablation(
    name: str,
    configs: dict[int, ExperimentConfig],
    workdir,
    open_source: Callable[[ExperimentConfig], DataSource],
    *,
    progress: bool = True,
) -> list[dict]:
    """Trains each row's config in ``workdir/row<k>`` and writes ablation.md / ablation.json.

    Args:
      name: the preset's name (table title).
      configs: Table 6 row → its config (``ablation_overrides`` applied to a preset).
      workdir: the ablation's folder.
      open_source: config → its data source (``data_pipelines.sources.open_source``).
      progress: tqdm bars.

    Returns:
      The row entries (:func:`row_entry`), in row order.
    """
    workdir = output_directory(workdir, what="workdir")
    results = []
    rows = sorted(configs)
    splits = open_source(configs[rows[0]]).eval_splits
    for row in rows:
        config = configs[row]
        print(
            f"== Table 6 row {row}: "
            + ", ".join(f"{f}={getattr(config.model, k)}" for f, k in FLAGS)
        )
        out = run_experiment(config, workdir / f"row{row}", open_source(config), progress=progress)
        results.append(row_entry(row, config, workdir / f"row{row}", out, splits))
    write_tables(name, workdir, results, splits)
    return results
