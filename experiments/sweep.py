"""Sweeps: ``python -m experiments.sweep --config NAME --sweep NAME[,NAME] --workdir DIR``.

Named sweeps are generator functions in each preset's file, ``experiments/configs/<preset>.py``
(its ``SWEEPS``); the runner takes the product of the named ones, trains each point in its own
subdirectory and writes ``DIR/results.md`` and ``DIR/results.csv`` (one row per
point: the overrides and the final ``test`` metrics).
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import re

from data_pipelines.sources import open_source
from ed_jax import cli
from ed_jax.errors import output_directory
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.experiment.run import run_experiment
from experiments.configs import get_config, parse_assignments, sweep_points


def point_name(index: int, overrides: dict) -> str:
    """Directory name of a sweep point: index plus a readable slug of its overrides."""
    slug = "_".join(f"{k.split('.')[-1]}-{v}" for k, v in overrides.items())
    return f"{index:03d}_" + re.sub(r"[^A-Za-z0-9.\-_]+", "", slug)[:80]


def run_sweep(name: str, sweeps: list[str], workdir, *, base=None, split="test", progress=True):
    """Runs every point of the product of ``sweeps``; returns the result rows."""
    workdir = output_directory(workdir, what="workdir")
    points = sweep_points(sweeps, preset=name)
    rows = []
    for i, overrides in enumerate(points):
        config = get_config(name, {**(base or {}), **overrides})
        sub = workdir / point_name(i, overrides)
        print(f"== point {i + 1}/{len(points)}: {json.dumps(overrides)}")
        out = run_experiment(
            config, sub, open_source(config), eval_splits=(split,), progress=progress
        )
        rows.append({"point": i, "workdir": sub.name, **overrides, **out[split]["metrics"]})
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with (workdir / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    override_keys = [k for k in keys if k not in METRIC_NAMES and k not in ("point", "workdir")]
    lines = [
        f"# Sweep {','.join(sweeps)} on preset `{name}` ({split})\n",
        "| " + " | ".join(["point", *override_keys, *METRIC_NAMES]) + " |",
        "|---" * (1 + len(override_keys) + len(METRIC_NAMES)) + "|",
    ]
    for r in rows:
        cells = [str(r["point"]), *(str(r.get(k, "")) for k in override_keys)]
        cells += [f"{r[m]:.4f}" for m in METRIC_NAMES]
        lines.append("| " + " | ".join(cells) + " |")
    (workdir / "results.md").write_text("\n".join(lines) + "\n")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--sweep", required=True, help="comma-separated sweep names")
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    names = [s.strip() for s in args.sweep.split(",") if s.strip()]
    try:
        base = parse_assignments(args.set)
        for overrides in sweep_points(names, preset=args.config):
            get_config(args.config, {**base, **overrides})
    except ValueError as e:
        parser.error(str(e))
    run_sweep(args.config, names, args.workdir, base=base, progress=not args.no_progress)
    print((pathlib.Path(args.workdir) / "results.md").read_text())
    return 0


if __name__ == "__main__":
    cli.run(main)
