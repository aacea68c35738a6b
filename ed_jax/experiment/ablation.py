"""Paper Table 6 as a library: the five rows' switches, their runs, and the tables.

Rows (ESD, EFF, TD, DD switches; see ``ed_jax.models.depth_model``) train with identical
seeds, data and step budget, each in ``workdir/row<k>``; ``ablation.md`` and
``ablation.json`` hold the flags and all metrics on every split evaluated.

With ``seeds=N`` every row trains N times, with ``seed`` = s, s+1, ..., s+N-1 (s: the
config's seed, 0 in every preset), in ``row<k>`` (the first seed, so a one-seed run's
directory stays valid) and ``row<k>_seed<seed>``. A row's ``<split>`` then holds the mean over
seeds, ``<split>_std`` the sample standard deviation (ddof=1; 0.0 for one seed) and ``seeds``
the seeds; the tables show mean ± std. A gap between two rows means something only when it
is larger than about twice their std.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from collections.abc import Callable

import numpy as np

from ed_jax.errors import InputError, output_directory
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.experiment.config import ExperimentConfig
from ed_jax.experiment.data_source import DataSource
from ed_jax.experiment.run import run_experiment
from ed_jax.models import ablation_switches

FLAGS = (("ESD", "use_esd"), ("EFF", "use_eff"), ("TD", "use_td"), ("DD", "use_dd"))

#: Per-split result tables ({name: value}) averaged over seeds like the metrics; a row holds
#: them as ``<split>_<field>`` (mean) and ``<split>_<field>_std`` where its runs report them.
AVERAGED_FIELDS = ("embodied_prior", "per_class", "embodied_prior_per_class")


def ablation_overrides(row: int, overrides: dict | None = None) -> dict:
    """Dotted overrides of Table 6 row ``row``: ``overrides`` with the row's switches on top."""
    switches = {f"model.{k}": v for k, v in ablation_switches(row).items()}
    return {**(overrides or {}), **switches}


def format_mean_std(mean: float, std: float | None) -> str:
    """``0.1234`` (one seed: no std or 0) or ``0.1234 ± 0.0056``."""
    if not std:
        return f"{mean:.4f}"
    return f"{mean:.4f} ± {std:.4f}"


def markdown_table(rows: list[dict], split: str) -> str:
    """Markdown table of the rows' ``split`` metrics (mean ± std when a row has several seeds)."""
    head = "| ID | " + " | ".join(f for f, _ in FLAGS) + " | " + " | ".join(METRIC_NAMES) + " |"
    lines = [head, "|---" * (1 + len(FLAGS) + len(METRIC_NAMES)) + "|"]
    for r in rows:
        flags = " | ".join("✓" if r["flags"][f] else " " for f, _ in FLAGS)
        std = r.get(f"{split}_std", {})
        values = " | ".join(format_mean_std(r[split][m], std.get(m)) for m in METRIC_NAMES)
        lines.append(f"| {r['row']} | {flags} | {values} |")
    return "\n".join(lines)


def seed_values(config, seeds: int) -> list[int]:
    """The ``seed`` of each of ``seeds`` runs of ``config``: its own seed and the next ones."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise InputError(f"seeds must be an int >= 1, got {seeds!r}")
    return [config.seed + k for k in range(seeds)]


def seed_workdir(workdir, row: int, seed: int, first_seed: int) -> pathlib.Path:
    """``workdir/row<k>`` for the first seed, ``workdir/row<k>_seed<seed>`` for the others."""
    name = f"row{row}" if seed == first_seed else f"row{row}_seed{seed}"
    return pathlib.Path(workdir) / name


def with_seed(config: ExperimentConfig, seed: int) -> ExperimentConfig:
    """``config`` with ``seed`` (model init, step choice, batch order; the data stay the same:
    they follow ``data.seed``)."""
    return dataclasses.replace(config, seed=seed)


def mean_and_std(values: list[dict]) -> tuple[dict, dict]:
    """Per-name mean and sample std (ddof=1; 0.0 for one value) of dicts of numbers.

    A name that is None in any dict (a class absent from the split) is None in both.
    """
    mean, std = {}, {}
    for name in values[0]:
        column = [v.get(name) for v in values]
        if any(x is None for x in column):
            mean[name] = std[name] = None
            continue
        # One value is kept as is, so a one-seed table holds the run's own numbers exactly.
        mean[name] = float(column[0]) if len(column) == 1 else float(np.mean(column))
        # Equal values (the embodied prior, which no seed changes) have std exactly 0, not
        # the ~1e-17 that rounding of their mean leaves.
        same = all(x == column[0] for x in column)
        std[name] = 0.0 if same else float(np.std(column, ddof=1))
    return mean, std


def row_entry(row: int, config, workdir, out: dict, splits) -> dict:
    """The ablation.json entry of one trained row (``out``: its ``run_experiment`` result)."""
    return seeds_entry(row, [config], [workdir], [out], splits)


def seeds_entry(row: int, configs: list, workdirs: list, outs: list[dict], splits) -> dict:
    """The ablation.json entry of one row trained once per seed.

    Args:
      row: Table 6 row.
      configs, workdirs, outs: per seed (first seed first), its config, work directory and
        ``run_experiment`` result.
      splits: the evaluated splits.

    Returns:
      {"row", "flags", "workdir" (first seed's), "protocol", "steps", "seed" (first),
      "seeds", "workdirs", and per split: ``<split>`` (mean over seeds of each metric),
      ``<split>_std`` (sample std, ddof=1; 0.0 for one seed) and, where the runs report
      them, ``<split>_<field>`` / ``<split>_<field>_std`` for :data:`AVERAGED_FIELDS`}.
    """
    config = configs[0]
    entry = {
        "row": row,
        "flags": {f: bool(getattr(config.model, k)) for f, k in FLAGS},
        "workdir": str(workdirs[0]),
        "protocol": outs[0][splits[0]]["protocol"],
        "steps": config.total_steps,
        "seed": config.seed,
        "seeds": [c.seed for c in configs],
        "workdirs": [str(w) for w in workdirs],
    }
    for split in splits:
        entry[split], entry[f"{split}_std"] = mean_and_std([o[split]["metrics"] for o in outs])
        for field in AVERAGED_FIELDS:
            tables = [o[split].get(field) for o in outs]
            if all(isinstance(t, dict) for t in tables):
                entry[f"{split}_{field}"], entry[f"{split}_{field}_std"] = mean_and_std(tables)
    return entry


def write_tables(name: str, workdir, results: list[dict], splits) -> None:
    """``workdir/ablation.json`` and ``workdir/ablation.md`` from the row entries."""
    workdir = pathlib.Path(workdir)
    (workdir / "ablation.json").write_text(json.dumps(results, indent=2) + "\n")
    parts = [f"# Ablation (paper Table 6), preset `{name}`\n"]
    seeds = sorted({s for r in results for s in r.get("seeds", [r.get("seed")])})
    if len(seeds) > 1:
        parts.append(f"Mean ± sample std (ddof=1) over seeds {seeds}.\n")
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
    seeds: int = 1,
) -> list[dict]:
    """Trains each row's config (once per seed) and writes ablation.md / ablation.json.

    Args:
      name: the preset's name (table title).
      configs: Table 6 row → its config (``ablation_overrides`` applied to a preset).
      workdir: the ablation's folder.
      open_source: config → its data source (``data_pipelines.sources.open_source``).
      progress: tqdm bars.
      seeds: runs per row, with seeds s..s+N-1 (:func:`seed_values`), each in its own
        directory (:func:`seed_workdir`: ``row<k>`` for the first).

    Returns:
      The row entries (:func:`seeds_entry`), in row order.
    """
    rows = sorted(configs)
    seed_lists = {row: seed_values(configs[row], seeds) for row in rows}  # checked first
    workdir = output_directory(workdir, what="workdir")
    results = []
    splits = open_source(configs[rows[0]]).eval_splits
    for row in rows:
        runs, dirs, outs = [], [], []
        for seed in seed_lists[row]:
            config = with_seed(configs[row], seed)
            print(
                f"== Table 6 row {row}, seed {seed}: "
                + ", ".join(f"{f}={getattr(config.model, k)}" for f, k in FLAGS)
            )
            run_dir = seed_workdir(workdir, row, seed, configs[row].seed)
            outs.append(run_experiment(config, run_dir, open_source(config), progress=progress))
            runs.append(config)
            dirs.append(run_dir)
        results.append(seeds_entry(row, runs, dirs, outs, splits))
    write_tables(name, workdir, results, splits)
    return results
