"""The main job (``make demo``): train on the built-in synthetic roads and compare with the
image-only baseline, in about ten minutes on 2 CPU cores.

``python -m experiments.demo [--workdir runs/demo] [--steps N] [--set key=value ...]``

It trains the ``small`` preset twice with identical seeds, data and step budget:
the full model (paper Table 6 row 5: embodied scene depth, cross-attention fusion,
caption and depth descriptions) and the image-only encoder–decoder (row 1). Both
are evaluated on ``test`` and on ``test_shifted`` (camera heights and pitches outside
the training range), a table is printed and the figures' paths are listed. Runs
resume when interrupted (rerun the same command).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from ed_jax.eval.metrics import METRIC_NAMES
from experiments import cli
from experiments.ablation import run_ablation
from experiments.configs import parse_assignments
from experiments.train import EVAL_SPLITS

ROWS = {1: "image-only baseline (row 1)", 5: "full model (row 5)"}


def summary_table(results: list[dict]) -> str:
    lines = [
        "| model | split | " + " | ".join(METRIC_NAMES) + " |",
        "|---|---|" + "---|" * len(METRIC_NAMES),
    ]
    for split in EVAL_SPLITS:
        for r in results:
            values = " | ".join(f"{r[split][m]:.4f}" for m in METRIC_NAMES)
            lines.append(f"| {ROWS[r['row']]} | {split} | {values} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", default="runs/demo")
    parser.add_argument("--steps", type=int, default=None, help="override total_steps")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    overrides = parse_assignments(args.set)
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        overrides["total_steps"] = args.steps
    began = time.perf_counter()
    workdir = pathlib.Path(args.workdir)
    results = run_ablation(
        "small", workdir, rows=(1, 5), overrides=overrides, progress=not args.no_progress
    )
    by_row = {r["row"]: r for r in results}
    print()
    print(summary_table([by_row[5], by_row[1]]))
    ratios = {
        split: by_row[5][split]["abs_rel"] / by_row[1][split]["abs_rel"] for split in EVAL_SPLITS
    }
    print()
    for split, ratio in ratios.items():
        print(
            f"abs_rel full / baseline on {split}: {ratio:.3f} (paper, KITTI: 0.0251/0.050 = 0.502)"
        )
    (workdir / "demo.json").write_text(
        json.dumps({"results": results, "abs_rel_ratio": ratios}, indent=2) + "\n"
    )
    print(f"\nfigures: {workdir / 'row5' / 'figures'} (full) and {workdir / 'row1' / 'figures'}")
    print(f"tables: {workdir / 'ablation.md'}; total {time.perf_counter() - began:.0f} s")
    return 0


if __name__ == "__main__":
    cli.run(main)
