"""Paper Table 6: ``python -m experiments.ablation --config NAME --workdir DIR [--rows 1,5]
[--seeds N]``.

Trains the five rows (ESD, EFF, TD, DD switches; see ``ed_jax.models.depth_model``)
with identical seeds, data and step budget, each in ``DIR/row<k>``, and writes
``DIR/ablation.md`` and ``DIR/ablation.json`` (flags and all metrics on every split the
data set is evaluated on: ``test`` and ``test_shifted`` for the synthetic roads, ``test`` for
KITTI). Rows already trained are resumed or reused (``ed_jax.experiment.ablation``).

``--seeds N`` (default 1) trains each row with seeds s..s+N-1 (s = the config's ``seed``),
in ``DIR/row<k>`` and ``DIR/row<k>_seed<seed>``; each row's ``test`` (and ``test_shifted``)
in ablation.json is then the mean over seeds, ``test_std`` the sample std (ddof=1) and
``seeds`` the seeds; ablation.md shows mean ± std.
"""

from __future__ import annotations

import argparse
import pathlib

from data_pipelines.sources import open_source
from ed_jax import cli
from ed_jax.errors import InputError
from ed_jax.experiment.ablation import ablation_overrides, markdown_table, run_ablation
from ed_jax.experiment.overrides import parse_assignments
from experiments.configs import get_config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--rows", default="1,2,3,4,5", help="comma-separated Table 6 rows")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument(
        "--seeds", type=cli.positive_int, default=1, help="runs per row (mean ± std over them)"
    )
    args = parser.parse_args(argv)
    try:
        rows = tuple(int(r) for r in args.rows.split(","))
    except ValueError:
        raise InputError(f"--rows must be comma-separated row numbers, got {args.rows!r}") from None
    overrides = parse_assignments(args.set)
    configs = {row: get_config(args.config, ablation_overrides(row, overrides)) for row in rows}
    results = run_ablation(
        args.config,
        configs,
        args.workdir,
        open_source,
        progress=not args.no_progress,
        seeds=args.seeds,
    )
    print(markdown_table(results, "test"))
    print(f"wrote {pathlib.Path(args.workdir) / 'ablation.md'}")
    return 0


if __name__ == "__main__":
    cli.run(main)
