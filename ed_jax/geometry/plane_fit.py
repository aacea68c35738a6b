"""Fitting a plane n·X = h to 3-D points: weighted least squares and RANSAC.

Both return the plane oriented like every ed_jax plane (h ≥ 0, n pointing from the
origin towards the plane) and are jit-compatible: RANSAC works on a fixed number of
points with an optional validity mask instead of a data-dependent subset.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ed_jax.errors import InputError
from ed_jax.geometry.ground_plane import _orient
from ed_jax.geometry.validation import as_float, check_positive, check_shape, is_concrete


def fit_plane_least_squares(points, weights=None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Total least-squares plane (minimises Σ w·(n·X − h)², the orthogonal distances).

    Args:
      points: [N, 3] metres, N ≥ 3 non-collinear.
      weights: optional [N] non-negative weights (0 drops a point).

    Returns:
      (normal [3], offset).
    """
    check_shape("points", points, (3,))
    points = as_float(points)
    if points.ndim != 2:
        raise InputError(f"points must have shape [N, 3], got {points.shape}")
    if is_concrete(points) and points.shape[0] < 3:
        raise InputError(f"points must hold at least 3 points, got {points.shape[0]}")
    w = jnp.ones(points.shape[0], jnp.float32) if weights is None else jnp.asarray(weights)
    w = w.astype(jnp.float32)
    total = jnp.maximum(jnp.sum(w), 1e-12)
    centroid = jnp.sum(points * w[:, None], 0) / total
    centred = points - centroid
    scatter = jnp.einsum("n,ni,nj->ij", w, centred, centred) / total
    # The eigenvector of the smallest eigenvalue of the scatter matrix (ascending order).
    _, vectors = jnp.linalg.eigh(scatter)
    normal = vectors[:, 0]
    return _orient(normal, jnp.dot(normal, centroid))


def fit_plane_ransac(
    points,
    key_or_seed,
    *,
    threshold: float = 0.05,
    iterations: int = 256,
    valid=None,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """RANSAC plane fit, refined by least squares on the inliers of the best hypothesis.

    Deterministic for a given key (or integer seed).

    Args:
      points: [N, 3] metres.
      key_or_seed: a `jax.random` key or an int seed.
      threshold: inlier distance |n·X − h| in metres.
      iterations: number of 3-point hypotheses (static).
      valid: optional [N] bool; invalid points are never sampled nor counted (lets
        callers pad to a fixed N under jit).

    Returns:
      normal [3], offset, inliers [N] bool (w.r.t. the refined plane).
    """
    check_shape("points", points, (3,))
    check_positive("threshold", threshold)
    if not isinstance(iterations, int) or iterations < 1:
        raise InputError(f"iterations must be a positive int, got {iterations!r}")
    points = as_float(points)
    n = points.shape[0]
    if n < 3:
        raise InputError(f"points must hold at least 3 points, got {n}")
    key = jax.random.key(key_or_seed) if isinstance(key_or_seed, int) else key_or_seed
    valid = jnp.ones(n, bool) if valid is None else jnp.asarray(valid, bool)
    if is_concrete(valid) and int(jnp.sum(valid)) < 3:
        raise InputError(f"valid must mark at least 3 points, got {int(jnp.sum(valid))}")
    if is_concrete(points) and is_concrete(valid):
        # Eager callers with varying N (a LiDAR scan per frame) would recompile every
        # time: pad to the next power of two with invalid points instead.
        padded = 1 << max(n - 1, 1).bit_length()
        points = jnp.pad(points, ((0, padded - n), (0, 0)))
        valid = jnp.pad(valid, (0, padded - n))
    normal, offset, inliers = _ransac(points, valid, key, threshold, iterations)
    return normal, offset, inliers[:n]


@functools.partial(jax.jit, static_argnames="iterations")
def _ransac(points, valid, key, threshold, iterations):
    n = points.shape[0]
    # Sample 3 valid points per hypothesis, uniformly among the valid ones.
    p = valid.astype(points.dtype) / jnp.sum(valid)
    idx = jax.random.choice(key, n, shape=(iterations, 3), p=p)  # [I, 3]
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]  # [I, 3] each
    normals = jnp.cross(b - a, c - a)
    norms = jnp.linalg.norm(normals, axis=-1)
    degenerate = norms < 1e-9
    normals = normals / jnp.where(degenerate, 1.0, norms)[:, None]
    offsets = jnp.sum(normals * a, -1)
    distances = jnp.abs(points @ normals.T - offsets[None, :])  # [N, I]
    counts = jnp.sum((distances < threshold) & valid[:, None], 0)
    counts = jnp.where(degenerate, -1, counts)
    best = jnp.argmax(counts)
    best_inliers = (distances[:, best] < threshold) & valid

    normal, offset = fit_plane_least_squares(points, best_inliers.astype(points.dtype))
    inliers = (jnp.abs(points @ normal - offset) < threshold) & valid
    return normal, offset, inliers
