"""The main job (``make demo``): train on the built-in synthetic roads and compare with the
image-only baseline, in about ten minutes on 2 CPU cores.

``python -m experiments.demo [--workdir runs/demo] [--steps N] [--seeds N] [--set key=value ...]``

It trains the ``small`` preset twice with identical seeds, data and step budget:
the full model (paper Table 6 row 5: embodied scene depth, cross-attention fusion,
caption and depth descriptions) and the image-only encoder–decoder (row 1). Both
are evaluated on ``test`` and on ``test_shifted`` (camera heights and pitches outside
the training range), a table is printed (for each split, first the row ``embodied prior
alone``: the embodied depth input scored with the same protocol) and the figures' paths are
listed. ``--seeds N`` (default 1) trains each row with seeds 0..N-1 (``row<k>`` for seed 0,
``row<k>_seed<s>`` for the others) and the table shows mean ± sample std (ddof=1). Runs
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
from ed_jax.experiment.ablation import (
    ablation_overrides,
    format_mean_std,
    run_ablation,
    seed_values,
    seed_workdir,
    seeds_entry,
    with_seed,
    write_tables,
)
from ed_jax.experiment.overrides import parse_assignments
from experiments.configs import get_config

EVAL_SPLITS = SyntheticSource.eval_splits

ROWS = {1: "image-only baseline (row 1)", 5: "full model (row 5)"}


#: First cell of the row of the embodied depth input scored on its own.
PRIOR_ROW = "embodied prior alone"


def summary_table(results: list[dict]) -> str:
    """Per split: the embodied prior alone (when the results carry it), then each model row;
    mean ± std over seeds where a row has several."""
    lines = [
        "| model | split | " + " | ".join(METRIC_NAMES) + " |",
        "|---|---|" + "---|" * len(METRIC_NAMES),
    ]
    for split in EVAL_SPLITS:
        # The prior depends on the data only (not the row or the seed): one row per split.
        prior = next((r for r in results if f"{split}_embodied_prior" in r), None)
        if prior is not None:
            values = " | ".join(
                format_mean_std(
                    prior[f"{split}_embodied_prior"][m],
                    prior.get(f"{split}_embodied_prior_std", {}).get(m),
                )
                for m in METRIC_NAMES
            )
            lines.append(f"| {PRIOR_ROW} (input of row 5) | {split} | {values} |")
        for r in results:
            std = r.get(f"{split}_std", {})
            values = " | ".join(format_mean_std(r[split][m], std.get(m)) for m in METRIC_NAMES)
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


def _run_overrides(row: int, overrides: dict, seed: int | None) -> dict:
    """The overrides of one row's run (``seed`` None: the preset's own seed)."""
    extra = {} if seed is None else {"seed": seed}
    return ablation_overrides(row, {**overrides, **extra})


def _start_worker(name: str, workdir: pathlib.Path, job: str, row: int, overrides: dict, log):
    # ``overrides`` are _run_overrides' (the ablation runner's), so the worker builds exactly
    # the config a sequential run would.
    sets = [f"{k}={json.dumps(v)}" for k, v in overrides.items()]
    command = [sys.executable, "-m", "experiments.train", "--config", name]
    command += ["--workdir", str(workdir / job), "--no-progress"]
    command += [arg for item in sets for arg in ("--set", item)]
    log_path = workdir / f"{job}.log"
    with log_path.open("a") as out:
        # The worker dies with this process, even when it is SIGKILLed (cli.die_with_parent);
        # a rerun resumes every row from its last checkpoint.
        process = subprocess.Popen(
            command,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, cli.PARENT_PID_ENV: str(os.getpid())},
        )
    label = f"row {row}" if job == f"row{row}" else f"row {row} ({job})"
    log(f"{label}: training in a process of its own, output in {log_path}")
    return process


def train_rows_in_parallel(
    name: str, workdir, rows, overrides: dict, *, seeds: int = 1, poll_s: float = 30.0, log=print
) -> list[dict]:
    """Trains each Table 6 row in its own ``experiments.train`` process, all at once.

    The row with the most parts (the last in ``rows``, the longest run) starts first and
    renders the synthetic training examples; meanwhile this process renders the evaluation
    splits, and the other rows start once the training examples are cached, so no example
    is rendered twice. With ``seeds`` > 1 the rows of one seed train at once, one seed after
    the other (seeds s..s+N-1 as :func:`ed_jax.experiment.ablation.seed_values`; the first in
    ``row<k>``, the others in ``row<k>_seed<seed>``).

    Returns:
      The rows' ablation entries (as :func:`ed_jax.experiment.ablation.run_ablation`: mean
      and std over the seeds).

    Raises:
      RowFailed: a process failed; the others are stopped (rerun to resume them).
    """
    # Built first: a bad override fails here with its InputError, before anything is written.
    configs = {row: row_config(name, row, overrides) for row in rows}
    seed_list = seed_values(configs[rows[-1]], seeds)
    workdir = output_directory(workdir, what="--workdir")
    first = configs[rows[-1]]
    splits = open_source(first).eval_splits
    data = first.data
    cached = {
        "image_size": first.model.image_size,
        "seed": data.seed,
        "cache_dir": data.cache_dir or None,
        "prior_camera": data.prior_camera,
        "label_noise": data.label_noise,
    }
    total = first.total_steps
    runs: dict[int, list] = {row: [] for row in rows}  # row -> [(config, run dir)] per seed
    for seed in seed_list:
        # Seed 0 (the preset's) keeps today's command line and directory.
        given = None if seed == first.seed else seed
        jobs = {}
        for row in rows:
            run_dir = seed_workdir(workdir, row, seed, first.seed)
            jobs[row] = (run_dir.name, _run_overrides(row, overrides, given))
            runs[row].append((with_seed(configs[row], seed), run_dir))
        _train_wave(name, workdir, rows, jobs, splits, data, cached, total, poll_s, log)
    results = []
    for row in rows:
        outs = [json.loads((d / "final_metrics.json").read_text()) for _, d in runs[row]]
        results.append(
            seeds_entry(row, [c for c, _ in runs[row]], [d for _, d in runs[row]], outs, splits)
        )
    write_tables(name, workdir, results, splits)
    return results


def _train_wave(name, workdir, rows, jobs, splits, data, cached, total, poll_s, log):
    """Trains ``jobs`` (row -> (its work directory's name, its overrides)) at once, each in
    its own process, while this one renders the evaluation splits (``data``: the rows' data
    config; ``cached``: the arguments of their cached examples)."""
    num_eval = data.num_eval
    train_examples = synthetic_cache_path("train", data.num_train, **cached)
    processes = {}

    def check(row, p):
        job = jobs[row][0]
        if p.poll() not in (None, 0):
            tail = (workdir / f"{job}.log").read_text().splitlines()[-15:]
            raise RowFailed(
                f"row {row} failed (exit {p.returncode}); last lines of "
                f"{workdir / f'{job}.log'}:\n" + "\n".join(tail)
            )

    def start(row):
        processes[row] = _start_worker(name, workdir, jobs[row][0], row, jobs[row][1], log)

    try:
        start(rows[-1])
        t = time.perf_counter()
        for split in splits:
            synthetic_split(split, num_eval, **cached)
        while not train_examples.is_file():
            check(rows[-1], processes[rows[-1]])
            if processes[rows[-1]].poll() == 0:
                break
            time.sleep(0.5)
        log(f"data: train, {', '.join(splits)} ready in {time.perf_counter() - t:.1f} s")
        for row in rows[:-1]:
            start(row)
        began = printed = time.perf_counter()

        def print_status():
            status = []
            for row, p in sorted(processes.items()):
                step = _last_step(workdir / jobs[row][0])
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
    parser.add_argument(
        "--seeds",
        type=cli.positive_int,
        default=1,
        help="runs per row, seeds 0..N-1 (mean ± std over them; default 1)",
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
            "small",
            configs,
            workdir,
            open_source,
            progress=not args.no_progress,
            seeds=args.seeds,
        )
    else:
        try:
            results = train_rows_in_parallel("small", workdir, (1, 5), overrides, seeds=args.seeds)
        except RowFailed as error:
            print(f"demo: error: {error}", file=sys.stderr)
            return 1
    by_row = {r["row"]: r for r in results}
    print()
    print(summary_table([by_row[5], by_row[1]]))
    ratios = {
        split: by_row[5][split]["abs_rel"] / by_row[1][split]["abs_rel"] for split in EVAL_SPLITS
    }
    # The network's share of its own input's error: below 1 it improves on the prior.
    prior_ratios = {
        split: by_row[5][split]["abs_rel"] / by_row[5][f"{split}_embodied_prior"]["abs_rel"]
        for split in EVAL_SPLITS
        if f"{split}_embodied_prior" in by_row[5]
    }
    print()
    for split, ratio in ratios.items():
        print(
            f"abs_rel full / baseline on {split}: {ratio:.3f} (paper, KITTI: 0.0251/0.050 = 0.502)"
        )
    for split, ratio in prior_ratios.items():
        print(f"abs_rel full / {PRIOR_ROW} on {split}: {ratio:.3f}")
    if args.seeds > 1:
        print(f"(mean ± sample std, ddof=1, over seeds {by_row[5]['seeds']})")
    (workdir / "demo.json").write_text(
        json.dumps(
            {"results": results, "abs_rel_ratio": ratios, "abs_rel_ratio_to_prior": prior_ratios},
            indent=2,
        )
        + "\n"
    )
    print(f"\nfigures: {workdir / 'row5' / 'figures'} (full) and {workdir / 'row1' / 'figures'}")
    print(f"tables: {workdir / 'ablation.md'}; total {time.perf_counter() - began:.0f} s")
    return 0


if __name__ == "__main__":
    cli.run(main)
