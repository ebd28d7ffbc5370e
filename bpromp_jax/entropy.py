"""Entropy of the epistemic uncertainty: moment matching and pairwise-distance bounds.

The epistemic part of p(w | c) is approximated by a Gaussian mixture by moment matching
(paper Eq. 14, with the dof rule of :func:`bpromp_jax.predictive.moment_log_weights`):

    weight_k = pi_k(c),  mean_k = mu_k(c),
    Sigma~_k = dof'_k / (dof'_k - 2) * delta_k^2 / dof'_k * S_k = s_k(c) S_k,
    s_k(c)   = max(delta_k^2(c), DELTA_FLOOR) / (dof'_k - 2).

``DELTA_FLOOR`` (1e-12, a squared Mahalanobis distance) keeps log|Sigma~_k| finite exactly at a
component's context mean, where the epistemic covariance vanishes.

Its entropy is bounded with the pairwise-distance estimators of Kolchinsky & Tracey ("Estimating
Mixture Entropy with Pairwise Distances", Entropy 2017):

    H_D = sum_i w_i H(p_i) - sum_i w_i log sum_j w_j exp(-D(p_i, p_j)),
    H(p_i) = D_w / 2 (log 2 pi + 1) + 1/2 log|Sigma~_i|,

a lower bound with the Chernoff alpha-divergence ``D = C_alpha`` (paper Eq. 16; alpha = 1/2 is the
Bhattacharyya distance) and an upper bound with ``D = KL``. The constant is ``D_w`` (the weight
dimension), not ``K`` as printed in the paper's Eq. 15 (docs/method.md, Sec. 6): the argmax over
contexts is unchanged, the values differ.

Fast path. Every Sigma~_k(c) is a scalar s_k(c) times a fixed S_k, and mu_k(c) is affine in c. With
S_i = L_i L_i^T and the eigendecomposition L_i^{-1} S_j L_i^{-T} = U_ij diag(lambda_ij) U_ij^T,

    log|(1 - a) s_i S_i + a s_j S_j| = log|S_i| + sum_l log((1 - a) s_i + a s_j lambda_ijl),
    quadratic forms = sum_l z_l^2 / ((1 - a) s_i + a s_j lambda_ijl),  z = U_ij^T L_i^{-1} dmu,

and ``z_ij(c) = offset_ij + gain_ij c``. :class:`PairGeometry` holds lambda, offset and gain once
per fit, so a context costs O(K^2 D_w D_c) instead of K^2 Cholesky factorisations of D_w x D_w
matrices. :func:`gmm_entropy_bounds` is the plain version for arbitrary Gaussian mixtures
(used to test the fast path) and :func:`monte_carlo_entropy` the estimator that validates both.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from bpromp_jax import predictive
from bpromp_jax.predictive import DOF_MARGIN, Conditional, ConditionalModel

Array = jax.Array

DELTA_FLOOR = 1e-12  # floor on delta^2 in the epistemic scale (see module docstring)
BOUNDS = ("lower", "upper")


class EpistemicMixture(NamedTuple):
    """The moment-matched epistemic Gaussian mixture at one context (Eq. 14).

    Covariances are ``exp(log_scales)[k] * S_k`` with S_k from the :class:`ConditionalModel`.

    Attributes:
        log_weights: (K,) -inf for components left out by the dof rule.
        means: (K, D_w).
        log_scales: (K,) log s_k(c).
    """

    log_weights: Array
    means: Array
    log_scales: Array


class PairGeometry(NamedTuple):
    """Context-independent pairwise quantities of the shapes S_k (see the module docstring).

    Attributes:
        eigvals: (K, K, D_w) generalised eigenvalues lambda_ij of (S_j, S_i).
        offset: (K, K, D_w) z_ij at c = 0.
        gain: (K, K, D_w, D_c) dz_ij / dc.
        logdets: (K,) log|S_k|.
    """

    eigvals: Array
    offset: Array
    gain: Array
    logdets: Array


def epistemic_mixture(
    cond: Conditional, dof_margin: float = DOF_MARGIN, delta_floor: float = DELTA_FLOOR
) -> EpistemicMixture:
    """Eq. 14 at one context, with the dof rule and the delta floor."""
    log_w = predictive.moment_log_weights(cond, dof_margin)
    excess = jnp.where(cond.dofs - 2.0 > 0, cond.dofs - 2.0, 1.0)  # unused where log_w = -inf
    log_s = jnp.log(jnp.maximum(cond.mahalanobis, delta_floor)) - jnp.log(excess)
    return EpistemicMixture(log_w, cond.means, log_s)


@jax.jit
def pair_geometry(model: ConditionalModel) -> PairGeometry:
    """Precompute :class:`PairGeometry` (once per fitted model; O(K^2 D_w^3))."""
    chol = model.schur_chol  # (K, D, D)
    d = chol.shape[-1]
    eye = jnp.eye(d, dtype=chol.dtype)
    inv_chol = jax.vmap(lambda c: solve_triangular(c, eye, lower=True))(chol)  # L_i^{-1}

    def pair(i_inv, j_schur):
        m = i_inv @ j_schur @ i_inv.T
        lam, u = jnp.linalg.eigh(0.5 * (m + m.T))
        return lam, u.T @ i_inv  # transform T_ij = U^T L_i^{-1}

    lam, transform = jax.vmap(lambda ii: jax.vmap(lambda sj: pair(ii, sj))(model.schur))(inv_chol)
    # mu_k(c) = base_k + B_k c with base_k = m_k^w - B_k m_k^c.
    base = model.weight_means - jnp.einsum("kwc,kc->kw", model.regression, model.context_means)
    offset = jnp.einsum("ijab,ijb->ija", transform, base[:, None, :] - base[None, :, :])
    gain = jnp.einsum(
        "ijab,ijbc->ijac", transform, model.regression[:, None] - model.regression[None, :]
    )
    return PairGeometry(lam, offset, gain, model.schur_logdet)


def _pairwise_scaled(geom: PairGeometry, z: Array, log_s: Array, alpha: float):
    """Chernoff-alpha and KL divergences (K, K) for covariances s_k S_k and projected dmu z."""
    d = geom.eigvals.shape[-1]
    li, lj = log_s[:, None], log_s[None, :]
    # (1 - a) s_i + a s_j lambda = s_i t with t = (1 - a) + a r lambda, r = s_j / s_i: one log
    # and one division per eigenvalue. |log r| is clipped at 80 (float32 range); such pairs
    # are e^80 apart and their exp(-divergence) is 0 either way.
    r = jnp.exp(jnp.clip(lj - li, -80.0, 80.0))
    t = (1.0 - alpha) + alpha * r[..., None] * geom.eigvals
    quad = jnp.exp(-li) * jnp.sum(z**2 / t, axis=-1)
    ld_i, ld_j = geom.logdets[:, None], geom.logdets[None, :]
    log_mixed = ld_i + d * li + jnp.sum(jnp.log(t), axis=-1)  # log|(1-a) S~_i + a S~_j|
    chernoff = 0.5 * alpha * (1.0 - alpha) * quad + 0.5 * (
        log_mixed - (1.0 - alpha) * (d * li + ld_i) - alpha * (d * lj + ld_j)
    )
    # KL(p_i || p_j) = 1/2 [tr(Sj^-1 Si) + dmu^T Sj^-1 dmu - D + log|Sj|/|Si|], Sigma = s S.
    inv_lam = 1.0 / geom.eigvals
    trace = jnp.exp(li - lj) * jnp.sum(inv_lam, axis=-1)
    maha = jnp.exp(-lj) * jnp.sum(z**2 * inv_lam, axis=-1)
    kl = 0.5 * (trace + maha - d + d * (lj - li) + ld_j - ld_i)
    return chernoff, kl


def mixture_entropy_bound(log_weights: Array, entropies: Array, divergences: Array) -> Array:
    """Kolchinsky-Tracey estimator sum_i w_i H_i - sum_i w_i log sum_j w_j exp(-D_ij); ().

    Args:
        log_weights: (K,) (-inf allowed). entropies: (K,). divergences: (K, K).
    """
    used = jnp.isfinite(log_weights)
    w = jnp.where(used, jnp.exp(log_weights), 0.0)
    inner = logsumexp(
        jnp.where(used[None, :], log_weights[None, :] - divergences, -jnp.inf), axis=1
    )
    return jnp.sum(jnp.where(used, w * (entropies - inner), 0.0))


def _gaussian_entropy_scaled(log_s: Array, logdets: Array, d: int) -> Array:
    return 0.5 * d * (math.log(2.0 * math.pi) + 1.0) + 0.5 * (d * log_s + logdets)


def entropy_at(
    model: ConditionalModel,
    geom: PairGeometry,
    context: Array,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = DOF_MARGIN,
) -> Array:
    """The epistemic entropy bound at ONE context (D_c,); (). Differentiable in ``context``."""
    cond = predictive.condition(model, context)
    mix = epistemic_mixture(cond, dof_margin)
    z = geom.offset + jnp.einsum("ijac,c->ija", geom.gain, context)
    chernoff, kl = _pairwise_scaled(geom, z, mix.log_scales, alpha)
    entropies = _gaussian_entropy_scaled(mix.log_scales, geom.logdets, model.n_weights)
    return mixture_entropy_bound(mix.log_weights, entropies, chernoff if bound == "lower" else kl)


@functools.partial(jax.jit, static_argnames=("alpha", "bound", "dof_margin", "chunk_size"))
def epistemic_entropy(
    model: ConditionalModel,
    contexts: Array,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = DOF_MARGIN,
    geometry: PairGeometry | None = None,
    chunk_size: int | str | None = "auto",
) -> Array:
    """Bound on the entropy of the epistemic GMM for a batch of contexts (B, D_c); (B,).

    ``bound="lower"`` is the paper's H_lower (Eq. 15, correct constant); ``"upper"`` the KL
    bound. Pass ``geometry=pair_geometry(model)`` to reuse the per-fit precomputation.
    Contexts are processed ``chunk_size`` at a time (vmapped within a chunk) so that the
    (B, K, K, D_w) intermediates stay in cache; None vmaps over the whole batch; ``"auto"``
    is 64 on a CPU (measured fastest for 8,000 contexts, D_w = 120) and None on accelerators.
    """
    if bound not in BOUNDS:
        raise ValueError(f"bound must be one of {BOUNDS}, got {bound!r}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    geom = pair_geometry(model) if geometry is None else geometry
    contexts = jnp.asarray(contexts)

    def one(c):
        return entropy_at(model, geom, c, alpha, bound, dof_margin)

    if chunk_size == "auto":
        chunk_size = 64 if jax.default_backend() == "cpu" else None
    if chunk_size is None or contexts.shape[0] <= chunk_size:
        return jax.vmap(one)(contexts)
    return jax.lax.map(one, contexts, batch_size=chunk_size)


# ----------------------------------------------------------------------------------------------
# Plain Gaussian mixtures (reference path and validation)
# ----------------------------------------------------------------------------------------------


def _logdet(chol: Array) -> Array:
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)


def gaussian_entropy(cov: Array) -> Array:
    """Differential entropy of N(., cov) (..., D, D); (...)."""
    d = cov.shape[-1]
    return 0.5 * d * (math.log(2.0 * math.pi) + 1.0) + 0.5 * _logdet(jnp.linalg.cholesky(cov))


def chernoff_divergence(
    mean_i: Array, cov_i: Array, mean_j: Array, cov_j: Array, alpha: float = 0.5
) -> Array:
    """Chernoff alpha-divergence between two Gaussians (paper Eq. 16); ().

    ``mean_i``, ``mean_j`` are (D,), ``cov_i``, ``cov_j`` (D, D) positive definite.
    """
    mixed = (1.0 - alpha) * cov_i + alpha * cov_j
    chol = jnp.linalg.cholesky(mixed)
    z = solve_triangular(chol, mean_i - mean_j, lower=True)
    ld_i = _logdet(jnp.linalg.cholesky(cov_i))
    ld_j = _logdet(jnp.linalg.cholesky(cov_j))
    return 0.5 * alpha * (1.0 - alpha) * jnp.sum(z**2) + 0.5 * (
        _logdet(chol) - (1.0 - alpha) * ld_i - alpha * ld_j
    )


def kl_divergence(mean_i: Array, cov_i: Array, mean_j: Array, cov_j: Array) -> Array:
    """KL(N_i || N_j) of means (D,) and covariances (D, D); ()."""
    d = mean_i.shape[-1]
    chol_j = jnp.linalg.cholesky(cov_j)
    a = solve_triangular(chol_j, jnp.linalg.cholesky(cov_i), lower=True)
    z = solve_triangular(chol_j, mean_j - mean_i, lower=True)
    return 0.5 * (
        jnp.sum(a**2) + jnp.sum(z**2) - d + _logdet(chol_j) - _logdet(jnp.linalg.cholesky(cov_i))
    )


@functools.partial(jax.jit, static_argnames=("alpha",))
def gmm_entropy_bounds(
    weights: Array, means: Array, covs: Array, alpha: float = 0.5
) -> tuple[Array, Array]:
    """(lower, upper) entropy bounds of a Gaussian mixture (K,), (K, D), (K, D, D)."""
    log_w = jnp.where(weights > 0, jnp.log(jnp.where(weights > 0, weights, 1.0)), -jnp.inf)
    h = gaussian_entropy(covs)

    def pairwise(fn):
        return jax.vmap(lambda mi, ci: jax.vmap(lambda mj, cj: fn(mi, ci, mj, cj))(means, covs))(
            means, covs
        )

    cher = pairwise(lambda a, b, c, d: chernoff_divergence(a, b, c, d, alpha))
    kl = pairwise(kl_divergence)
    return mixture_entropy_bound(log_w, h, cher), mixture_entropy_bound(log_w, h, kl)


@functools.partial(jax.jit, static_argnames=("n_samples",))
def monte_carlo_entropy(
    key: Array, weights: Array, means: Array, covs: Array, n_samples: int
) -> tuple[Array, Array]:
    """Monte Carlo estimate of a Gaussian mixture's entropy and its standard error.

    Used only to validate the bounds: ``-mean(log p(x))`` over ``n_samples`` draws.
    """
    k_lab, k_norm = jax.random.split(key)
    log_w = jnp.where(weights > 0, jnp.log(jnp.where(weights > 0, weights, 1.0)), -jnp.inf)
    labels = jax.random.categorical(k_lab, log_w, shape=(n_samples,))
    chol = jnp.linalg.cholesky(covs)
    z = jax.random.normal(k_norm, (n_samples, means.shape[-1]), means.dtype)
    x = means[labels] + jnp.einsum("nij,nj->ni", chol[labels], z)
    d = means.shape[-1]

    def log_comp(xi):
        y = jax.vmap(lambda c, m: solve_triangular(c, xi - m, lower=True))(chol, means)
        return -0.5 * (d * math.log(2 * math.pi) + jnp.sum(y**2, -1)) - 0.5 * _logdet(chol)

    log_p = jax.vmap(lambda xi: logsumexp(log_w + log_comp(xi)))(x)
    return -jnp.mean(log_p), jnp.std(log_p) / jnp.sqrt(n_samples)


@functools.partial(jax.jit, static_argnames=("dof_margin",))
def epistemic_gaussians(
    model: ConditionalModel, cond: Conditional, dof_margin: float = DOF_MARGIN
) -> tuple[Array, Array, Array]:
    """The epistemic GMM at ONE context as plain arrays: weights (K,), means, covs (K, D, D)."""
    mix = epistemic_mixture(cond, dof_margin)
    covs = jnp.exp(mix.log_scales)[:, None, None] * model.schur
    return jnp.exp(mix.log_weights), mix.means, covs
