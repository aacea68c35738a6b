"""Command-line errors: one line naming the problem, exit status 2, no traceback."""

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
