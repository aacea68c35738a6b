"""Command lines: user errors give one line naming the problem, exit status 2 and no
traceback; the ablation's ``--seeds N`` reports mean ± std over real tiny runs."""

import subprocess
import sys

import pytest

from tests.helpers import REPO_ROOT


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["experiments.evaluate", "--workdir", "/nonexistent/run", "--out", "m.json"],
            "config.json not found",
        ),
        (
            [
                "experiments.embodied_eval",
                "--kitti-root",
                "/nonexistent",
                "--labels-root",
                "/tmp",
                "--out",
                "r.json",
            ],
            "kitti root '/nonexistent' is not a folder",
        ),
    ],
)
def test_user_errors_exit_2_with_one_line(args, message, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_mean_and_std_over_seeds_use_the_sample_std():
    from ed_jax.experiment.ablation import format_mean_std, mean_and_std

    mean, std = mean_and_std([{"abs_rel": 0.1, "car": None}, {"abs_rel": 0.3, "car": 0.2}])
    assert mean["abs_rel"] == pytest.approx(0.2) and std["abs_rel"] == pytest.approx(0.1 * 2**0.5)
    assert mean["car"] is None and std["car"] is None  # absent in one run: no number
    one_mean, one_std = mean_and_std([{"abs_rel": 0.123456789}])
    assert one_mean == {"abs_rel": 0.123456789} and one_std == {"abs_rel": 0.0}
    assert format_mean_std(0.2, 0.0) == "0.2000"
    # A value no seed changes (the embodied prior) has no spread, not a rounding residue.
    assert mean_and_std([{"d2": 0.7708123}] * 3)[1] == {"d2": 0.0}
    assert format_mean_std(0.2, 0.01414) == "0.2000 ± 0.0141"


@pytest.mark.slow
def test_ablation_with_two_seeds_reports_mean_std_and_seeds(tmp_path):
    """Real tiny runs: row 1 with seeds 0 and 1, each in its own directory; the row's test
    metrics are their mean and test_std their sample std (ddof=1)."""
    import json

    from experiments import ablation

    args = ["--config", "tiny", "--workdir", str(tmp_path), "--rows", "1", "--seeds", "2"]
    args += ["--set", "total_steps=2", "--set", "num_devices=1", "--no-progress"]
    assert ablation.main(args) == 0
    rows = json.loads((tmp_path / "ablation.json").read_text())
    assert isinstance(rows, list) and len(rows) == 1
    row = rows[0]
    assert row["seeds"] == [0, 1] and row["seed"] == 0
    assert row["workdirs"] == [str(tmp_path / "row1"), str(tmp_path / "row1_seed1")]
    runs = [
        json.loads((tmp_path / d / "final_metrics.json").read_text())
        for d in ("row1", "row1_seed1")
    ]
    assert [r["config"]["seed"] for r in runs] == [0, 1]
    for split in ("test", "test_shifted"):
        a, b = (r[split]["metrics"] for r in runs)
        assert a != b  # two seeds, two models
        for name in a:
            assert row[split][name] == pytest.approx((a[name] + b[name]) / 2)
            assert row[f"{split}_std"][name] == pytest.approx(abs(a[name] - b[name]) / 2**0.5)
        # The prior is the data's, the same for both seeds.
        assert row[f"{split}_embodied_prior"] == runs[0][split]["embodied_prior"]
        assert set(row[f"{split}_embodied_prior_std"].values()) == {0.0}
    assert " ± " in (tmp_path / "ablation.md").read_text()
