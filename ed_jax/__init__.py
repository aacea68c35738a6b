"""ed_jax: metric depth from one image and its camera (Vision-Language Embodiment, CVPR 2025).

    from ed_jax import DepthEstimator

    est = DepthEstimator.from_checkpoint("runs/demo/row5")
    out = est.predict(rgb, camera)  # out.depth [H, W] m, out.std, out.embodied_depth

The subpackages (geometry, embodied, text, models, train, eval, experiment) are the library;
the top level loads them only when a name is first used, so ``import ed_jax`` stays cheap.
"""

from __future__ import annotations

_LAZY = {"DepthEstimator": "ed_jax.predict", "Prediction": "ed_jax.predict"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ed_jax' has no attribute {name!r}")


__all__ = sorted(_LAZY)
