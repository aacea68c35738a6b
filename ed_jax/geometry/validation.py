"""Eager checks of user-facing geometry inputs.

Every check runs only on concrete values: under `jax.jit` / `jax.vmap` / `jax.grad`
the arguments are tracers whose values are unknown, so the checks are skipped there
(the eager call a user makes first is where mistakes are caught).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ed_jax.errors import InputError


def is_concrete(x) -> bool:
    """True when `x` holds actual values (not a JAX tracer)."""
    return not isinstance(x, jax.core.Tracer)


def check_shape(name: str, x, trailing: tuple[int, ...]) -> None:
    """Raises if the trailing dimensions of `x` are not `trailing`."""
    shape = tuple(np.shape(x))
    if len(shape) < len(trailing) or shape[len(shape) - len(trailing) :] != trailing:
        want = "[..., " + ", ".join(map(str, trailing)) + "]"
        raise InputError(f"{name} must have shape {want}, got {shape}")


def check_finite(name: str, x) -> None:
    """Raises if a concrete `x` holds NaN or inf."""
    if is_concrete(x):
        a = np.asarray(x)
        if not np.all(np.isfinite(a)):
            raise InputError(f"{name} must be finite, got {a.tolist()}")


def check_positive(name: str, x) -> None:
    """Raises if a concrete `x` is not finite and > 0 everywhere."""
    if is_concrete(x):
        a = np.asarray(x)
        if not (np.all(np.isfinite(a)) and np.all(a > 0)):
            value = a.item() if a.size == 1 else a.tolist()
            raise InputError(f"{name} must be > 0, got {value}")


_LAST_ROW = np.array([0.0, 0.0, 1.0])
_LAST_ROW_TOLERANCE = 1e-8 + 1e-5 * _LAST_ROW


def check_intrinsics(K) -> None:
    """Checks a [..., 3, 3] intrinsic matrix: finite, positive focal lengths, last row [0 0 1]."""
    check_shape("K", K, (3, 3))
    if not is_concrete(K):
        return
    a = np.asarray(K, dtype=np.float64)
    check_finite("K", a)
    fx, fy = a[..., 0, 0], a[..., 1, 1]
    if np.any(fx <= 0):
        raise InputError(f"focal length fx (K[0, 0]) must be > 0, got {fx.tolist()}")
    if np.any(fy <= 0):
        raise InputError(f"focal length fy (K[1, 1]) must be > 0, got {fy.tolist()}")
    # np.allclose's tolerances, without its ~40 us of overhead (the embodied pipeline checks
    # K every frame).
    if not np.all(np.abs(a[..., 2, :] - _LAST_ROW) <= _LAST_ROW_TOLERANCE):
        raise InputError(f"K's last row must be [0, 0, 1], got {a[..., 2, :].tolist()}")


def check_image_size(height, width) -> None:
    """Image sizes are static Python ints > 0."""
    for name, v in (("height", height), ("width", width)):
        if not isinstance(v, (int, np.integer)) or v <= 0:
            raise InputError(f"{name} must be a positive int, got {v!r}")


def as_float(x) -> jax.Array:
    """`x` as a JAX float array: float64 stays float64 (when x64 is enabled), else float32.

    float32 is the default everywhere; under `jax.enable_x64()` callers who pass float64
    get float64 results (e.g. sub-1e-5-pixel round trips on 1242-pixel-wide images,
    below float32's 1.2e-4-pixel spacing there).
    """
    x = jnp.asarray(x)
    return x if x.dtype == jnp.float64 else x.astype(jnp.float32)
