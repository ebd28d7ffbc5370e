"""k-means++ seeding, Lloyd's k-means and the mixture initialisations, in JAX.

These give the initial responsibilities of :func:`bpromp_jax.bgmm.fit` for scikit-learn's four
``init_params``: ``"kmeans"`` (one-hot labels of k-means, seeded by greedy k-means++ as
``sklearn.cluster.KMeans(n_init=1)``), ``"k-means++"`` (one-hot at the seeds), ``"random"``
(uniform, row-normalised) and ``"random_from_data"`` (one-hot at distinct random rows).

The random numbers are drawn per row and per component with ``jax.random.fold_in`` and
Gumbel-max sampling, so they do not depend on the padded array sizes: with trailing masked rows
or components, a padded call and the unpadded call with the same key give the same result.
They do not reproduce scikit-learn's NumPy random streams (no JAX code can); parity with
scikit-learn is tested from shared initial responsibilities.

Differences from scikit-learn's ``KMeans`` (stated, deliberate): an empty cluster keeps its
previous centre instead of being relocated to a far point (k-means++ seeds are data points, so
clusters are empty only with duplicated rows); the number of greedy local trials is
``2 + floor(log K)`` with K the number of active components, as scikit-learn.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

Array = jax.Array


def _row_gumbels(key: Array, n: int, dtype) -> Array:
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))
    return jax.vmap(lambda k: jax.random.gumbel(k, (), dtype))(keys)


def _row_uniforms(key: Array, n: int, k: int, dtype) -> Array:
    def cell(i, j):
        return jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, i), j), (), dtype)

    return jax.vmap(lambda i: jax.vmap(lambda j: cell(i, j))(jnp.arange(k)))(jnp.arange(n))


def _sq_dist(X: Array, centres: Array) -> Array:
    """Squared Euclidean distances (N, K)."""
    return jnp.sum((X[:, None, :] - centres[None, :, :]) ** 2, axis=-1)


def kmeans_plusplus(
    key: Array, X: Array, sample_mask: Array, component_mask: Array
) -> tuple[Array, Array]:
    """Greedy k-means++ seeding (Arthur & Vassilvitskii 2007; scikit-learn's variant).

    Args:
        key: PRNG key. X: (N, d). sample_mask: (N,) bool. component_mask: (K,) bool.
    Returns:
        centres (K, d) and their row indices (K,); masked components get index -1 and a
        zero centre.
    """
    n, d = X.shape
    k_max = component_mask.shape[0]
    dtype = X.dtype
    n_active_comp = jnp.sum(component_mask)
    max_trials = 2 + int(math.log(max(k_max, 1)))
    n_trials = 2 + jnp.floor(jnp.log(jnp.maximum(n_active_comp, 1))).astype(jnp.int32)
    log_row_ok = jnp.where(sample_mask, 0.0, -jnp.inf).astype(dtype)

    def step(c, carry):
        centres, indices, closest, started = carry
        ckey = jax.random.fold_in(key, c)
        # The first seed is uniform over the rows; the next ones are the best of n_trials
        # candidates drawn with probability proportional to D(x)^2 (Gumbel-max per trial).
        log_p = jnp.where(
            sample_mask & (closest > 0), jnp.log(jnp.where(closest > 0, closest, 1.0)), -jnp.inf
        )
        log_p = jnp.where(started & jnp.any(jnp.isfinite(log_p)), log_p, log_row_ok)
        cands = jax.vmap(
            lambda t: jnp.argmax(log_p + _row_gumbels(jax.random.fold_in(ckey, t), n, dtype))
        )(jnp.arange(max_trials))
        new_dist = jnp.sum((X[None] - X[cands][:, None]) ** 2, -1)  # (trials, N)
        cand_dist = jnp.where(started, jnp.minimum(closest[None, :], new_dist), new_dist)
        cand_dist = jnp.where(sample_mask[None, :], cand_dist, 0.0)
        pot = jnp.where(jnp.arange(max_trials) < n_trials, jnp.sum(cand_dist, axis=1), jnp.inf)
        best = jnp.where(started, jnp.argmin(pot), 0)
        active = component_mask[c]
        centres = jnp.where(active, centres.at[c].set(X[cands[best]]), centres)
        indices = jnp.where(active, indices.at[c].set(cands[best].astype(jnp.int32)), indices)
        closest = jnp.where(active, cand_dist[best], closest)
        return centres, indices, closest, started | active

    carry0 = (
        jnp.zeros((k_max, d), dtype),
        jnp.full((k_max,), -1, jnp.int32),
        jnp.zeros((n,), dtype),
        jnp.asarray(False),
    )
    centres, indices, _, _ = lax.fori_loop(0, k_max, step, carry0)
    return centres, indices


def lloyd(
    X: Array,
    centres: Array,
    sample_mask: Array,
    component_mask: Array,
    max_iter: int = 300,
    tol: float = 1e-4,
) -> tuple[Array, Array]:
    """Lloyd iterations from ``centres`` (K, d).

    Stops as scikit-learn's ``KMeans``: labels unchanged, or the squared centre shift at most
    ``tol * mean(var(X))``. Returns the final centres (K, d) and labels (N,) of unmasked rows
    (masked rows get label 0).
    """
    dtype = X.dtype
    w = sample_mask.astype(dtype)
    n_eff = jnp.sum(w)
    mean = jnp.sum(X * w[:, None], 0) / n_eff
    var = jnp.sum(((X - mean) ** 2) * w[:, None], 0) / n_eff
    tol_abs = jnp.mean(var) * tol

    def assign(c):
        dist = jnp.where(component_mask[None, :], _sq_dist(X, c), jnp.inf)
        return jnp.argmin(dist, axis=1)

    def update(labels, c):
        one_hot = jax.nn.one_hot(labels, c.shape[0], dtype=dtype) * w[:, None]
        counts = jnp.sum(one_hot, 0)
        new = (one_hot.T @ X) / jnp.maximum(counts, 1.0)[:, None]
        return jnp.where((counts > 0)[:, None] & component_mask[:, None], new, c)

    def cond(carry):
        _, _, it, done = carry
        return (it < max_iter) & ~done

    def body(carry):
        c, labels, it, _ = carry
        new_c = update(labels, c)
        new_labels = assign(new_c)
        shift = jnp.sum((new_c - c) ** 2)
        same = jnp.all(jnp.where(sample_mask, new_labels == labels, True))
        return new_c, new_labels, it + 1, same | (shift <= tol_abs)

    labels0 = assign(centres)
    # Every sweep ends with an assignment to its new centres, so labels match c on exit.
    c, labels, _, _ = lax.while_loop(cond, body, (centres, labels0, 0, jnp.asarray(False)))
    return c, jnp.where(sample_mask, labels, 0)


def initial_responsibilities(
    key: Array,
    X: Array,
    sample_mask: Array,
    component_mask: Array,
    init_params: str = "kmeans",
    *,
    max_iter: int = 300,
    tol: float = 1e-4,
) -> Array:
    """Initial responsibilities (N, K) for ``init_params`` (see the module docstring).

    Zero on masked rows and masked components.
    """
    n, _ = X.shape
    k = component_mask.shape[0]
    dtype = X.dtype
    valid = sample_mask[:, None] & component_mask[None, :]
    if init_params == "kmeans":
        centres, _ = kmeans_plusplus(key, X, sample_mask, component_mask)
        _, labels = lloyd(X, centres, sample_mask, component_mask, max_iter, tol)
        resp = jax.nn.one_hot(labels, k, dtype=dtype)
    elif init_params == "k-means++":
        _, idx = kmeans_plusplus(key, X, sample_mask, component_mask)
        resp = jnp.zeros((n, k), dtype)
        resp = resp.at[jnp.where(idx >= 0, idx, n), jnp.arange(k)].set(1.0, mode="drop")
    elif init_params == "random":
        u = _row_uniforms(key, n, k, dtype)
        u = jnp.where(valid, u, 0.0)
        resp = u / jnp.maximum(jnp.sum(u, axis=1, keepdims=True), jnp.finfo(dtype).tiny)
    elif init_params == "random_from_data":
        # k distinct rows without replacement: Gumbel top-k over unmasked rows.
        score = jnp.where(sample_mask, _row_gumbels(key, n, dtype), -jnp.inf)
        order = jnp.argsort(-score)
        # Component c (counted among active components) takes the c-th best row.
        rank = jnp.cumsum(component_mask) - 1
        rows = order[jnp.clip(rank, 0, n - 1)]
        resp = jnp.zeros((n, k), dtype)
        rows = jnp.where(component_mask, rows, n)
        resp = resp.at[rows, jnp.arange(k)].set(1.0, mode="drop")
    else:
        raise ValueError(f"unknown init_params {init_params!r}")
    return jnp.where(valid, resp, 0.0)
