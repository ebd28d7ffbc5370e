"""Conkey19: an adaptation of Conkey & Hermans (Humanoids 2019) (docs/method.md Sec. 9)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular
from jax.scipy.special import logsumexp

from bpromp_jax.strategies._base import (
    Array,
    _check_count,
    _check_n_context,
    _check_positive,
    _method_jit,
    _ScoreArgmax,
)

# ----------------------------------------------------------------------------------------------
# Conkey19 (Conkey & Hermans 2019, adapted to external contexts)
# ----------------------------------------------------------------------------------------------


class Conkey19Model(NamedTuple):
    """A library of joint Gaussians over ``[c, w]`` (static size K_max, masked).

    Attributes:
        means: (K_max, d) component means (0 for inactive components).
        covariances: (K_max, d, d) covariances (the prior for inactive components).
        counts: (K_max,) int32, demonstrations per component.
        thresholds: (K_max,) tau_k, the joining thresholds (0 for inactive components).
        active: (K_max,) bool.
        labels: (N_max,) int32, the component of each demonstration (-1 on padding).
    """

    means: Array
    covariances: Array
    counts: Array
    thresholds: Array
    active: Array
    labels: Array


def context_mahalanobis(context_means: Array, context_chol: Array, contexts: Array) -> Array:
    """Mahalanobis distances (not squared) of contexts (M, D_c) to K Gaussians; (M, K).

    Args:
        context_means: (K, D_c). context_chol: (K, D_c, D_c) lower Cholesky factors.
    """
    diff = contexts[None, :, :] - context_means[:, None, :]  # (K, M, D_c)
    z = jax.vmap(lambda chol, dk: solve_triangular(chol, dk.T, lower=True))(context_chol, diff)
    return jnp.sqrt(jnp.sum(z**2, axis=1)).T  # z: (K, D_c, M)


def threshold_from_distances(distances: Array, beta: float) -> Array:
    """tau = max of the distances with |d - mean(d)| <= beta std(d) (outliers dropped); ()."""
    m, s = jnp.mean(distances), jnp.std(distances)
    kept = jnp.abs(distances - m) <= beta * s
    return jnp.max(jnp.where(kept, distances, -jnp.inf))


def mahalanobis_threshold(
    key: Array, mean: Array, cov: Array, n_samples: int, beta: float
) -> Array:
    """Conkey & Hermans' threshold for the Gaussian N(mean, cov) (D,); ().

    Draws ``n_samples`` points ``x = mean + L z`` (z ~ N(0, I) from ``key``, L = chol(cov)),
    takes their Mahalanobis distances to the Gaussian and returns
    :func:`threshold_from_distances`. (The distances equal |z|: tau does not depend on the
    Gaussian, only on the samples.)
    """
    chol = jnp.linalg.cholesky(cov)
    z = jax.random.normal(key, (n_samples, mean.shape[0]), dtype=mean.dtype)
    samples = mean + z @ chol.T
    y = solve_triangular(chol, (samples - mean).T, lower=True)
    return threshold_from_distances(jnp.sqrt(jnp.sum(y**2, axis=0)), beta)


def conkey_fit(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    n_context: int,
    max_components: int,
    n_samples: int,
    beta: float,
) -> Conkey19Model:
    """Grow the library over the valid rows of ``X`` in order (a ``lax.scan`` with the mask).

    Row i (a demonstration x = [c, w]) is compared with every active component j through the
    Mahalanobis distance of c to j's context marginal N(mu_j^c, Sigma_j^cc). If the smallest
    distance is below that component's tau_j, x joins it; otherwise x opens a new component
    (mean x, covariance the prior Sigma_0). When all ``max_components`` slots are in use it joins
    the nearest component. The changed component j is then re-estimated from its N_j members:
    mean = their average; covariance = Sigma_0 if N_j = 1, else
    delta Sigma_0 + (1 - delta) Sigma_MLE with delta = exp(-N_j) and Sigma_MLE the (1/N_j)
    sample covariance; and tau_j is redrawn (:func:`mahalanobis_threshold` on the context block,
    key ``fold_in(key, i)``).
    """
    n_max, d = X.shape
    dc, kmax = int(n_context), int(max_components)
    mask = jnp.arange(n_max) < n_demos
    X = jnp.where(mask[:, None], X, 0.0)
    prior = jnp.asarray(covariance_prior, X.dtype)
    init = Conkey19Model(
        means=jnp.zeros((kmax, d), X.dtype),
        covariances=jnp.broadcast_to(prior, (kmax, d, d)),
        counts=jnp.zeros(kmax, jnp.int32),
        thresholds=jnp.zeros(kmax, X.dtype),
        active=jnp.zeros(kmax, bool),
        labels=jnp.full(n_max, -1, jnp.int32),
    )

    def step(lib: Conkey19Model, i):
        x, valid = X[i], mask[i]
        chol = jnp.linalg.cholesky(lib.covariances[:, :dc, :dc])
        dist = context_mahalanobis(lib.means[:, :dc], chol, x[None, :dc])[0]
        dist = jnp.where(lib.active, dist, jnp.inf)
        best = jnp.argmin(dist)
        n_active = jnp.sum(lib.active)
        join = (dist[best] < lib.thresholds[best]) | (n_active >= kmax)
        k = jnp.where(join, best, n_active).astype(jnp.int32)
        labels = lib.labels.at[i].set(jnp.where(valid, k, -1))
        member = labels == k
        n_k = jnp.maximum(jnp.sum(member), 1)  # 0 only on padding rows, whose update is dropped
        wk = member.astype(X.dtype)
        mean = jnp.sum(X * wk[:, None], axis=0) / n_k
        centred = (X - mean) * wk[:, None]
        mle = centred.T @ centred / n_k
        delta = jnp.exp(-n_k.astype(X.dtype))
        cov = jnp.where(n_k == 1, prior, delta * prior + (1.0 - delta) * mle)
        cov = 0.5 * (cov + cov.T)
        tau = mahalanobis_threshold(
            jax.random.fold_in(key, i), mean[:dc], cov[:dc, :dc], n_samples, beta
        )
        new = Conkey19Model(
            means=lib.means.at[k].set(mean),
            covariances=lib.covariances.at[k].set(cov),
            counts=lib.counts.at[k].set(n_k.astype(jnp.int32)),
            thresholds=lib.thresholds.at[k].set(tau),
            active=lib.active.at[k].set(True),
            labels=labels,
        )
        return jax.tree.map(lambda a, b: jnp.where(valid, a, b), new, lib), None

    lib, _ = jax.lax.scan(step, init, jnp.arange(n_max))
    return lib


def conkey_distances(model: Conkey19Model, n_context: int, contexts: Array) -> Array:
    """Smallest Mahalanobis distance of each context (M, D_c) to an active component; (M,)."""
    dc = int(n_context)
    chol = jnp.linalg.cholesky(model.covariances[:, :dc, :dc])
    dist = context_mahalanobis(model.means[:, :dc], chol, contexts)
    return jnp.min(jnp.where(model.active[None, :], dist, jnp.inf), axis=1)


def conkey_predict(model: Conkey19Model, n_context: int, contexts: Array) -> Array:
    """Gaussian-mixture regression E[w | c] with uniform component weights; (M, D_w).

    r_k(c) ∝ N(c | mu_k^c, Sigma_k^cc) over active components (log space, logsumexp) and
    mu_k(c) = mu_k^w + Sigma_k^wc (Sigma_k^cc)^{-1} (c - mu_k^c) (Cholesky solves).
    """
    dc = int(n_context)
    cov = model.covariances
    s_cc, s_wc = cov[:, :dc, :dc], cov[:, dc:, :dc]
    chol = jnp.linalg.cholesky(s_cc)
    mu_c, mu_w = model.means[:, :dc], model.means[:, dc:]
    maha = context_mahalanobis(mu_c, chol, contexts) ** 2  # (M, K)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    log_r = jnp.where(model.active[None, :], -0.5 * (maha + logdet[None, :]), -jnp.inf)
    r = jnp.exp(log_r - logsumexp(log_r, axis=1, keepdims=True))  # (M, K)
    diff = contexts[None, :, :] - mu_c[:, None, :]  # (K, M, D_c)
    sol = jax.vmap(lambda ch, dk: cho_solve((ch, True), dk.T))(chol, diff)  # (K, D_c, M)
    means = mu_w[None] + jnp.einsum("kwc,kcm->mkw", s_wc, sol)  # (M, K, D_w)
    return jnp.einsum("mk,mkw->mw", r, means)


@dataclasses.dataclass(frozen=True)
class Conkey19(_ScoreArgmax):
    """The Conkey19 baseline (Conkey & Hermans, Humanoids 2019; docs/method.md, Sec. 9).

    A library of at most ``max_components`` = 22 joint Gaussians over ``[c, w]`` (enough for one
    component per demonstration of the paper's 2 + 20), grown incrementally (:func:`conkey_fit`)
    with covariance prior the BGMM's, thresholds from ``n_threshold_samples`` = 200 samples (as
    in Conkey & Hermans' public code) with outliers beyond ``beta`` = 3 standard deviations
    dropped, and uniform component weights. ``select`` picks the non-excluded candidate whose
    smallest context-space Mahalanobis distance to an active component is largest;
    ``select_in_box`` the same over ``n_box_samples`` = 2048 uniform contexts. ``predict`` is
    Gaussian-mixture conditioning on the context (:func:`conkey_predict`).
    """

    name: ClassVar[str] = "conkey19"
    n_context: int
    max_components: int = 22
    n_threshold_samples: int = 200
    beta: float = 3.0
    n_box_samples: int = 2048

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_count(
            max_components=self.max_components,
            n_threshold_samples=self.n_threshold_samples,
            n_box_samples=self.n_box_samples,
        )
        _check_positive(beta=self.beta)

    @_method_jit
    def _fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> Conkey19Model:
        """The library over the first ``n_demos`` rows of ``X`` (key: threshold samples)."""
        return conkey_fit(
            key,
            X,
            n_demos,
            covariance_prior,
            self.n_context,
            self.max_components,
            self.n_threshold_samples,
            self.beta,
        )

    def score(self, model: Conkey19Model, contexts: Array) -> Array:
        """Smallest Mahalanobis distance to an active component (M,) (the acquisition value)."""
        return conkey_distances(model, self.n_context, contexts)

    @_method_jit
    def _predict(self, model: Conkey19Model, contexts: Array) -> Array:
        """Gaussian-mixture regression E[w | c]; (M, D_w)."""
        return conkey_predict(model, self.n_context, contexts)
