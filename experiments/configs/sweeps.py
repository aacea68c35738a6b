"""Sweeps shared by the presets: generator functions that yield dotted-override dicts.

Each preset file (``tiny.py``, ``small.py``, ``paper.py``) picks the ones it uses into its
``SWEEPS``. A sweep whose values depend on the preset, the learning rate, is a generator in
the preset's own file built with :func:`learning_rates` or :func:`scaled_learning_rates`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence

from ed_jax.models import ablation_switches
from ed_jax.train.train_state import OptimizerConfig


def ablation() -> Iterator[dict]:
    """The five rows of the paper's Table 6 (ESD, EFF, TD, DD switches)."""
    for row in range(1, 6):
        yield {f"model.{k}": v for k, v in ablation_switches(row).items()}


def p_text() -> Iterator[dict]:
    """Probability of a text step: WorDepth's KITTI 0.01, its default 0.1, and 0.5."""
    for p in (0.01, 0.1, 0.5):
        yield {"p_text": p}


def silog_form() -> Iterator[dict]:
    """WorDepth's SiLog (λ = 0.85) against the paper's equation (λ = 1)."""
    for form in ("wordepth", "paper"):
        yield {"loss.silog_form": form}


def kl_weight() -> Iterator[dict]:
    """Weight of both KL terms."""
    for w in (1e-4, 1e-3, 1e-2):
        yield {"loss.text_kl_weight": w, "loss.eps_kl_weight": w}


def learning_rates(pairs: Iterable[tuple[float, float]]) -> Iterator[dict]:
    """One point per ``(initial, end)`` learning-rate pair, the values taken as given."""
    for initial, end in pairs:
        yield {"optimizer.learning_rate": initial, "optimizer.end_learning_rate": end}


def scaled_learning_rates(
    optimizer: OptimizerConfig, factors: Sequence[float] = (0.5, 1.0, 2.0)
) -> Iterator[dict]:
    """The preset's initial and end rate both times each factor.

    Scaling both keeps the preset's end/initial ratio, so every point decays by the same
    schedule shape as the preset itself (``paper``: 3e-5 → 1e-5 gives 1.5e-5 → 5e-6, ...).
    """
    yield from learning_rates(
        (f * optimizer.learning_rate, f * optimizer.end_learning_rate) for f in factors
    )


def preset_sweeps(learning_rate: Callable[[], Iterator[dict]]) -> dict:
    """A preset's named sweeps: the shared ones plus its own ``learning_rate`` sweep."""
    return {
        "ablation": ablation,
        "p_text": p_text,
        "learning_rate": learning_rate,
        "silog_form": silog_form,
        "kl_weight": kl_weight,
    }
