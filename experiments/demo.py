"""The main job (``make demo``): train on the built-in synthetic roads and compare with the
image-only baseline, in about ten minutes on 2 CPU cores.

``python -m experiments.demo [--workdir runs/demo] [--steps N] [--set key=value ...]``

It trains the ``small`` preset twice with identical seeds, data and step budget:
the full model (paper Table 6 row 5: embodied scene depth, cross-attention fusion,
caption and depth descriptions) and the image-only encoder–decoder (row 1). Both
are evaluated on ``test`` and on ``test_shifted`` (camera heights and pitches outside
the training range), a table is printed and the figures' paths are listed. Runs
resume when interrupted (rerun the same command).

The two rows train at once, each in its own process (``python -m experiments.train``,
output in ``DIR/row<k>.log``): a single run keeps 2 cores only ~70 % busy (compilation,
tracing, evaluation and figures are partly single-threaded, and a train step runs just
1.33x faster on 2 cores than on 1), so two side by side finish sooner than one after the
other. ``--sequential`` trains them one after the other in this process instead; the
results are the same either way (same seeds, data and step budget).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

from data_pipelines.sources import open_source
from data_pipelines.synthetic.source import SyntheticSource, synthetic_cache_path, synthetic_split
from ed_jax import cli
from ed_jax.errors import output_directory
from ed_jax.eval.metrics import METRIC_NAMES
from ed_jax.experiment.ablation import ablation_overrides, row_entry, run_ablation, write_tables
from ed_jax.experiment.overrides import parse_assignments
from experiments.configs import get_config

EVAL_SPLITS = SyntheticSource.eval_splits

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


def row_config(name: str, row: int, overrides: dict):
    """Preset ``name`` with Table 6 row ``row``'s switches (other overrides applied first)."""
    return get_config(name, ablation_overrides(row, overrides))


class RowFailed(RuntimeError):
    """A row's training process exited with an error (its log tail is in the message)."""


def _last_step(workdir: pathlib.Path) -> int:
    path = workdir / "metrics.jsonl"
    if not path.exists():
        return 0
    step = 0
    for line in path.read_text().splitlines():
        try:
            step = max(step, int(json.loads(line).get("step", 0)))
        except (json.JSONDecodeError, ValueError, TypeError):
            continue  # a line being written
    return step


def _start_worker(name: str, workdir: pathlib.Path, row: int, overrides: dict, log):
    # The same overrides ablation_config applies, so the worker builds exactly that config.
    sets = [f"{k}={json.dumps(v)}" for k, v in ablation_overrides(row, overrides).items()]
    command = [sys.executable, "-m", "experiments.train", "--config", name]
    command += ["--workdir", str(workdir / f"row{row}"), "--no-progress"]
    command += [arg for item in sets for arg in ("--set", item)]
    log_path = workdir / f"row{row}.log"
    with log_path.open("a") as out:
        # The worker dies with this process, even when it is SIGKILLed (cli.die_with_parent);
        # a rerun resumes every row from its last checkpoint.
        process = subprocess.Popen(
            command,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, cli.PARENT_PID_ENV: str(os.getpid())},
        )
    log(f"row {row}: training in a process of its own, output in {log_path}")
    return process


def train_rows_in_parallel(
    name: str, workdir, rows, overrides: dict, *, poll_s: float = 30.0, log=print
) -> list[dict]:
    """Trains each Table 6 row in its own ``experiments.train`` process, all at once.

    The row with the most parts (the last in ``rows``, the longest run) starts first and
    renders the synthetic training examples; meanwhile this process renders the evaluation
    splits, and the other rows start once the training examples are cached, so no example
    is rendered twice.

    Returns:
      The rows' ablation entries (as :func:`ed_jax.experiment.ablation.run_ablation`).

    Raises:
      RowFailed: a process failed; the others are stopped (rerun to resume them).
    """
    # Built first: a bad override fails here with its InputError, before anything is written.
    configs = {row: row_config(name, row, overrides) for row in rows}
    workdir = output_directory(workdir, what="--workdir")
    first = configs[rows[-1]]
    splits = open_source(first).eval_splits
    data = first.data
    cached = {
        "image_size": first.model.image_size,
        "seed": data.seed,
        "cache_dir": data.cache_dir or None,
    }
    train_examples = synthetic_cache_path("train", data.num_train, **cached)
    total = first.total_steps
    processes = {}

    def check(row, p):
        if p.poll() not in (None, 0):
            tail = (workdir / f"row{row}.log").read_text().splitlines()[-15:]
            raise RowFailed(
                f"row {row} failed (exit {p.returncode}); last lines of "
                f"{workdir / f'row{row}.log'}:\n" + "\n".join(tail)
            )

    try:
        processes[rows[-1]] = _start_worker(name, workdir, rows[-1], overrides, log)
        t = time.perf_counter()
        for split in splits:
            synthetic_split(split, data.num_eval, **cached)
        while not train_examples.is_file():
            check(rows[-1], processes[rows[-1]])
            if processes[rows[-1]].poll() == 0:
                break
            time.sleep(0.5)
        log(f"data: train, {', '.join(splits)} ready in {time.perf_counter() - t:.1f} s")
        for row in rows[:-1]:
            processes[row] = _start_worker(name, workdir, row, overrides, log)
        began = printed = time.perf_counter()

        def print_status():
            status = []
            for row, p in sorted(processes.items()):
                step = _last_step(workdir / f"row{row}")
                status.append(
                    f"row {row}: " + ("done" if p.poll() == 0 else f"step {step}/{total}")
                )
            log(f"[{time.perf_counter() - began:4.0f} s] " + " | ".join(status))
            sys.stdout.flush()

        # Checked twice a second, so a failed worker stops the demo (and finished rows let
        # it go on) at once; the status line comes every poll_s and once at the end.
        while any(p.poll() is None for p in processes.values()):
            time.sleep(min(0.5, poll_s))
            for row, p in processes.items():
                check(row, p)
            if time.perf_counter() - printed >= poll_s:
                printed = time.perf_counter()
                print_status()
        print_status()
    finally:
        for p in processes.values():
            if p.poll() is None:
                p.terminate()
                p.wait()
    for row, p in processes.items():
        check(row, p)
    results = []
    for row in rows:
        out = json.loads((workdir / f"row{row}" / "final_metrics.json").read_text())
        results.append(row_entry(row, configs[row], workdir / f"row{row}", out, splits))
    write_tables(name, workdir, results, splits)
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", default="runs/demo")
    parser.add_argument("--steps", type=cli.positive_int, default=None, help="override total_steps")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--no-progress",
        action="store_true",
        help="no tqdm bars with --sequential (side by side, a status line every 30 s is printed)",
    )
    parser.add_argument(
        "--sequential",
        action="store_true",
        help="train the two rows one after the other in this process (default: at once)",
    )
    args = parser.parse_args(argv)
    overrides = parse_assignments(args.set)
    if args.steps is not None:
        if args.steps < 1:
            parser.error(f"--steps must be >= 1, got {args.steps}")
        overrides["total_steps"] = args.steps
    began = time.perf_counter()
    workdir = pathlib.Path(args.workdir)
    if args.sequential:
        configs = {row: row_config("small", row, overrides) for row in (1, 5)}
        results = run_ablation(
            "small", configs, workdir, open_source, progress=not args.no_progress
        )
    else:
        try:
            results = train_rows_in_parallel("small", workdir, (1, 5), overrides)
        except RowFailed as error:
            print(f"demo: error: {error}", file=sys.stderr)
            return 1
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
