"""The main job's parallel runner: each Table 6 row trains in its own process."""

import json

import pytest

from ed_jax.experiment.ablation import with_seed
from ed_jax.experiment.config import to_dict
from experiments import demo


@pytest.fixture
def one_device(monkeypatch):
    # The workers inherit the environment: one CPU device, like a user's machine (the test
    # session asks for four fake devices, and the tiny batch is not divisible by four).
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")


@pytest.mark.slow
def test_rows_train_in_their_own_processes_and_give_the_tables(tmp_path, one_device):
    lines = []
    results = demo.train_rows_in_parallel(
        "tiny", tmp_path, (1, 5), {"total_steps": 2}, poll_s=0.5, log=lines.append
    )
    assert [r["row"] for r in results] == [1, 5]
    assert results[1]["flags"] == {"ESD": True, "EFF": True, "TD": True, "DD": True}
    assert not any(results[0]["flags"].values()) and results[0]["steps"] == 2
    for r in results:
        out = json.loads((tmp_path / f"row{r['row']}" / "final_metrics.json").read_text())
        assert out["train"]["steps_run"] == 2
        for split in ("test", "test_shifted"):
            assert r[split] == out[split]["metrics"]  # the worker's own numbers, unchanged
        assert (tmp_path / f"row{r['row']}" / "figures" / "test.png").is_file()
        # The worker's output went to its log: the final table of experiments.train.
        assert "| test |" in (tmp_path / f"row{r['row']}.log").read_text()
    assert json.loads((tmp_path / "ablation.json").read_text()) == results
    assert "## test_shifted" in (tmp_path / "ablation.md").read_text()
    # The embodied prior alone is a row of the demo's table on each split, the run's own.
    table = demo.summary_table(results).splitlines()
    for split in ("test", "test_shifted"):
        prior = results[1][f"{split}_embodied_prior"]
        out = json.loads((tmp_path / "row5" / "final_metrics.json").read_text())
        assert prior == out[split]["embodied_prior"]
        line = next(x for x in table if x.startswith(f"| {demo.PRIOR_ROW}") and f"| {split} |" in x)
        assert f"{prior['abs_rel']:.4f}" in line
    assert any("row 5: training in a process of its own" in line for line in lines)
    # The configurations are the ablation runner's: a sequential rerun resumes them as is.
    for r in results:
        saved = json.loads((tmp_path / f"row{r['row']}" / "config.json").read_text())
        config = demo.row_config("tiny", r["row"], {"total_steps": 2})
        assert saved == to_dict(config)

    # Rerun on the finished rows: the workers reuse their results and the runner returns as
    # soon as they exit, with one status line, instead of sleeping out a status period.
    lines.clear()
    again = demo.train_rows_in_parallel(
        "tiny", tmp_path, (1, 5), {"total_steps": 2}, poll_s=3600, log=lines.append
    )
    assert again == results
    status = [line for line in lines if line.startswith("[")]
    assert len(status) == 1 and status[0].endswith("row 1: done | row 5: done")
    assert "final_metrics.json is reused" in (tmp_path / "row5.log").read_text()


@pytest.mark.slow
def test_a_failing_row_stops_the_demo_and_shows_its_log(tmp_path, one_device):
    # Row 5's directory holds a run of another configuration: its worker exits with an error.
    (tmp_path / "row5" / "checkpoints").mkdir(parents=True)
    (tmp_path / "row5" / "config.json").write_text(json.dumps({"name": "another run"}))
    with pytest.raises(demo.RowFailed, match="row 5 failed") as failure:
        demo.train_rows_in_parallel(
            "tiny", tmp_path, (1, 5), {"total_steps": 2}, poll_s=0.5, log=lambda *_: None
        )
    assert "holds a run with another configuration" in str(failure.value)


def test_the_table_shows_the_prior_row_and_mean_std_over_seeds():
    metrics = dict.fromkeys(demo.METRIC_NAMES, 0.5)
    std = dict.fromkeys(demo.METRIC_NAMES, 0.01)
    prior = dict.fromkeys(demo.METRIC_NAMES, 0.25)
    rows = []
    for row in (5, 1):
        entry = {"row": row, "seeds": [0, 1]}
        for split in ("test", "test_shifted"):
            entry |= {split: metrics, f"{split}_std": std}
            if row == 5:
                entry |= {f"{split}_embodied_prior": prior}
        rows.append(entry)
    lines = demo.summary_table(rows).splitlines()[2:]
    assert [line.split(" | ")[0] for line in lines[:3]] == [
        "| embodied prior alone (input of row 5)",
        "| full model (row 5)",
        "| image-only baseline (row 1)",
    ]
    assert "| test | 0.2500 |" in lines[0] and "| test | 0.5000 ± 0.0100 |" in lines[1]
    assert lines[3].startswith("| embodied prior alone") and "| test_shifted |" in lines[3]


@pytest.mark.slow
def test_seeds_train_in_their_own_directories(tmp_path, one_device):
    results = demo.train_rows_in_parallel(
        "tiny", tmp_path, (1,), {"total_steps": 2}, seeds=2, poll_s=0.5, log=lambda *_: None
    )
    (row,) = results
    assert row["seeds"] == [0, 1]
    runs = [
        json.loads((tmp_path / d / "final_metrics.json").read_text())
        for d in ("row1", "row1_seed1")
    ]
    assert [r["config"]["seed"] for r in runs] == [0, 1]
    # The worker of seed 1 built the ablation runner's config: a sequential rerun reuses it.
    assert runs[1]["config"] == to_dict(
        with_seed(demo.row_config("tiny", 1, {"total_steps": 2}), 1)
    )
    a, b = (r["test"]["metrics"]["abs_rel"] for r in runs)
    assert row["test"]["abs_rel"] == pytest.approx((a + b) / 2)
    assert row["test_std"]["abs_rel"] == pytest.approx(abs(a - b) / 2**0.5) and a != b
    assert (tmp_path / "row1_seed1.log").is_file()
