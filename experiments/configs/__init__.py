"""Experiment configurations: the registry of presets and their sweeps.

One file per preset, each with its ``get_config()``, its ``SWEEPS``, its run command and
its expected result: :mod:`~experiments.configs.tiny` (tests: 32×64, a few steps),
:mod:`~experiments.configs.small` (the CPU demo: 96×320 synthetic roads, minutes on 2
cores), :mod:`~experiments.configs.paper` (KITTI Eigen at the 352×1216 KB crop with the
published optimiser). Sweeps shared by the presets are in :mod:`~experiments.configs.sweeps`;
what was measured with them is in ``docs/results.md``.

The config dataclasses live in :mod:`ed_jax.experiment.config`; command-line overrides use
dotted paths (``--set model.latent_dim=64 --set p_text=0.1``), parsed by
:mod:`ed_jax.experiment.overrides` (JSON values, type-checked, no eval). Both are
re-exported here.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator

from ed_jax.errors import InputError
from ed_jax.experiment.config import DataConfig, ExperimentConfig, config_from_dict, to_dict
from ed_jax.experiment.overrides import apply_overrides, parse_assignments
from experiments.configs import paper, small, tiny

PRESETS: dict[str, Callable[[], ExperimentConfig]] = {
    "tiny": tiny.get_config,
    "small": small.get_config,
    "paper": paper.get_config,
}

PRESET_SWEEPS: dict[str, dict[str, Callable[[], Iterator[dict]]]] = {
    "tiny": tiny.SWEEPS,
    "small": small.SWEEPS,
    "paper": paper.SWEEPS,
}

# The sweeps of ``small``, for code written when sweeps were not tied to a preset.
SWEEPS: dict[str, Callable[[], Iterator[dict]]] = small.SWEEPS


def _check_preset(name: str) -> None:
    if name not in PRESETS:
        raise InputError(f"config must be one of {sorted(PRESETS)}, got {name!r}")


def get_config(name: str, overrides: dict | None = None) -> ExperimentConfig:
    """Preset ``name`` with dotted-path ``overrides`` applied."""
    _check_preset(name)
    config = PRESETS[name]()
    return apply_overrides(config, overrides or {})


def sweep_points(names: list[str], preset: str = "small") -> list[dict]:
    """Product of ``preset``'s named sweeps: one merged override dict per point."""
    _check_preset(preset)
    sweeps = PRESET_SWEEPS[preset]
    for name in names:
        if name not in sweeps:
            raise InputError(
                f"sweep must be one of {sorted(sweeps)} for config {preset!r}, got {name!r}"
            )
    points = []
    for combo in itertools.product(*(list(sweeps[n]()) for n in names)):
        merged: dict = {}
        for part in combo:
            merged.update(part)
        points.append(merged)
    return points


__all__ = [
    "PRESETS",
    "PRESET_SWEEPS",
    "SWEEPS",
    "DataConfig",
    "ExperimentConfig",
    "apply_overrides",
    "config_from_dict",
    "get_config",
    "parse_assignments",
    "sweep_points",
    "to_dict",
]
