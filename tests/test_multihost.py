"""A real multi-host run: two processes on localhost train the ``tiny`` DepthModel together.

Each child is ``python -m experiments.train --config tiny --set distributed=true`` with its own
CPU device, joined by ``jax.distributed`` (gloo collectives over TCP). The run must equal the
one-process, one-device run of the same global batch: the same per-step losses, the same final
checkpoint (one directory written by both processes, read back here by a single process) and
the same test metrics, all within 1e-6.
"""

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.helpers import REPO_ROOT, host_leaves

#: ``tiny`` as it is (batch 4, 4 steps: image, text, text, text; a checkpoint every 2 steps),
#: scored on its 4 test and 4 test_shifted examples.
TINY = ["--config", "tiny", "--no-progress", "--no-figures"]
TIMEOUT_S = 600


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(cache_dir, **extra) -> dict:
    env = dict(os.environ)
    env.update(
        # One cache for all children: the data, text features and the evaluation programs
        # of the one-process run are reused by process 0 of the two-process run.
        ED_JAX_CACHE=str(cache_dir),
        JAX_PLATFORMS="cpu",
        XLA_FLAGS="--xla_force_host_platform_device_count=1",  # one device per process
        # The one-process run has one device, where the depthwise kernel gradient would come
        # from the native kernel (other rounding than XLA's, which the two-process run uses):
        # the same kernels on both sides, so that the test compares the distribution only.
        ED_JAX_NATIVE_KERNELS="0",
        PYTHONPATH=os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        **extra,
    )
    return env


def _run_together(commands: list[tuple[list[str], dict]], logs) -> None:
    """Runs the commands at once; if one fails or time runs out, kills the others."""
    children = []
    try:
        for (cmd, env), log in zip(commands, logs, strict=True):
            with open(log, "w") as out:
                children.append(
                    subprocess.Popen(cmd, env=env, cwd=REPO_ROOT, stdout=out, stderr=out)
                )
        deadline = time.time() + TIMEOUT_S
        while time.time() < deadline and any(c.poll() is None for c in children):
            if any(c.poll() not in (None, 0) for c in children):
                break  # a failed process leaves its peer waiting on a collective
            time.sleep(0.2)
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
            child.wait(timeout=30)
    codes = [c.returncode for c in children]
    if codes != [0] * len(children):
        tails = "\n".join(f"--- {log}:\n" + log.read_text()[-3000:] for log in logs)
        pytest.fail(f"exit codes {codes}\n{tails}")


def _losses(workdir) -> list[dict]:
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k != "train/steps_per_second"} for row in rows]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Sharding info not provided when restoring")
def test_two_processes_train_like_one(tmp_path, monkeypatch):
    train = [sys.executable, "-m", "experiments.train", *TINY]
    one, two = tmp_path / "one", tmp_path / "two"
    # The reference first: it fills the data and text caches the two processes then read.
    reference_run = ([*train, "--workdir", str(one)], _env(tmp_path / "cache"))
    _run_together([reference_run], [tmp_path / "one.log"])
    address = f"127.0.0.1:{_free_port()}"
    commands = [
        (
            [*train, "--workdir", str(two), "--set", "distributed=true"],
            _env(
                tmp_path / "cache",
                JAX_COORDINATOR_ADDRESS=address,
                JAX_NUM_PROCESSES="2",
                JAX_PROCESS_ID=str(index),
            ),
        )
        for index in range(2)
    ]
    logs = [tmp_path / f"process{i}.log" for i in range(2)]
    _run_together(commands, logs)

    # One checkpoint folder, written by both: the same steps as one process, nothing half-done.
    steps = sorted(p.name for p in (two / "checkpoints").iterdir())
    assert steps == sorted(p.name for p in (one / "checkpoints").iterdir()) == ["2", "4"]

    # metrics.jsonl from process 0 only: each step once, the one-process losses.
    rows_one, rows_two = _losses(one), _losses(two)
    train_rows = [r for r in rows_two if "train/image_loss" in r or "train/text_loss" in r]
    assert [r["step"] for r in train_rows] == [1, 2, 3, 4]
    assert [sorted(r) for r in rows_two] == [sorted(r) for r in rows_one]
    for want, got in zip(rows_one, rows_two, strict=True):
        for key, value in want.items():
            assert got[key] == pytest.approx(value, rel=1e-6, abs=1e-6), key

    # Process 0 scored the run; the metrics are the one-process ones.
    final_one = json.loads((one / "final_metrics.json").read_text())
    final_two = json.loads((two / "final_metrics.json").read_text())
    assert final_two["config"]["distributed"] is True
    for split in ("test", "test_shifted"):
        assert final_two[split]["step"] == 4
        for name, value in final_one[split]["metrics"].items():
            assert final_two[split]["metrics"][name] == pytest.approx(value, rel=1e-6), name
    assert "abs_rel" in logs[0].read_text() and "abs_rel" not in logs[1].read_text()

    # This single process restores the two-process checkpoint through the library (onto its
    # own devices: the checkpoint names the two processes' devices, which do not exist here):
    # every array of the state (parameters, Adam moments, step, key) is the one-process one.
    monkeypatch.setenv("ED_JAX_CACHE", str(tmp_path / "cache"))
    from ed_jax.experiment.trained import load_trained

    (_, state_two, _), (_, state_one, config_one) = load_trained(two), load_trained(one)
    assert int(state_two.step) == int(state_one.step) == 4
    want, got = host_leaves(state_one), host_leaves(state_two)
    assert len(want) == len(got) > 50
    # Within 1e-6, or 1 % of the learning rate for a few parameters: Adam scales every update to
    # about the learning rate, so an entry whose gradient is near zero (a zero-initialised skip
    # projection's, ~1e-9) moves by an amount set by that gradient's rounding, and one process
    # and two (half batches, then an all-reduce) sum in different orders. Seen: one entry of 24
    # 1.003e-6 apart after 4 steps (3.379e-4 against 3.369e-4).
    step_scale = 0.01 * config_one.optimizer.learning_rate
    loose = 0
    for a, b in zip(want, got, strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=step_scale)
        loose += int(np.sum(np.abs(np.asarray(b, np.float64) - a) > 1e-6))
    assert loose <= 1e-3 * sum(np.size(a) for a in want)  # the looser bound: a few entries


def test_process_slices_of_each_batch_make_the_one_process_batches():
    from ed_jax.errors import InputError
    from ed_jax.train.batches import ArrayBatchIterator

    arrays = {"x": np.arange(10) * 10, "caption": [f"c{i}" for i in range(10)]}
    whole = ArrayBatchIterator(arrays, 4, seed=5)
    parts = [ArrayBatchIterator(arrays, 4, seed=5, shard_index=p, shard_count=2) for p in (0, 1)]
    for _ in range(6):  # across epoch boundaries (10 examples, batches of 4)
        want = next(whole)
        got = [next(part) for part in parts]
        np.testing.assert_array_equal(np.concatenate([g["x"] for g in got]), want["x"])
        np.testing.assert_array_equal(np.concatenate([g["index"] for g in got]), want["index"])
        assert got[0]["caption"] + got[1]["caption"] == want["caption"]
        assert parts[0].get_state() == parts[1].get_state() == whole.get_state()
    with pytest.raises(InputError, match="shard_index"):
        ArrayBatchIterator(arrays, 4, shard_index=2, shard_count=2)
    with pytest.raises(InputError, match="divisible"):
        ArrayBatchIterator(arrays, 3, shard_index=0, shard_count=2)
