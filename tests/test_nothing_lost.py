"""A kill at any moment leaves nothing a later run would read as valid, and loses nothing.

The SIGKILL-and-resume test of a real training run is in test_train_checkpoints.py, the
atomic file itself in test_atomic_file.py; these tests cover the run's own small files.
A kill is simulated by failing the final rename of `ed_jax.atomic_file` (the one moment
a write becomes visible) or by a line cut in half.
"""

from __future__ import annotations

import json
import os

import pytest

from ed_jax.experiment.config import to_dict
from ed_jax.experiment.run import write_config_file
from ed_jax.train.loop import MetricsLog
from experiments.configs import get_config


class Killed(BaseException):
    """Stands for SIGKILL: not an Exception, so nothing on the way catches it."""


def _kill_at_rename(monkeypatch):
    def rename(*args, **kwargs):
        raise Killed()

    monkeypatch.setattr(os, "replace", rename)


def test_a_kill_while_writing_config_json_keeps_the_previous_file(tmp_path, monkeypatch):
    config = to_dict(get_config("tiny"))
    write_config_file(tmp_path, config)
    before = (tmp_path / "config.json").read_bytes()
    (tmp_path / "checkpoints").mkdir()
    with monkeypatch.context() as patch:
        _kill_at_rename(patch)
        with pytest.raises(Killed):
            write_config_file(tmp_path, config)
    assert (tmp_path / "config.json").read_bytes() == before
    assert json.loads(before) == config
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoints", "config.json"]
    write_config_file(tmp_path, config)  # the run resumes: same config, no error


def test_metrics_log_drops_a_cut_line_and_rows_after_the_checkpoint(tmp_path):
    rows = [{"step": s, "train/loss": 1.0 / s} for s in (10, 20, 30)]
    text = "".join(json.dumps(r) + "\n" for r in rows) + '{"step": 40, "train/lo'
    (tmp_path / "metrics.jsonl").write_text(text)
    MetricsLog(tmp_path, resume_step=20, tensorboard=False)
    kept = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert kept == rows[:2]


def test_a_kill_while_metrics_log_rewrites_keeps_the_history(tmp_path, monkeypatch):
    text = "".join(json.dumps({"step": s, "train/loss": 0.5}) + "\n" for s in (10, 20, 30))
    (tmp_path / "metrics.jsonl").write_text(text)
    _kill_at_rename(monkeypatch)
    with pytest.raises(Killed):
        MetricsLog(tmp_path, resume_step=20, tensorboard=False)
    assert (tmp_path / "metrics.jsonl").read_text() == text
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]
