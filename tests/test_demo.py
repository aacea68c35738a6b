"""The main job's parallel runner: each Table 6 row trains in its own process."""

import json

import pytest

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
