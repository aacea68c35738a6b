"""Evaluate a run: ``python -m experiments.evaluate --workdir DIR [--split S] --out m.json``.

Rebuilds the model from ``DIR/config.json``, restores the newest checkpoint and
computes the metrics of the run's protocol (``data.eval_protocol``) on the
split. The output JSON records the protocol (crop, Garg variant, depth range),
the checkpoint step and the number of images.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from experiments import cli
from experiments.configs import config_from_dict


def load_trained(workdir: pathlib.Path):
    """(Run, restored state, config) of the newest checkpoint in ``workdir``."""
    from experiments.train import Run, enable_compilation_cache

    config_path = workdir / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{config_path} not found: is {str(workdir)!r} a training workdir?")
    config = config_from_dict(json.loads(config_path.read_text()))
    enable_compilation_cache()
    run = Run(config)
    checkpointer = run.checkpointer(workdir)
    try:
        if checkpointer.latest_step() is None:
            raise FileNotFoundError(f"no checkpoint in {workdir / 'checkpoints'}")
        restored = checkpointer.restore(run.state)
    finally:
        checkpointer.close()
    return run, restored.state, config


def evaluate_workdir(workdir, split: str = "test") -> dict:
    """Metrics of the newest checkpoint of ``workdir`` on ``split``."""
    from experiments.train import evaluate_arrays, load_split, make_featurizer

    if split not in ("train", "val", "test", "test_shifted"):
        raise ValueError(f"split must be train, val, test or test_shifted, got {split!r}")
    workdir = pathlib.Path(workdir)
    run, state, config = load_trained(workdir)
    arrays = load_split(config, split, make_featurizer(config))
    result, _ = evaluate_arrays(run, state, arrays)
    result["split"] = split
    result["step"] = int(state.step)
    result["workdir"] = str(workdir)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--split", default="test", choices=["test", "test_shifted", "val"])
    parser.add_argument("--out", default="metrics.json", help="output JSON path")
    args = parser.parse_args(argv)
    result = evaluate_workdir(args.workdir, args.split)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    metrics = result["metrics"]
    print(
        f"{args.split} (step {result['step']}, {result['num_images']} images, "
        f"{result['protocol']['name']}): abs_rel {metrics['abs_rel']:.4f} rmse "
        f"{metrics['rmse']:.3f} d1 {metrics['d1']:.4f} -> {out}"
    )
    return 0


if __name__ == "__main__":
    cli.run(main)
