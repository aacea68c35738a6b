"""Shared test setup.

Four fake CPU devices are requested before JAX starts so that the
data-parallel tests can compare a sharded run with a one-device run.
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pathlib  # noqa: E402

import pytest  # noqa: E402

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO_ROOT.parent / "shared"


def require_shared(*parts: str) -> pathlib.Path:
    """Path under ../shared; skips when absent, fails when CI is set (CI always has it)."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        message = f"real sample data not found at {path} (the ../shared folder beside the checkout)"
        if os.environ.get("CI"):
            pytest.fail(message + "; CI must have it")
        pytest.skip(message)
    return path


@pytest.fixture
def kitti_samples() -> pathlib.Path:
    return require_shared("data", "kitti_samples")


@pytest.fixture
def ddad_samples() -> pathlib.Path:
    return require_shared("data", "ddad_samples")


@pytest.fixture
def shared_models() -> pathlib.Path:
    return require_shared("models")
