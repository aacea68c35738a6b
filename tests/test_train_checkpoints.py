"""Checkpoints: exact resume after a real SIGKILL, non-finite loss keeps the last good one.

This file is also the child script the kill test runs:
``python tests/test_train_checkpoints.py WORKDIR TOTAL_STEPS``.
"""

import functools
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve().parent


def _run_training(workdir, total_steps, *, nan_from_call=None, save_every=1):
    import jax
    from flax import nnx

    sys.path.insert(0, str(HERE))
    from test_train_steps import F, H, StandInModel, W

    from ed_jax.train import schedules, steps, train_state
    from ed_jax.train.batches import ArrayBatchIterator
    from ed_jax.train.checkpoints import Checkpointer
    from ed_jax.train.loop import train_loop
    from ed_jax.train.losses import LossConfig
    from ed_jax.train.step_choice import StepChooser

    rng = np.random.default_rng(0)
    n = 10
    arrays = {
        "image": rng.integers(0, 255, (n, H, W, 3), dtype=np.uint8),
        "depth": rng.uniform(2, 40, (n, H, W)).astype(np.float32),
        "embodied_depth": rng.uniform(2, 40, (n, H, W)).astype(np.float32),
        "text_feature": rng.normal(size=(n, F)).astype(np.float32),
    }
    model = StandInModel(rngs=nnx.Rngs(0))
    optimizer = train_state.make_optimizer(train_state.OptimizerConfig())
    graphdef, state = train_state.create_train_state(model, optimizer, jax.random.key(7))
    lr = functools.partial(schedules.polynomial_lr, init_lr=1e-2, end_lr=1e-3, total_steps=50)
    fns = steps.make_train_steps(graphdef, optimizer, loss_config=LossConfig(), learning_rate=lr)
    calls = {"n": 0}

    def poison(batch):
        calls["n"] += 1
        if nan_from_call is not None and calls["n"] >= nan_from_call:
            batch = dict(batch, text_feature=np.full_like(batch["text_feature"], np.nan))
            batch["image"] = batch["image"].astype(np.float32) * np.nan
        return batch

    checkpointer = Checkpointer(
        pathlib.Path(workdir) / "checkpoints", save_interval_steps=save_every
    )
    try:
        state, summary = train_loop(
            state=state,
            steps=fns,
            batches=ArrayBatchIterator(arrays, 2, seed=3),
            chooser=StepChooser(seed=11, p_text=0.5),
            checkpointer=checkpointer,
            total_steps=total_steps,
            config={"test": True},
            workdir=workdir,
            log_every=1,
            prepare_batch=poison,
            progress=False,
            tensorboard=False,
        )
    finally:
        checkpointer.close()
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state.params)]
    return leaves, state, summary


def _child_env(cache_dir):
    env = dict(os.environ)
    # Shared persistent compilation cache: the resumed child reuses the killed one's programs.
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache_dir)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    env["XLA_FLAGS"] = ""  # one CPU device, like most users
    env["JAX_PLATFORMS"] = "cpu"
    return env


def test_sigkilled_run_resumes_to_the_same_state(tmp_path):
    total = 20
    env = _child_env(tmp_path / "xla_cache")

    def command(workdir):
        workdir.mkdir()
        return [sys.executable, str(HERE / "test_train_checkpoints.py"), str(workdir), str(total)]

    # The uninterrupted reference runs first and fills the compilation cache.
    straight = tmp_path / "straight"
    subprocess.run(command(straight), env=env, cwd=HERE.parent, timeout=300, check=True)
    reference = np.load(straight / "final.npz")
    assert int(reference["resumed_from"]) == -1

    killed = tmp_path / "killed"
    cmd = command(killed)
    child = subprocess.Popen(cmd, env=env, cwd=HERE.parent)
    ckpt_dir = killed / "checkpoints"
    deadline = time.time() + 120
    # Kill it mid-run, at an arbitrary moment after a few checkpoints (maybe mid-save).
    while time.time() < deadline and child.poll() is None:
        steps = [int(p.name) for p in ckpt_dir.glob("[0-9]*") if p.name.isdigit()]
        if steps and max(steps) >= 3:
            time.sleep(np.random.default_rng().uniform(0.0, 0.05))
            break
        time.sleep(0.02)
    assert child.poll() is None, "child finished before it could be killed"
    os.kill(child.pid, signal.SIGKILL)
    assert child.wait(timeout=30) == -signal.SIGKILL
    assert not (killed / "final.npz").exists()

    subprocess.run(cmd, env=env, cwd=HERE.parent, timeout=300, check=True)
    resumed = np.load(killed / "final.npz")
    assert 3 <= int(resumed["resumed_from"]) < total
    names = [k for k in reference.files if k.startswith("leaf")]
    assert names
    for name in names:
        np.testing.assert_array_equal(resumed[name], reference[name])
    # metrics.jsonl describes one trajectory: every step exactly once.
    rows = [json.loads(line) for line in (killed / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, total + 1))


def test_non_finite_loss_stops_with_message_and_keeps_last_good_checkpoint(tmp_path):
    from ed_jax.train.checkpoints import Checkpointer
    from ed_jax.train.loop import NonFiniteLossError

    with pytest.raises(NonFiniteLossError, match="last good checkpoint is step 3"):
        _run_training(tmp_path, 10, nan_from_call=4)
    checkpointer = Checkpointer(tmp_path / "checkpoints")
    assert checkpointer.latest_step() == 3
    config = checkpointer.read_config()
    checkpointer.close()
    assert config == {"test": True}


if __name__ == "__main__":
    workdir, total = pathlib.Path(sys.argv[1]), int(sys.argv[2])
    leaves, _, summary = _run_training(workdir, total)
    resumed = -1 if summary["resumed_from"] is None else summary["resumed_from"]
    np.savez(
        workdir / "final.npz", resumed_from=resumed, **{f"leaf{i}": x for i, x in enumerate(leaves)}
    )
