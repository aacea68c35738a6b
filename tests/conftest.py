"""Shared test setup: the environment before JAX starts, and the fixtures.

Four fake CPU devices are requested before JAX starts so that the
data-parallel tests can compare a sharded run with a one-device run.
Shared stand-ins (paths, fake models, fake data) are in ``tests/helpers.py``.
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pathlib  # noqa: E402

import pytest  # noqa: E402

from tests.helpers import require_shared  # noqa: E402


@pytest.fixture
def kitti_samples() -> pathlib.Path:
    return require_shared("data", "kitti_samples")


@pytest.fixture
def ddad_samples() -> pathlib.Path:
    return require_shared("data", "ddad_samples")


@pytest.fixture
def shared_models() -> pathlib.Path:
    return require_shared("models")
