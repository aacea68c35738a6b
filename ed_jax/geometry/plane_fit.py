"""Fitting a plane n·X = h to 3-D points: weighted least squares, RANSAC, and RANSAC with
an inlier band measured from the points' own scatter (:func:`fit_plane_robust`).

All return the plane oriented like every ed_jax plane (h ≥ 0, n pointing from the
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


def fit_plane_robust(
    points,
    key_or_seed,
    *,
    search_threshold: float = 0.2,
    sigma_multiple: float = 3.0,
    min_sigma: float = 0.02,
    iterations: int = 256,
    refinements: int = 5,
    valid=None,
) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """RANSAC plane whose inlier band is set by the points' own measured scatter.

    A fixed inlier distance near the points' noise (5 cm against the 1.5–4.5 cm scatter of
    KITTI road points about their plane) cuts the inlier distribution in its body: many
    slabs of the road then tie for the best consensus, the least-squares refinement fits
    whichever one RANSAC happened to draw, and the plane tilts with the seed. Here RANSAC
    only *finds* the dominant plane, with the generous ``search_threshold``; then, for
    ``refinements`` rounds, the noise scale σ is estimated robustly (1.4826 × the median
    absolute deviation of the residuals within ``search_threshold``, at least
    ``min_sigma``) and the plane is refitted by least squares to the points within
    ``sigma_multiple`` × σ (3σ keeps 99.7 % of Gaussian inliers). The result does not
    depend on the seed once RANSAC has found the dominant plane.

    Args:
      points: [N, 3] metres.
      key_or_seed: a `jax.random` key or an int seed.
      search_threshold: RANSAC's inlier distance while searching, metres (also bounds
        the residuals the noise scale is measured on).
      sigma_multiple: inlier band of the refinement in units of the measured σ.
      min_sigma: floor of σ, metres (the sensor's own range noise: a scatter below it is
        an artefact of few points, and a zero σ would reject every point).
      iterations: RANSAC hypotheses (static).
      refinements: σ-estimate / refit rounds (static).
      valid: optional [N] bool; invalid points are never used (padding under jit).

    Returns:
      normal [3], offset, inliers [N] bool (within sigma_multiple·σ of the result),
      sigma (the last noise scale, metres).
    """
    check_positive("search_threshold", search_threshold)
    check_positive("sigma_multiple", sigma_multiple)
    check_positive("min_sigma", min_sigma)
    if not isinstance(refinements, int) or refinements < 1:
        raise InputError(f"refinements must be a positive int, got {refinements!r}")
    normal, offset, _ = fit_plane_ransac(
        points, key_or_seed, threshold=search_threshold, iterations=iterations, valid=valid
    )
    points = as_float(points)
    n = points.shape[0]
    valid = jnp.ones(n, bool) if valid is None else jnp.asarray(valid, bool)
    if is_concrete(points) and is_concrete(valid):
        # As in fit_plane_ransac: pad eager inputs so one compilation serves many N.
        padded = 1 << max(n - 1, 1).bit_length()
        points = jnp.pad(points, ((0, padded - n), (0, 0)))
        valid = jnp.pad(valid, (0, padded - n))
    normal, offset, inliers, sigma = _refine_by_scatter(
        points, valid, normal, offset, search_threshold, sigma_multiple, min_sigma, refinements
    )
    return normal, offset, inliers[:n], sigma


@functools.partial(jax.jit, static_argnames="refinements")
def _refine_by_scatter(
    points, valid, normal, offset, search_threshold, sigma_multiple, min_sigma, refinements
):
    sigma = jnp.asarray(min_sigma, points.dtype)
    for _ in range(refinements):
        residuals = points @ normal - offset  # [N] signed distances, metres
        near = valid & (jnp.abs(residuals) < search_threshold)
        centred = residuals - jnp.nanmedian(jnp.where(near, residuals, jnp.nan))
        mad = jnp.nanmedian(jnp.where(near, jnp.abs(centred), jnp.nan))
        sigma = jnp.maximum(1.4826 * jnp.nan_to_num(mad), min_sigma)
        band = valid & (jnp.abs(residuals) < sigma_multiple * sigma)
        # Too few points in the band (degenerate input): keep the previous plane.
        enough = jnp.sum(band) >= 3
        refit_normal, refit_offset = fit_plane_least_squares(points, band.astype(points.dtype))
        normal = jnp.where(enough, refit_normal, normal)
        offset = jnp.where(enough, refit_offset, offset)
    inliers = valid & (jnp.abs(points @ normal - offset) < sigma_multiple * sigma)
    return normal, offset, inliers, sigma
