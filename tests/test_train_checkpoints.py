"""Checkpoints: exact resume of the real tiny run after a real SIGKILL, non-finite loss keeps
the last good one, a restart loads its train steps from the persistent compilation cache.

This file is also the child program of the kill test:
``python -m tests.test_train_checkpoints WORKDIR`` (from the repository root) trains the
``tiny`` preset through ``run_experiment`` (no evaluation) in WORKDIR.
"""

import functools
import json
import logging
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

# The public training API, imported in this one place (it moves with the experiment code).
from data_pipelines.sources import open_source
from ed_jax.experiment.run import run_experiment
from experiments.configs import get_config
from tests.helpers import REPO_ROOT, F, H, StandInModel, W, host_leaves, random_batch

#: The kill test's run: ``tiny`` (a checkpoint every 2 steps, metrics every step) for 8 steps.
#: Each orbax save costs ~0.3–0.7 s on 2 cores, so few checkpoints keep the test short.
KILL_TEST_OVERRIDES = {"total_steps": 8, "checkpoint_every": 2, "log_every": 1}


def _run_training(workdir, total_steps, *, nan_from_call=None, save_every=1):
    import jax
    from flax import nnx

    from ed_jax.train import schedules, steps, train_state
    from ed_jax.train.batches import ArrayBatchIterator
    from ed_jax.train.checkpoints import Checkpointer
    from ed_jax.train.loop import train_loop
    from ed_jax.train.losses import LossConfig
    from ed_jax.train.step_choice import StepChooser

    arrays = random_batch(0, 10, height=H, width=W, features=F)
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


def _train_tiny(workdir) -> dict:
    """The child's work: ``tiny`` trained in ``workdir`` (not evaluated)."""
    config = get_config("tiny", KILL_TEST_OVERRIDES)
    return run_experiment(
        config,
        workdir,
        open_source(config),
        eval_splits=(),
        figures=False,
        progress=False,
        log=lambda _: None,
    )


def _child_env(cache_dir):
    env = dict(os.environ)
    # One cache folder for the three children: the resumed run reuses the killed one's
    # compiled programs (run_experiment turns on the persistent XLA cache under it), rendered
    # data and text features, so the kill lands in training, not in compilation.
    env["ED_JAX_CACHE"] = str(cache_dir)
    env["XLA_FLAGS"] = ""  # one CPU device, like most users
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep
    )
    return env


def _final_state(workdir, step: int) -> list[np.ndarray]:
    """Every array of the checkpointed train state at ``step`` (params, optax states, step,
    key), read back without a target."""
    import orbax.checkpoint as ocp

    with ocp.PyTreeCheckpointer() as reader:
        return host_leaves(reader.restore(workdir / "checkpoints" / str(step) / "state"))


def _metric_rows(workdir) -> list[dict]:
    """metrics.jsonl without the wall-clock speed, which differs from run to run."""
    rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if k != "train/steps_per_second"} for row in rows]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:Sharding info not provided when restoring")
def test_sigkilled_real_run_resumes_to_the_same_state(tmp_path):
    total, every = KILL_TEST_OVERRIDES["total_steps"], KILL_TEST_OVERRIDES["checkpoint_every"]
    env = _child_env(tmp_path / "cache")

    def command(workdir):
        workdir.mkdir()
        return [sys.executable, "-m", "tests.test_train_checkpoints", str(workdir)]

    # The uninterrupted reference runs first and fills the caches.
    straight = tmp_path / "straight"
    subprocess.run(command(straight), env=env, cwd=REPO_ROOT, timeout=300, check=True)
    summary = json.loads((straight / "final_metrics.json").read_text())["train"]
    assert summary["resumed_from"] is None and summary["steps_run"] == total

    killed = tmp_path / "killed"
    cmd = command(killed)
    child = subprocess.Popen(cmd, env=env, cwd=REPO_ROOT)
    ckpt_dir = killed / "checkpoints"
    deadline = time.time() + 240
    # Kill it mid-run, at an arbitrary moment after its first checkpoint (maybe mid-save).
    while time.time() < deadline and child.poll() is None:
        steps = [int(p.name) for p in ckpt_dir.glob("[0-9]*") if p.name.isdigit()]
        if steps and max(steps) >= every:
            time.sleep(np.random.default_rng().uniform(0.0, 0.05))
            break
        time.sleep(0.02)
    assert child.poll() is None, "child finished (or failed) before it could be killed"
    os.kill(child.pid, signal.SIGKILL)
    assert child.wait(timeout=30) == -signal.SIGKILL
    assert not (killed / "final_metrics.json").exists()

    subprocess.run(cmd, env=env, cwd=REPO_ROOT, timeout=300, check=True)
    summary = json.loads((killed / "final_metrics.json").read_text())["train"]
    assert summary["resumed_from"] in range(every, total, every)
    assert summary["steps_run"] == total - summary["resumed_from"]
    reference, resumed = _final_state(straight, total), _final_state(killed, total)
    assert len(reference) == len(resumed) > 50
    for want, got in zip(reference, resumed, strict=True):
        np.testing.assert_array_equal(got, want)
    # metrics.jsonl describes one trajectory: every step exactly once, with the same numbers.
    rows = _metric_rows(killed)
    assert [r["step"] for r in rows] == list(range(1, total + 1))
    assert rows == _metric_rows(straight)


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


#: The restart test's run: 8 steps, checkpoints at 4 and 8; seed 1 picks the kinds
#: image, image, text, image | text, text, image, text, so the restart from step 4 runs both.
RESTART_OVERRIDES = {"total_steps": 8, "checkpoint_every": 4, "seed": 1}


def _train_step_programs(records) -> dict:
    """How often jax found the train steps (module ``jit_step``, both kinds) in its persistent
    compilation cache and how often it compiled them, from its debug log."""
    messages = [r.getMessage() for r in records]
    return {
        "hits": sum("cache hit for 'jit_step'" in m for m in messages),
        "misses": sum("CACHE MISS for 'jit_step'" in m for m in messages),
    }


@pytest.mark.slow
def test_restart_loads_each_train_step_from_the_compilation_cache(tmp_path, monkeypatch, caplog):
    from ed_jax.train.step_choice import StepChooser

    monkeypatch.setenv("ED_JAX_CACHE", str(tmp_path / "cache"))  # a fresh cache
    monkeypatch.delenv("ED_JAX_COMPILATION_CACHE", raising=False)
    caplog.set_level(logging.DEBUG, logger="jax._src.compiler")
    config = get_config("tiny", RESTART_OVERRIDES)
    chooser = StepChooser(config.seed, config.effective_p_text)
    kinds = [chooser.choose() for _ in range(config.total_steps)]
    workdir = tmp_path / "run"

    def train():
        caplog.clear()
        out = run_experiment(
            config,
            workdir,
            open_source(config),
            eval_splits=(),
            figures=False,
            progress=False,
            reuse_finished=False,
            log=lambda _: None,
        )
        return out["train"], _train_step_programs(caplog.records)

    summary, first = train()
    assert summary["resumed_from"] is None
    # One compilation per step kind, however often each kind runs.
    assert first == {"hits": 0, "misses": len(set(kinds))}
    # The process stopped after the checkpoint of step 4: the restart (in this process, with
    # new jitted functions, as a new process would have) loads each kind once.
    shutil.rmtree(workdir / "checkpoints" / "8")
    summary, restart = train()
    assert summary["resumed_from"] == 4 and summary["steps_run"] == 4
    assert set(kinds[4:]) == {"text", "image"} and len(kinds[4:]) > 2
    assert restart == {"hits": 2, "misses": 0}


def test_compilation_cache_can_be_turned_off(tmp_path, monkeypatch):
    import jax
    import jax.numpy as jnp
    from jax.experimental.compilation_cache import compilation_cache

    from ed_jax.experiment.run import enable_compilation_cache

    names = (
        "jax_enable_compilation_cache",
        "jax_compilation_cache_dir",
        "jax_persistent_cache_min_compile_time_secs",
    )
    before = {name: getattr(jax.config, name) for name in names}

    def entries_written(folder, setting) -> int:
        if setting is None:
            monkeypatch.delenv("ED_JAX_COMPILATION_CACHE", raising=False)
        else:
            monkeypatch.setenv("ED_JAX_COMPILATION_CACHE", setting)
        enable_compilation_cache(folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # store anything
        jax.jit(lambda x: jnp.sin(x) * len(str(folder)))(jnp.ones(3)).block_until_ready()
        return len(list(folder.glob("*"))) if folder.exists() else 0

    try:
        assert entries_written(tmp_path / "on", None) >= 1
        assert entries_written(tmp_path / "off", "0") == 0
        assert not jax.config.jax_enable_compilation_cache
        assert entries_written(tmp_path / "on_again", "1") >= 1
    finally:
        for name, value in before.items():
            jax.config.update(name, value)
        compilation_cache.reset_cache()


if __name__ == "__main__":
    _train_tiny(sys.argv[1])
