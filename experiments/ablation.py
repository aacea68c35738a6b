"""Paper Table 6: ``python -m experiments.ablation --config NAME --workdir DIR [--rows 1,5]``.

Trains the five rows (ESD, EFF, TD, DD switches; see ``ed_jax.models.depth_model``)
with identical seeds, data and step budget, each in ``DIR/row<k>``, and writes
``DIR/ablation.md`` and ``DIR/ablation.json`` (flags and all metrics on every split the
data set is evaluated on: ``test`` and ``test_shifted`` for the synthetic roads, ``test`` for
KITTI). Rows already trained are resumed or reused.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from ed_jax import cli
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.models import ablation_switches
from experiments.configs import get_config, parse_assignments
from experiments.train import eval_splits_for, run_experiment

FLAGS = (("ESD", "use_esd"), ("EFF", "use_eff"), ("TD", "use_td"), ("DD", "use_dd"))


def ablation_overrides(row: int, overrides: dict | None = None) -> dict:
    """Dotted overrides of Table 6 row ``row``: ``overrides`` with the row's switches on top."""
    switches = {f"model.{k}": v for k, v in ablation_switches(row).items()}
    return {**(overrides or {}), **switches}


def ablation_config(name: str, row: int, overrides: dict | None = None):
    """Preset ``name`` with Table 6 row ``row``'s switches (other overrides applied first)."""
    return get_config(name, ablation_overrides(row, overrides))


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


def run_ablation(name: str, workdir, *, rows=(1, 2, 3, 4, 5), overrides=None, progress=True):
    """Trains the rows and writes ablation.md / ablation.json; returns the row dicts."""
    workdir = pathlib.Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    results = []
    splits = eval_splits_for(ablation_config(name, rows[0], overrides))
    for row in rows:
        config = ablation_config(name, row, overrides)
        print(
            f"== Table 6 row {row}: "
            + ", ".join(f"{f}={getattr(config.model, k)}" for f, k in FLAGS)
        )
        out = run_experiment(config, workdir / f"row{row}", progress=progress)
        results.append(row_entry(row, config, workdir / f"row{row}", out, splits))
    write_tables(name, workdir, results, splits)
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--rows", default="1,2,3,4,5", help="comma-separated Table 6 rows")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        rows = tuple(int(r) for r in args.rows.split(","))
        overrides = parse_assignments(args.set)
        for row in rows:
            ablation_config(args.config, row, overrides)
    except ValueError as e:
        parser.error(str(e))
    results = run_ablation(
        args.config, args.workdir, rows=rows, overrides=overrides, progress=not args.no_progress
    )
    print(markdown_table(results, "test"))
    print(f"wrote {pathlib.Path(args.workdir) / 'ablation.md'}")
    return 0


if __name__ == "__main__":
    cli.run(main)
