"""Train one configuration: ``python -m experiments.train --config NAME --workdir DIR [--set k=v]``.

Data: ``data.dataset=synthetic_roads`` (built in, rendered into memory once and cached) or
``kitti_eigen`` (a prepared TFDS data set, ``data.data_dir`` / ``data.tfds_config``, streamed
through the grain input pipeline; evaluated on its ``test`` split with ``data.eval_protocol``).

The work directory receives ``config.json``, ``metrics.jsonl``, TensorBoard event files
(``tensorboard/``), orbax checkpoints (``checkpoints/``), the final evaluation
(``final_metrics.json``) and figures (``figures/``). Rerunning the same command on a
directory that holds a checkpoint resumes exactly where it stopped; on a finished run (trained to
``total_steps`` and evaluated on data of the same version) it reuses ``final_metrics.json``
and does nothing else (``--reevaluate`` scores it again). The run itself is
``ed_jax.experiment.run.run_experiment``; call it from Python to train from a notebook.

Multi-host: start one process per host with ``--set distributed=true`` and
``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID`` in its environment
(``docs/training.md``, "Data parallel and multi-host"); process 0 prints the table.
"""

from __future__ import annotations

import argparse

from data_pipelines.sources import open_source
from ed_jax import cli
from ed_jax.experiment.overrides import parse_assignments
from ed_jax.experiment.run import format_metrics_table, run_experiment
from experiments.configs import get_config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="preset: tiny, small or paper")
    parser.add_argument("--workdir", required=True, help="run directory (resumed if it exists)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="dotted override, e.g. --set model.latent_dim=64 (JSON values)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    parser.add_argument("--no-figures", action="store_true", help="evaluate without figures")
    parser.add_argument(
        "--reevaluate",
        action="store_true",
        help="score a finished run again (default: reuse its final_metrics.json)",
    )
    args = parser.parse_args(argv)
    config = get_config(args.config, parse_assignments(args.set))
    source = open_source(config)
    out = run_experiment(
        config,
        args.workdir,
        source,
        progress=not args.no_progress,
        figures=not args.no_figures,
        reuse_finished=not args.reevaluate,
    )
    rows = [(split, out[split]["metrics"]) for split in source.eval_splits if split in out]
    if rows:  # none on the processes 1.. of a multi-host run, which do not evaluate
        print(format_metrics_table(rows))
    for path in out["figures"]:
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    cli.run(main)
