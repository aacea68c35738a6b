"""Configs: presets (one file each), safe dotted overrides, JSON round trip, per-preset sweeps,
table writers."""

import json

import pytest

from data_pipelines.sources import open_source
from ed_jax.experiment import ablation, overrides
from ed_jax.experiment.run import write_config_file
from experiments import configs, demo, sweep
from experiments.configs import paper, small, tiny


def test_presets_build_and_differ():
    tiny, small, paper = (configs.get_config(n) for n in ("tiny", "small", "paper"))
    assert tiny.model.image_size == (32, 64) and small.model.image_size == (96, 320)
    assert paper.model.image_size == (352, 1216) and paper.text.preset == "rn50"
    assert (paper.optimizer.learning_rate, paper.optimizer.end_learning_rate) == (3e-5, 1e-5)
    assert paper.optimizer.max_grad_norm == 1.0 and paper.loss.variance_focus == 0.85
    assert paper.data.eval_protocol == "kitti_eigen_garg_full"
    with pytest.raises(ValueError, match="config must be one of"):
        configs.get_config("huge")


def test_dotted_overrides_are_parsed_and_type_checked_without_eval():
    parsed = overrides.parse_assignments(
        ["model.latent_dim=32", "p_text=0.01", "model.image_size=[64, 192]", "name=__import__"]
    )
    assert parsed == {
        "model.latent_dim": 32,
        "p_text": 0.01,
        "model.image_size": [64, 192],
        "name": "__import__",  # stays a plain string
    }
    config = configs.get_config("small", parsed)
    assert config.model.latent_dim == 32 and config.p_text == 0.01
    assert config.model.image_size == (64, 192) and config.name == "__import__"
    # ints are accepted for floats, not the reverse; bools are not ints.
    assert (
        configs.get_config("small", {"optimizer.learning_rate": 1}).optimizer.learning_rate == 1.0
    )
    with pytest.raises(ValueError, match="batch_size must be int"):
        configs.get_config("small", {"batch_size": 2.5})
    with pytest.raises(ValueError, match="model.use_td must be bool"):
        configs.get_config("small", {"model.use_td": 1})
    with pytest.raises(ValueError, match="unknown config key 'model.latnt_dim'"):
        configs.get_config("small", {"model.latnt_dim": 3})
    with pytest.raises(ValueError, match="key=value"):
        overrides.parse_assignments(["p_text"])
    # The dataclasses' own validation still runs.
    with pytest.raises(ValueError, match="p_text"):
        configs.get_config("small", {"p_text": 2.0})


def test_config_json_round_trip():
    config = configs.get_config("small", {"model.use_dd": False, "loss.silog_form": "paper"})
    data = json.loads(json.dumps(configs.to_dict(config)))
    assert configs.config_from_dict(data) == config
    # A setting this version does not know is an error, not silently dropped ...
    data["model"]["rgb_skip_full_resolution"] = False
    with pytest.raises(ValueError, match=r"model\.rgb_skip_full_resolution"):
        configs.config_from_dict(data)
    # ... while a missing one takes its default (what runs written before it was added used).
    del data["model"]["rgb_skip_full_resolution"], data["model"]["prior_gate"]
    assert configs.config_from_dict(data).model.prior_gate is False
    # A wrong value names its full dotted path.
    data["model"]["latent_dim"] = "x"
    with pytest.raises(ValueError, match=r"model\.latent_dim must be int"):
        configs.config_from_dict(data)


def test_sweeps_take_the_product_of_named_generators():
    points = configs.sweep_points(["ablation", "p_text"])
    assert len(points) == 5 * 3
    assert points[0] == {
        "model.use_esd": False,
        "model.use_eff": False,
        "model.use_td": False,
        "model.use_dd": False,
        "p_text": 0.01,
    }
    assert all(configs.get_config("tiny", p) for p in points)
    assert configs.sweep_points(["ablation", "p_text"], preset="paper") == points
    assert sweep.point_name(3, {"optimizer.learning_rate": 0.001}) == "003_learning_rate-0.001"


@pytest.mark.parametrize("module", [tiny, small, paper], ids=lambda m: m.__name__)
def test_each_preset_file_is_what_the_registry_serves(module):
    name = module.__name__.rsplit(".", 1)[-1]
    assert module.get_config() == configs.get_config(name) and module.get_config().name == name
    assert configs.PRESETS[name] is module.get_config
    assert configs.PRESET_SWEEPS[name] is module.SWEEPS
    assert set(module.SWEEPS) == {"ablation", "p_text", "learning_rate", "silog_form", "kl_weight"}
    # The top docstring says how to run it and what to expect.
    assert f"--config {name}" in module.__doc__ and "Expected result" in module.__doc__


def test_learning_rate_sweeps_are_relative_to_their_preset():
    def rates(preset):
        points = configs.sweep_points(["learning_rate"], preset=preset)
        lr = [p["optimizer.learning_rate"] for p in points]
        return lr, [p["optimizer.end_learning_rate"] for p in points]

    # small keeps the points its results were measured with (end rate a tenth of each).
    lr, end = rates("small")
    assert lr == [3e-4, 1e-3, 2e-3] and end == [x / 10 for x in lr]
    assert configs.sweep_points(["learning_rate"]) == configs.sweep_points(
        ["learning_rate"], preset="small"
    )
    assert configs.SWEEPS is small.SWEEPS  # the module-level name of older callers
    # paper sweeps around its own 3e-5 and keeps its end/initial ratio (1e-5 / 3e-5).
    lr, end = rates("paper")
    base = paper.get_config().optimizer
    assert base.learning_rate in lr and all(1e-5 <= x <= 1e-4 for x in lr)
    ratio = base.end_learning_rate / base.learning_rate
    assert end == pytest.approx([x * ratio for x in lr])
    lr, _ = rates("tiny")
    assert tiny.get_config().optimizer.learning_rate in lr


def test_unknown_sweep_or_preset_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"sweep must be one of \[.*'learning_rate'.*got 'nope'"):
        configs.sweep_points(["p_text", "nope"], preset="paper")
    with pytest.raises(ValueError, match=r"config must be one of .*got 'huge'"):
        configs.sweep_points(["p_text"], preset="huge")


def test_ablation_rows_set_the_table6_switches_and_models_without_text_skip_text_steps():
    row1 = demo.row_config("small", 1, {})
    row5 = demo.row_config("small", 5, {"seed": 4})
    assert not (row1.model.use_esd or row1.model.use_td) and row1.effective_p_text == 0.0
    assert row5.model.use_dd and row5.seed == 4 and row5.effective_p_text == 0.1
    assert row1.total_steps == row5.total_steps and row1.data == row5.data


def test_tables_list_every_metric():
    metrics = dict.fromkeys(configs_metric_names(), 0.5)
    rows = [
        {
            "row": r,
            "flags": dict.fromkeys(["ESD", "EFF", "TD", "DD"], r == 5),
            "test": metrics,
            "test_shifted": metrics,
        }
        for r in (1, 5)
    ]
    table = ablation.markdown_table(rows, "test")
    assert table.count("\n") == 3 and "| 5 | ✓ | ✓ | ✓ | ✓ |" in table
    assert "abs_rel" in demo.summary_table(rows)


def configs_metric_names():
    from ed_jax.eval.metrics import METRIC_NAMES

    return METRIC_NAMES


def _fake_run_experiment(calls):
    from ed_jax.eval.metrics import METRIC_NAMES

    def fake(config, workdir, source, *, eval_splits=None, progress=True, **_):
        eval_splits = eval_splits or source.eval_splits
        calls.append((config, str(workdir)))
        value = 0.1 * config.seed + 0.01 * config.model.use_esd + config.p_text
        metrics = dict.fromkeys(METRIC_NAMES, value)
        return {
            s: {"metrics": metrics, "protocol": {"name": "synthetic_roads"}} for s in eval_splits
        }

    return fake


def test_sweep_runner_trains_each_point_in_its_own_directory_and_writes_tables(
    tmp_path, monkeypatch
):
    import csv

    calls = []
    monkeypatch.setattr(sweep, "run_experiment", _fake_run_experiment(calls))
    rows = sweep.run_sweep("tiny", ["p_text", "silog_form"], tmp_path, base={"seed": 2})
    assert len(rows) == len(calls) == 6
    assert len({w for _, w in calls}) == 6 and all(c.seed == 2 for c, _ in calls)
    assert {c.loss.silog_form for c, _ in calls} == {"wordepth", "paper"}
    table = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert len(table) == 6 and float(table[0]["abs_rel"]) == pytest.approx(0.22)
    lines = (tmp_path / "results.md").read_text().splitlines()
    assert sum(line.startswith("|") for line in lines) == 2 + 6  # header, rule, 6 points


def test_ablation_runner_writes_both_tables(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(ablation, "run_experiment", _fake_run_experiment(calls))
    row_configs = {row: demo.row_config("tiny", row, {}) for row in (1, 5)}
    results = ablation.run_ablation("tiny", row_configs, tmp_path, open_source, progress=False)
    assert [r["row"] for r in results] == [1, 5]
    assert [c.model.ablation_row for c, _ in calls] == [1, 5]
    saved = json.loads((tmp_path / "ablation.json").read_text())
    assert saved[1]["flags"] == {"ESD": True, "EFF": True, "TD": True, "DD": True}
    text = (tmp_path / "ablation.md").read_text()
    assert "## test" in text and "## test_shifted" in text
    # KITTI has no test_shifted: the tables follow the data set's splits.
    kitti = {"data.dataset": "kitti_eigen", "data.eval_protocol": "kitti_eigen_garg_full"}
    row_configs = {row: demo.row_config("tiny", row, kitti) for row in (1, 2)}
    results = ablation.run_ablation(
        "tiny", row_configs, tmp_path / "kitti", open_source, progress=False
    )
    assert all("test" in r and "test_shifted" not in r for r in results)
    assert "## test_shifted" not in (tmp_path / "kitti" / "ablation.md").read_text()


def test_a_work_directory_resumes_only_its_own_configuration(tmp_path):
    config = configs.to_dict(configs.get_config("tiny"))
    (tmp_path / "checkpoints").mkdir()
    older = json.loads(json.dumps(config))
    del older["model"]["rgb_skip_scales"]  # written before the setting existed: its default
    (tmp_path / "config.json").write_text(json.dumps(older))
    write_config_file(tmp_path, config)
    assert json.loads((tmp_path / "config.json").read_text()) == config  # now spelled in full

    other = configs.to_dict(configs.get_config("tiny", {"model.latent_dim": 12, "p_text": 0.2}))
    with pytest.raises(ValueError, match=r"differs in \['model\.latent_dim', 'p_text'\]"):
        write_config_file(tmp_path, other)
    newer = json.loads(json.dumps(config))
    newer["model"]["from_the_future"] = 1
    (tmp_path / "config.json").write_text(json.dumps(newer))
    with pytest.raises(ValueError, match=r"cannot be read by this version.*from_the_future"):
        write_config_file(tmp_path, config)


def test_the_runners_train_real_tiny_rows(tmp_path, monkeypatch):
    """No stub: the ablation trains Table 6 rows 1 and 5 and the sweep two points of the tiny
    preset for 2 steps each; their tables hold the runs' own final metrics."""
    monkeypatch.setenv("ED_JAX_CACHE", str(tmp_path / "cache"))
    base = {"total_steps": 2, "num_devices": 1}
    row_configs = {row: demo.row_config("tiny", row, base) for row in (1, 5)}
    results = ablation.run_ablation(
        "tiny", row_configs, tmp_path / "abl", open_source, progress=False
    )
    for entry in results:
        stored = json.loads(
            (tmp_path / "abl" / f"row{entry['row']}" / "final_metrics.json").read_text()
        )
        assert stored["train"]["steps_run"] == 2
        assert entry["test"] == stored["test"]["metrics"] and entry["test"]["abs_rel"] > 0
    assert results[0]["test"] != results[1]["test"]  # two different models
    rows = sweep.run_sweep("tiny", ["silog_form"], tmp_path / "sweep", base=base, progress=False)
    assert [r["loss.silog_form"] for r in rows] == ["wordepth", "paper"]
    for r in rows:
        stored = json.loads((tmp_path / "sweep" / r["workdir"] / "final_metrics.json").read_text())
        assert r["abs_rel"] == stored["test"]["metrics"]["abs_rel"]


def test_the_paper_preset_without_text_weights_refuses_to_train_text_rows(tmp_path):
    """Rows 4/5 of ``paper`` never train on a silently random RN50; ``text.weights=random`` is
    the explicit way; rows 1-3 and the tiny-encoder presets need no weights."""
    from ed_jax.experiment.run import run_experiment
    from ed_jax.text.featurizer import check_text_weights

    row5 = configs.get_config("paper")
    assert row5.model.use_td and row5.model.use_dd and row5.text.weights is None
    workdir = tmp_path / "run"
    with pytest.raises(ValueError, match="text.weights is not set: the 'rn50'") as error:
        run_experiment(row5, workdir, source=None, eval_splits=("test",), progress=False)
    assert "text.weights=random" in str(error.value) and "text.weights=PATH" in str(error.value)
    assert not workdir.exists()  # refused before anything is written
    for row in ({"model.use_dd": False}, {"model.use_td": False}):  # rows 4 and 5 alike
        with pytest.raises(ValueError, match="text.weights is not set"):
            check_text_weights(configs.get_config("paper", row))
    check_text_weights(configs.get_config("paper", {"text.weights": "random"}))
    check_text_weights(configs.get_config("paper", {"model.use_td": False, "model.use_dd": False}))
    check_text_weights(configs.get_config("small"))
    check_text_weights(configs.get_config("tiny"))
    # A config.json written before the rule (weights null) still reads back unchanged.
    data = json.loads(json.dumps(configs.to_dict(row5)))
    assert data["text"]["weights"] is None and configs.config_from_dict(data) == row5
