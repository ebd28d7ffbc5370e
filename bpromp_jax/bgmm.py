"""Variational Bayesian Gaussian mixture: the pure-JAX functional core.

This module implements, formula for formula, the coordinate-ascent variational inference of
scikit-learn's ``BayesianGaussianMixture`` (scikit-learn 1.9, ``_bayesian_mixture.py``; Bishop,
PRML Sec. 10.2; Blei & Jordan 2006 for the truncated Dirichlet process). Everything is a
pure function over immutable pytrees and passes through ``jax.jit`` and ``jax.vmap``:

* :class:`BGMMConfig` -- the static (hashable) choices: covariance type, weight prior, iterations.
* :class:`BGMMPriors` -- the prior hyper-parameters (a pytree of arrays).
* :class:`BGMMState` -- the variational posterior (a pytree of arrays).
* :func:`fit` -- ``n_init`` initialisations (vmapped) and the VB iteration inside one
  ``lax.while_loop`` with scikit-learn's tolerance test, so one compiled call does a whole fit.

Static shapes. Every function takes ``sample_mask`` ``(N,)`` and ``component_mask`` ``(K,)``.
Masked rows and components have no effect: the result equals a fit on the unmasked rows with the
unmasked components (in the same order). Masked rows may hold anything, NaN included. This lets
ONE compiled function serve every dataset size of an active-learning run (N = 2..N_max,
K = min(5, N - 1)). The random initialisations draw per-row and per-component random numbers with
``jax.random.fold_in``, so with trailing padding a padded fit and the unpadded fit see the same
random numbers: they agree for every ``init_params``, not only from given responsibilities.

Numerics. Responsibilities are computed in log space; precisions are handled through Cholesky
factors (``precisions_cholesky``, as scikit-learn stores them) and log-determinants; component
counts get scikit-learn's ``10 * eps`` (eps of the data's dtype). The module never changes
``jax_enable_x64``: float64 needs the caller to enable it.

Shapes: N samples, d features, K components. Covariance-like arrays have the shape scikit-learn
uses: ``full`` (K, d, d), ``tied`` (d, d), ``diag`` (K, d), ``spherical`` (K,).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import betaln, digamma, gammaln, logsumexp

from bpromp_jax.kmeans import initial_responsibilities

Array = jax.Array

COVARIANCE_TYPES = ("full", "tied", "diag", "spherical")
WEIGHT_PRIOR_TYPES = ("dirichlet_process", "dirichlet_distribution")
INIT_PARAMS = ("kmeans", "k-means++", "random", "random_from_data")


@dataclasses.dataclass(frozen=True)
class BGMMConfig:
    """Static settings of a fit (hashable: pass as a static argument to ``jit``).

    Attributes mirror scikit-learn's constructor arguments of the same names.
    """

    covariance_type: str = "full"
    weight_concentration_prior_type: str = "dirichlet_process"
    tol: float = 1e-3
    max_iter: int = 100
    n_init: int = 1
    init_params: str = "kmeans"
    kmeans_max_iter: int = 300  # scikit-learn KMeans defaults
    kmeans_tol: float = 1e-4

    def __post_init__(self):
        if self.covariance_type not in COVARIANCE_TYPES:
            raise ValueError(
                f"covariance_type must be one of {COVARIANCE_TYPES}, got {self.covariance_type!r}"
            )
        if self.weight_concentration_prior_type not in WEIGHT_PRIOR_TYPES:
            raise ValueError(
                "weight_concentration_prior_type must be one of "
                f"{WEIGHT_PRIOR_TYPES}, got {self.weight_concentration_prior_type!r}"
            )
        if self.init_params not in INIT_PARAMS:
            raise ValueError(f"init_params must be one of {INIT_PARAMS}, got {self.init_params!r}")
        if int(self.max_iter) < 0 or int(self.n_init) < 1:
            raise ValueError("max_iter must be >= 0 and n_init >= 1")
        if not self.tol >= 0:
            raise ValueError(f"tol must be >= 0, got {self.tol}")


class BGMMPriors(NamedTuple):
    """Prior hyper-parameters (scikit-learn's ``*_prior_`` attributes).

    Attributes:
        weight_concentration: () gamma, Dirichlet (process) concentration.
        mean_precision: () beta_0.
        mean: (d,) m_0.
        degrees_of_freedom: () nu_0, must exceed d - 1.
        covariance: W_0^{-1}; (d, d) for full/tied, (d,) for diag, () for spherical.
        reg_covar: () added to the diagonal of the empirical covariances.
    """

    weight_concentration: Array
    mean_precision: Array
    mean: Array
    degrees_of_freedom: Array
    covariance: Array
    reg_covar: Array


class BGMMState(NamedTuple):
    """Variational posterior q(pi) q(mu, Lambda) (scikit-learn's fitted parameters).

    Attributes:
        weight_concentration_a: (K,) Dirichlet process: first Beta parameters (1 + N_k);
            Dirichlet distribution: the concentrations alpha_k.
        weight_concentration_b: (K,) Dirichlet process: second Beta parameters; zeros for the
            Dirichlet distribution.
        mean_precision: (K,) beta_k.
        means: (K, d) m_k.
        degrees_of_freedom: (K,) nu_k (all equal for ``tied``).
        covariances: W_k^{-1} / nu_k (scikit-learn's ``covariances_``), shape by covariance type.
        precisions_cholesky: Cholesky factors of the precisions ``covariances^{-1}``.
        component_mask: (K,) bool, the components in use.
    """

    weight_concentration_a: Array
    weight_concentration_b: Array
    mean_precision: Array
    means: Array
    degrees_of_freedom: Array
    covariances: Array
    precisions_cholesky: Array
    component_mask: Array


class FitResult(NamedTuple):
    """The outcome of :func:`fit`.

    Attributes:
        state: the best initialisation's :class:`BGMMState`.
        lower_bound: () its final evidence lower bound (scikit-learn's ``lower_bound_``).
        n_iter: () iterations it ran.
        converged: () bool.
        lower_bounds: (max_iter,) the lower bound after each iteration, NaN past ``n_iter``.
    """

    state: BGMMState
    lower_bound: Array
    n_iter: Array
    converged: Array
    lower_bounds: Array


# ----------------------------------------------------------------------------------------------
# Masks and priors
# ----------------------------------------------------------------------------------------------


def default_masks(n_samples: int, n_components: int) -> tuple[Array, Array]:
    """All-true masks ``(N,)`` and ``(K,)``."""
    return jnp.ones(n_samples, dtype=bool), jnp.ones(n_components, dtype=bool)


def _clean(X: Array, sample_mask: Array) -> Array:
    # Padding rows may hold NaN: zero them so that 0 * NaN never reaches a reduction.
    return jnp.where(sample_mask[:, None], X, 0.0)


def default_priors(
    X: Array,
    sample_mask: Array | None = None,
    component_mask: Array | None = None,
    covariance_type: str = "full",
    *,
    weight_concentration_prior: float | Array | None = None,
    mean_precision_prior: float | Array | None = None,
    mean_prior: Array | None = None,
    degrees_of_freedom_prior: float | Array | None = None,
    covariance_prior: Array | float | None = None,
    reg_covar: float = 1e-6,
) -> BGMMPriors:
    """scikit-learn's priors, with its data-dependent defaults computed on the unmasked rows.

    ``None`` selects scikit-learn's default: ``1 / K`` (K = unmasked components), ``1``, the data
    mean, ``d``, and the data covariance (``np.cov``, ddof = 1; its diagonal for ``diag``, the
    mean of the diagonal for ``spherical``). Traceable: usable inside ``jit``.

    Args:
        X: (N, d) data.
        sample_mask: (N,) rows in use (default all).
        component_mask: (K,) components in use; only its count matters here.
    """
    X = jnp.asarray(X)
    n, d = X.shape
    dtype = X.dtype
    if sample_mask is None:
        sample_mask = jnp.ones(n, dtype=bool)
    X = _clean(X, sample_mask)
    w = sample_mask.astype(dtype)
    n_eff = jnp.sum(w)
    data_mean = jnp.sum(X * w[:, None], axis=0) / n_eff
    centred = (X - data_mean) * w[:, None]
    data_cov = centred.T @ centred / (n_eff - 1.0)

    if weight_concentration_prior is None:
        if component_mask is None:
            raise ValueError("component_mask is needed for the default weight_concentration_prior")
        weight_concentration_prior = 1.0 / jnp.sum(component_mask)
    if mean_precision_prior is None:
        mean_precision_prior = 1.0
    mean = data_mean if mean_prior is None else jnp.asarray(mean_prior, dtype)
    if degrees_of_freedom_prior is None:
        degrees_of_freedom_prior = float(d)
    if covariance_prior is None:
        covariance_prior = {
            "full": data_cov,
            "tied": data_cov,
            "diag": jnp.diag(data_cov),
            "spherical": jnp.mean(jnp.diag(data_cov)),
        }[covariance_type]
    return BGMMPriors(
        weight_concentration=jnp.asarray(weight_concentration_prior, dtype),
        mean_precision=jnp.asarray(mean_precision_prior, dtype),
        mean=mean,
        degrees_of_freedom=jnp.asarray(degrees_of_freedom_prior, dtype),
        covariance=jnp.asarray(covariance_prior, dtype),
        reg_covar=jnp.asarray(reg_covar, dtype),
    )


# ----------------------------------------------------------------------------------------------
# Gaussian statistics and precisions
# ----------------------------------------------------------------------------------------------


def _count_eps(dtype) -> Array:
    return 10.0 * jnp.finfo(dtype).eps  # scikit-learn's guard against empty components


def estimate_gaussian_parameters(
    X: Array, resp: Array, reg_covar: Array, covariance_type: str, component_mask: Array
) -> tuple[Array, Array, Array]:
    """Responsibility-weighted counts, means and covariances (PRML 10.51-10.53).

    Args:
        X: (N, d) data, zero on masked rows.
        resp: (N, K) responsibilities, zero on masked rows and components.
        reg_covar: () diagonal regulariser.
    Returns:
        nk (K,), xk (K, d), sk (covariance-type shape).
    """
    nk = jnp.sum(resp, axis=0) + _count_eps(X.dtype)
    xk = (resp.T @ X) / nk[:, None]
    d = X.shape[1]
    if covariance_type == "full":
        diff = X[None, :, :] - xk[:, None, :]  # (K, N, d)
        sk = jnp.einsum("nk,kni,knj->kij", resp, diff, diff) / nk[:, None, None]
        sk = sk + reg_covar * jnp.eye(d, dtype=X.dtype)
    elif covariance_type == "tied":
        nk_in = jnp.where(component_mask, nk, 0.0)
        sk = X.T @ X - (nk_in * xk.T) @ xk
        sk = sk / jnp.sum(nk_in) + reg_covar * jnp.eye(d, dtype=X.dtype)
    else:
        avg_x2 = (resp.T @ (X * X)) / nk[:, None]
        sk = avg_x2 - xk**2 + reg_covar
        if covariance_type == "spherical":
            sk = jnp.mean(sk, axis=1)
    return nk, xk, sk


def precision_cholesky(covariances: Array, covariance_type: str) -> Array:
    """Cholesky factors of the precisions: ``P`` with ``P P^T = covariance^{-1}``.

    For full/tied, ``P = (chol(covariance)^{-1})^T`` (upper triangular), as scikit-learn stores it.
    A non-positive-definite covariance yields NaN (the estimator turns that into an error).
    """
    if covariance_type in ("full", "tied"):
        d = covariances.shape[-1]
        chol = jnp.linalg.cholesky(covariances)
        eye = jnp.broadcast_to(jnp.eye(d, dtype=covariances.dtype), chol.shape)
        inv = solve_triangular(chol, eye, lower=True)
        return jnp.swapaxes(inv, -1, -2)
    return jnp.where(covariances > 0, 1.0 / jnp.sqrt(jnp.abs(covariances)), jnp.nan)


def log_det_cholesky(precisions_chol: Array, covariance_type: str, n_features: int) -> Array:
    """log det of the Cholesky factor (half the log det of the precision); (K,) or ()."""
    if covariance_type in ("full", "tied"):
        return jnp.sum(jnp.log(jnp.diagonal(precisions_chol, axis1=-2, axis2=-1)), axis=-1)
    if covariance_type == "diag":
        return jnp.sum(jnp.log(precisions_chol), axis=1)
    return n_features * jnp.log(precisions_chol)


def estimate_log_gaussian_prob(
    X: Array, means: Array, precisions_chol: Array, covariance_type: str
) -> Array:
    """log N(x_n | mu_k, Lambda_k^{-1}) for all n, k; (N, K)."""
    n_features = X.shape[1]
    log_det = log_det_cholesky(precisions_chol, covariance_type, n_features)
    if covariance_type == "full":
        y = jnp.einsum("ni,kij->nkj", X, precisions_chol) - jnp.einsum(
            "ki,kij->kj", means, precisions_chol
        )
        maha = jnp.sum(y**2, axis=-1)
    elif covariance_type == "tied":
        y = (X @ precisions_chol)[:, None, :] - (means @ precisions_chol)[None, :, :]
        maha = jnp.sum(y**2, axis=-1)
    elif covariance_type == "diag":
        prec = precisions_chol**2
        maha = (
            jnp.sum(means**2 * prec, axis=1)[None, :]
            - 2.0 * (X @ (means * prec).T)
            + (X**2) @ prec.T
        )
    else:
        prec = precisions_chol**2
        maha = (
            jnp.sum(means**2, axis=1)[None, :] * prec[None, :]
            - 2.0 * (X @ means.T) * prec[None, :]
            + jnp.sum(X**2, axis=1)[:, None] * prec[None, :]
        )
    return -0.5 * (n_features * math.log(2.0 * math.pi) + maha) + log_det


# ----------------------------------------------------------------------------------------------
# M step (PRML 10.58-10.63; Blei & Jordan for the stick-breaking weights)
# ----------------------------------------------------------------------------------------------


def _estimate_weights(nk: Array, priors: BGMMPriors, component_mask: Array, weight_type: str):
    nk_in = jnp.where(component_mask, nk, 0.0)
    if weight_type == "dirichlet_process":
        # b_k = gamma + sum_{j > k} N_j, summed from the end exactly as scikit-learn does.
        tail = jnp.concatenate([jnp.cumsum(nk_in[::-1])[-2::-1], jnp.zeros(1, nk.dtype)])
        return 1.0 + nk, priors.weight_concentration + tail
    return priors.weight_concentration + nk, jnp.zeros_like(nk)


def _estimate_wishart(
    nk: Array,
    xk: Array,
    sk: Array,
    mean_precision: Array,
    priors: BGMMPriors,
    component_mask: Array,
    covariance_type: str,
) -> tuple[Array, Array]:
    """Degrees of freedom and covariances ``W_k^{-1} / nu_k`` (PRML 10.62-10.63)."""
    diff = xk - priors.mean
    beta0 = priors.mean_precision
    if covariance_type == "full":
        dof = priors.degrees_of_freedom + nk
        cov = (
            priors.covariance
            + nk[:, None, None] * sk
            + (nk * beta0 / mean_precision)[:, None, None] * (diff[:, :, None] * diff[:, None, :])
        )
        return dof, cov / dof[:, None, None]
    if covariance_type == "tied":
        n_comp = jnp.sum(component_mask)
        nk_in = jnp.where(component_mask, nk, 0.0)
        dof_scalar = priors.degrees_of_freedom + jnp.sum(nk_in) / n_comp
        weighted = (nk_in / mean_precision)[:, None] * diff
        cov = (
            priors.covariance + sk * jnp.sum(nk_in) / n_comp + beta0 / n_comp * (weighted.T @ diff)
        )
        return jnp.full_like(nk, dof_scalar), cov / dof_scalar
    dof = priors.degrees_of_freedom + nk
    if covariance_type == "diag":
        cov = priors.covariance + nk[:, None] * (sk + (beta0 / mean_precision)[:, None] * diff**2)
        return dof, cov / dof[:, None]
    cov = priors.covariance + nk * (sk + beta0 / mean_precision * jnp.mean(diff**2, axis=1))
    return dof, cov / dof


def m_step(
    X: Array, resp: Array, priors: BGMMPriors, component_mask: Array, config: BGMMConfig
) -> BGMMState:
    """Variational M step from responsibilities ``resp`` (N, K), zero on masked rows/components.

    Also scikit-learn's ``_initialize`` (the first M step from the initial responsibilities).
    """
    resp = jnp.where(component_mask[None, :], resp, 0.0)
    nk, xk, sk = estimate_gaussian_parameters(
        X, resp, priors.reg_covar, config.covariance_type, component_mask
    )
    conc_a, conc_b = _estimate_weights(
        nk, priors, component_mask, config.weight_concentration_prior_type
    )
    mean_precision = priors.mean_precision + nk  # PRML 10.60
    means = (priors.mean_precision * priors.mean + nk[:, None] * xk) / mean_precision[:, None]
    dof, cov = _estimate_wishart(
        nk, xk, sk, mean_precision, priors, component_mask, config.covariance_type
    )
    return BGMMState(
        weight_concentration_a=conc_a,
        weight_concentration_b=conc_b,
        mean_precision=mean_precision,
        means=means,
        degrees_of_freedom=dof,
        covariances=cov,
        precisions_cholesky=precision_cholesky(cov, config.covariance_type),
        component_mask=component_mask,
    )


# ----------------------------------------------------------------------------------------------
# E step and the lower bound
# ----------------------------------------------------------------------------------------------


def estimate_log_weights(state: BGMMState, config: BGMMConfig) -> Array:
    """E[log pi_k] under q(pi); (K,), -inf on masked components (PRML 10.66; Blei & Jordan)."""
    a, b, mask = state.weight_concentration_a, state.weight_concentration_b, state.component_mask
    if config.weight_concentration_prior_type == "dirichlet_process":
        dg_sum = digamma(a + b)
        steps = jnp.where(mask, digamma(b) - dg_sum, 0.0)
        prev = jnp.concatenate([jnp.zeros(1, a.dtype), jnp.cumsum(steps)[:-1]])
        log_w = digamma(a) - dg_sum + prev
    else:
        log_w = digamma(a) - digamma(jnp.sum(jnp.where(mask, a, 0.0)))
    return jnp.where(mask, log_w, -jnp.inf)


def estimate_log_prob(X: Array, state: BGMMState, config: BGMMConfig) -> Array:
    """E[log N(x_n | mu_k, Lambda_k)] under q (PRML 10.64-10.65); (N, K)."""
    d = X.shape[1]
    log_gauss = estimate_log_gaussian_prob(
        X, state.means, state.precisions_cholesky, config.covariance_type
    ) - 0.5 * d * jnp.log(state.degrees_of_freedom)
    i = jnp.arange(d, dtype=X.dtype)
    log_lambda = d * math.log(2.0) + jnp.sum(
        digamma(0.5 * (state.degrees_of_freedom[None, :] - i[:, None])), axis=0
    )
    return log_gauss + 0.5 * (log_lambda - d / state.mean_precision)


def estimate_weighted_log_prob(X: Array, state: BGMMState, config: BGMMConfig) -> Array:
    """log rho_nk = E[log pi_k] + E[log N(x_n | mu_k, Lambda_k)]; (N, K), -inf on masked k."""
    return estimate_log_prob(X, state, config) + estimate_log_weights(state, config)[None, :]


def e_step(
    X: Array, state: BGMMState, sample_mask: Array, config: BGMMConfig
) -> tuple[Array, Array]:
    """Log responsibilities (PRML 10.49) in log space.

    Returns:
        mean log normaliser over unmasked rows (), and log_resp (N, K): -inf on masked
        components; masked rows are zeroed when turned into responsibilities.
    """
    weighted = estimate_weighted_log_prob(X, state, config)
    log_norm = logsumexp(weighted, axis=1)
    log_resp = weighted - log_norm[:, None]
    w = sample_mask.astype(X.dtype)
    return jnp.sum(jnp.where(sample_mask, log_norm, 0.0)) / jnp.sum(w), log_resp


def responsibilities(log_resp: Array, sample_mask: Array) -> Array:
    """exp(log_resp), zero on masked rows; (N, K)."""
    return jnp.where(sample_mask[:, None], jnp.exp(log_resp), 0.0)


def _log_wishart_norm(dof: Array, log_det_precisions_chol: Array, n_features: int) -> Array:
    i = jnp.arange(n_features, dtype=dof.dtype)
    return -(
        dof * log_det_precisions_chol
        + dof * n_features * 0.5 * math.log(2.0)
        + jnp.sum(gammaln(0.5 * (dof[..., None] - i)), axis=-1)
    )


def lower_bound(state: BGMMState, log_resp: Array, sample_mask: Array, config: BGMMConfig) -> Array:
    """scikit-learn's evidence lower bound (up to its constant), ``lower_bound_``; ().

    Bishop PRML 10.70-10.71, with the terms constant in the parameters dropped as scikit-learn
    does; masked rows and components contribute nothing.
    """
    mask = state.component_mask
    d = state.means.shape[1]
    dof = (
        state.degrees_of_freedom[0]
        if config.covariance_type == "tied"
        else state.degrees_of_freedom
    )
    log_det = log_det_cholesky(state.precisions_cholesky, config.covariance_type, d)
    log_det = log_det - 0.5 * d * jnp.log(dof)
    if config.covariance_type == "tied":
        log_wishart = jnp.sum(mask) * _log_wishart_norm(dof, log_det, d)
    else:
        log_wishart = jnp.sum(
            jnp.where(mask, _log_wishart_norm(state.degrees_of_freedom, log_det, d), 0.0)
        )
    a, b = state.weight_concentration_a, state.weight_concentration_b
    if config.weight_concentration_prior_type == "dirichlet_process":
        log_norm_weight = -jnp.sum(jnp.where(mask, betaln(a, jnp.where(mask, b, 1.0)), 0.0))
    else:
        a_in = jnp.where(mask, a, 1.0)
        log_norm_weight = gammaln(jnp.sum(jnp.where(mask, a, 0.0))) - jnp.sum(
            jnp.where(mask, gammaln(a_in), 0.0)
        )
    resp = responsibilities(log_resp, sample_mask)
    valid = sample_mask[:, None] & mask[None, :]
    neg_entropy = jnp.sum(jnp.where(valid & (resp > 0), resp * log_resp, 0.0))
    return (
        -neg_entropy
        - log_wishart
        - log_norm_weight
        - 0.5 * d * jnp.sum(jnp.where(mask, jnp.log(state.mean_precision), 0.0))
    )


def _log_wishart_b(log_det_w: Array, dof: Array, n_features: int) -> Array:
    """log B(W, nu) of the Wishart normaliser (PRML B.79) from log|W|; same shape as ``dof``."""
    i = jnp.arange(n_features, dtype=dof.dtype)
    log_gamma_d = 0.25 * n_features * (n_features - 1) * math.log(math.pi) + jnp.sum(
        gammaln(0.5 * (dof[..., None] - i)), axis=-1
    )  # log Gamma_d(nu / 2)
    return -0.5 * dof * log_det_w - 0.5 * dof * n_features * math.log(2.0) - log_gamma_d


def _neg_kl_weights(state: BGMMState, priors: BGMMPriors, config: BGMMConfig) -> Array:
    """E[log p(pi)] - E[log q(pi)] over the unmasked components (PRML 10.73, 10.76; for the
    Dirichlet process, the stick-breaking Betas Beta(1, gamma) -> Beta(a_k, b_k)); ()."""
    a, b, mask = state.weight_concentration_a, state.weight_concentration_b, state.component_mask
    g0 = priors.weight_concentration
    if config.weight_concentration_prior_type == "dirichlet_process":
        b_in = jnp.where(mask, b, 1.0)
        dg_sum = digamma(a + b_in)
        e_log_v, e_log_1mv = digamma(a) - dg_sum, digamma(b_in) - dg_sum
        log_p = jnp.log(g0) + (g0 - 1.0) * e_log_1mv  # log Beta(v | 1, gamma)
        log_q = -betaln(a, b_in) + (a - 1.0) * e_log_v + (b_in - 1.0) * e_log_1mv
        return jnp.sum(jnp.where(mask, log_p - log_q, 0.0))
    k = jnp.sum(mask).astype(a.dtype)
    a_in = jnp.where(mask, a, 1.0)
    e_log_pi = jnp.where(mask, digamma(a_in) - digamma(jnp.sum(jnp.where(mask, a, 0.0))), 0.0)
    log_p = gammaln(k * g0) - k * gammaln(g0) + (g0 - 1.0) * jnp.sum(e_log_pi)
    log_q = (
        gammaln(jnp.sum(jnp.where(mask, a, 0.0)))
        - jnp.sum(jnp.where(mask, gammaln(a_in), 0.0))
        + jnp.sum((a_in - 1.0) * e_log_pi)
    )
    return log_p - log_q


def _neg_kl_normal_wishart(state: BGMMState, priors: BGMMPriors) -> Array:
    """E[log p(mu, Lambda)] - E[log q(mu, Lambda)] per component (PRML 10.74, 10.77, B.79-B.82),
    full covariances; (K,), 0 on masked components.

    With W_k = P_k P_k^T / nu_k (P the stored precision Cholesky factor):
    d/2 log(beta_0 / beta_k) + d/2 - d beta_0 / (2 beta_k) - beta_0 nu_k/2 |m_k - m_0|^2_{W_k}
    + log B(W_0, nu_0) - log B(W_k, nu_k) + (nu_0 - nu_k)/2 E[log|Lambda_k|]
    - nu_k/2 tr(W_0^{-1} W_k) + nu_k d/2.
    """
    mask = state.component_mask
    d = state.means.shape[1]
    dtype = state.means.dtype
    nu, beta, p_chol = state.degrees_of_freedom, state.mean_precision, state.precisions_cholesky
    nu = jnp.where(mask, nu, float(d))  # masked slots: harmless values, dropped below
    beta = jnp.where(mask, beta, 1.0)
    p_chol = jnp.where(mask[:, None, None], p_chol, jnp.eye(d, dtype=dtype))
    beta0, nu0, m0 = priors.mean_precision, priors.degrees_of_freedom, priors.mean
    log_det_w = 2.0 * log_det_cholesky(p_chol, "full", d) - d * jnp.log(nu)  # log|W_k|
    i = jnp.arange(d, dtype=dtype)
    e_log_lambda = (
        jnp.sum(digamma(0.5 * (nu[:, None] - i)), axis=1) + d * math.log(2.0) + log_det_w
    )  # PRML 10.65
    chol0 = jnp.linalg.cholesky(priors.covariance)  # W_0^{-1} = chol0 chol0^T
    log_det_w0 = -2.0 * jnp.sum(jnp.log(jnp.diagonal(chol0)))
    y = jnp.einsum("ki,kij->kj", jnp.where(mask[:, None], state.means - m0, 0.0), p_chol)
    maha0 = jnp.sum(y**2, axis=1)  # nu_k (m_k - m_0)^T W_k (m_k - m_0)
    trace = jnp.sum(jnp.einsum("ij,kjl->kil", chol0.T, p_chol) ** 2, axis=(1, 2)) / nu
    kl = (
        0.5 * d * (jnp.log(beta0) - jnp.log(beta) + 1.0 - beta0 / beta)
        - 0.5 * beta0 * maha0
        + _log_wishart_b(log_det_w0, nu0, d)
        - _log_wishart_b(log_det_w, nu, d)
        + 0.5 * (nu0 - nu) * e_log_lambda
        - 0.5 * nu * trace
        + 0.5 * nu * d
    )
    return jnp.where(mask, kl, 0.0)


def full_lower_bound(
    X: Array,
    state: BGMMState,
    priors: BGMMPriors,
    log_resp: Array,
    sample_mask: Array,
    config: BGMMConfig,
) -> Array:
    """The complete evidence lower bound L(q) of q(Z) q(pi) q(mu, Lambda), every term kept; ().

    PRML 10.70: E[log p(X | Z, mu, Lambda)] + E[log p(Z | pi)] + E[log p(pi)]
    + E[log p(mu, Lambda)] - E[log q(Z)] - E[log q(pi)] - E[log q(mu, Lambda)], with
    q(Z) = exp(log_resp) and q(pi) q(mu, Lambda) = ``state`` (any pair, not only an M step's).
    Unlike :func:`lower_bound` (scikit-learn's bound, constants dropped) it keeps the terms
    that depend on the priors only (beta_0, W_0, nu_0, the weight concentration), so bounds of
    fits under different priors compare: it is <= log p(X), with equality when q is the exact
    posterior (K = 1, Dirichlet distribution). Full covariances only. ``reg_covar`` enters
    only through ``state``: the data terms use the raw rows.

    Args:
        X: (N, d) data; masked rows may hold anything.
        state: the variational posterior; priors: the priors it was fitted under.
        log_resp: (N, K) log q(z_n = k) (e.g. :func:`e_step` of ``state``).
        sample_mask: (N,) bool.
    """
    if config.covariance_type != "full":
        raise ValueError(
            f"full_lower_bound needs covariance_type='full', got {config.covariance_type!r}"
        )
    X = _clean(X, sample_mask)
    valid = sample_mask[:, None] & state.component_mask[None, :]
    resp = jnp.where(valid, jnp.exp(jnp.where(valid, log_resp, 0.0)), 0.0)
    # E[log p(x_n | z_n, mu, Lambda)] + E[log p(z_n | pi)] (PRML 10.71-10.72, 10.64-10.66)
    weighted = jnp.where(valid, estimate_weighted_log_prob(X, state, config), 0.0)
    expected_log_joint = jnp.sum(resp * weighted)
    entropy_z = -jnp.sum(jnp.where(valid & (resp > 0), resp * log_resp, 0.0))  # PRML 10.75
    return (
        expected_log_joint
        + entropy_z
        + _neg_kl_weights(state, priors, config)
        + jnp.sum(_neg_kl_normal_wishart(state, priors))
    )


# ----------------------------------------------------------------------------------------------
# The VB iteration
# ----------------------------------------------------------------------------------------------


def iterate(
    X: Array,
    state: BGMMState,
    priors: BGMMPriors,
    sample_mask: Array,
    config: BGMMConfig,
    initial_lower_bound: Array | float = -jnp.inf,
) -> FitResult:
    """Run VB iterations from ``state`` until |change of lower bound| < tol or max_iter.

    scikit-learn's loop: E step, M step, lower bound, stop when the change is below ``tol``.
    ``initial_lower_bound`` is -inf for a new fit and the previous bound for a warm start.
    """
    X = _clean(X, sample_mask)
    dtype = X.dtype
    max_iter = int(config.max_iter)
    history0 = jnp.full((max(max_iter, 1),), jnp.nan, dtype)

    def cond(carry):
        _, _, n_iter, converged, _ = carry
        return (n_iter < max_iter) & ~converged

    def body(carry):
        state, lb, n_iter, _, history = carry
        _, log_resp = e_step(X, state, sample_mask, config)
        state = m_step(
            X, responsibilities(log_resp, sample_mask), priors, state.component_mask, config
        )
        new_lb = lower_bound(state, log_resp, sample_mask, config)
        history = history.at[n_iter].set(new_lb)
        return state, new_lb, n_iter + 1, jnp.abs(new_lb - lb) < config.tol, history

    carry0 = (
        state,
        jnp.asarray(initial_lower_bound, dtype),
        jnp.asarray(0, jnp.int32),
        jnp.asarray(False),
        history0,
    )
    state, lb, n_iter, converged, history = lax.while_loop(cond, body, carry0)
    if max_iter == 0:
        lb = jnp.asarray(-jnp.inf, dtype)
    return FitResult(state, lb, n_iter, converged, history[:max_iter])


def fit_from_responsibilities(
    X: Array,
    resp: Array,
    priors: BGMMPriors,
    sample_mask: Array,
    component_mask: Array,
    config: BGMMConfig,
) -> FitResult:
    """Initialise from responsibilities ``resp`` (N, K) and iterate to convergence."""
    X = _clean(X, sample_mask)
    resp = jnp.where(sample_mask[:, None] & component_mask[None, :], resp, 0.0)
    state = m_step(X, resp, priors, component_mask, config)
    return iterate(X, state, priors, sample_mask, config)


def fit(
    key: Array,
    X: Array,
    priors: BGMMPriors,
    sample_mask: Array,
    component_mask: Array,
    config: BGMMConfig,
    init_resp: Array | None = None,
) -> FitResult:
    """``config.n_init`` initialisations (vmapped over keys); returns the best lower bound's fit.

    Ties and NaN bounds follow scikit-learn: the first initialisation with the largest bound
    wins. Jit with ``config`` static: ``jax.jit(fit, static_argnames="config")``.

    Args:
        key: a PRNG key (``jax.random.key``).
        X: (N, d) data; masked rows may hold anything.
        priors: :class:`BGMMPriors` (see :func:`default_priors`).
        sample_mask: (N,) bool; component_mask: (K,) bool.
        init_resp: optional (N, K) initial responsibilities used instead of
            ``config.init_params`` (then a single initialisation runs).
    """
    X = _clean(X, sample_mask)
    if init_resp is not None:
        return fit_from_responsibilities(X, init_resp, priors, sample_mask, component_mask, config)
    keys = jax.random.split(key, config.n_init)

    def one(k):
        resp = initial_responsibilities(
            k,
            X,
            sample_mask,
            component_mask,
            config.init_params,
            max_iter=config.kmeans_max_iter,
            tol=config.kmeans_tol,
        )
        return fit_from_responsibilities(X, resp, priors, sample_mask, component_mask, config)

    results = jax.vmap(one)(keys)
    scores = jnp.where(jnp.isnan(results.lower_bound), -jnp.inf, results.lower_bound)
    best = jnp.argmax(scores)
    return jax.tree_util.tree_map(lambda leaf: leaf[best], results)


# ----------------------------------------------------------------------------------------------
# A mean-precision prior chosen by the data (docs/method.md, Sec. 13)
# ----------------------------------------------------------------------------------------------

#: The beta_0 values ``mean_precision_prior="auto"`` chooses from.
MEAN_PRECISION_GRID: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)


class PriorSelection(NamedTuple):
    """The outcome of :func:`fit_select_mean_precision` (leading axes when vmapped).

    Attributes:
        fit: the chosen grid value's :class:`FitResult`.
        mean_precision_prior: () the chosen beta_0.
        index: () int32, its index in the grid.
        full_lower_bounds: (G,) :func:`fit_full_lower_bound` of each grid value's fit.
    """

    fit: FitResult
    mean_precision_prior: Array
    index: Array
    full_lower_bounds: Array


def fit_full_lower_bound(
    X: Array, state: BGMMState, priors: BGMMPriors, sample_mask: Array, config: BGMMConfig
) -> Array:
    """:func:`full_lower_bound` of a fitted ``state`` with q(Z) from one more E step (the
    optimal q(Z) for that state, so the bound is at least that of the last iterate); ()."""
    X = _clean(X, sample_mask)
    _, log_resp = e_step(X, state, sample_mask, config)
    return full_lower_bound(X, state, priors, log_resp, sample_mask, config)


def check_mean_precision_grid(grid) -> tuple[float, ...]:
    """The grid as a tuple of floats; ValueError unless a non-empty sequence of finite
    numbers > 0."""
    try:
        values = tuple(float(v) for v in grid)
    except (TypeError, ValueError) as err:
        raise ValueError(f"mean_precision_grid must be numbers > 0, got {grid!r}") from err
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"mean_precision_grid must be finite numbers > 0, got {grid!r}")
    return values


def best_mean_precision_index(bounds: Array, grid: tuple[float, ...]) -> Array:
    """Index of the largest full lower bound (G,) over ``grid``; NaN bounds lose, ties go to
    the first value, and when every bound is NaN the grid's largest beta_0 (the least
    committal choice, scikit-learn's 1 on the default grid) is taken; () int32."""
    scores = jnp.where(jnp.isnan(bounds), -jnp.inf, bounds)
    fallback = max(range(len(grid)), key=lambda i: grid[i])
    best = jnp.where(jnp.all(jnp.isnan(bounds)), fallback, jnp.argmax(scores))
    return best.astype(jnp.int32)


def fit_select_mean_precision(
    key: Array,
    X: Array,
    priors: BGMMPriors,
    sample_mask: Array,
    component_mask: Array,
    config: BGMMConfig,
    grid: tuple[float, ...] = MEAN_PRECISION_GRID,
    init_resp: Array | None = None,
) -> PriorSelection:
    """Fit once per beta_0 of ``grid`` (one call vmapped over beta_0; same key, so the same
    initialisation) and keep the fit of the largest :func:`fit_full_lower_bound`.

    ``priors.mean_precision`` is replaced by each grid value; everything else is shared. NaN
    bounds lose; ties go to the first grid value. Jit with ``config`` and ``grid`` static;
    vmaps over repetitions (key, X, masks).

    Args:
        key, X, priors, sample_mask, component_mask, config, init_resp: as for :func:`fit`.
        grid: static tuple of G values of beta_0 (:data:`MEAN_PRECISION_GRID`).
    """
    grid = check_mean_precision_grid(grid)
    X = _clean(X, sample_mask)
    betas = jnp.asarray(grid, X.dtype)

    def one(beta0):
        p = priors._replace(mean_precision=beta0)
        result = fit(key, X, p, sample_mask, component_mask, config, init_resp)
        return result, fit_full_lower_bound(X, result.state, p, sample_mask, config)

    results, bounds = jax.vmap(one)(betas)
    best = best_mean_precision_index(bounds, grid)
    chosen = jax.tree_util.tree_map(lambda leaf: leaf[best], results)
    return PriorSelection(chosen, betas[best], best, bounds)


# ----------------------------------------------------------------------------------------------
# Derived quantities
# ----------------------------------------------------------------------------------------------


def mixture_weights(state: BGMMState, config: BGMMConfig) -> Array:
    """Posterior mean mixture weights (scikit-learn's ``weights_``); (K,), 0 on masked k."""
    a, b, mask = state.weight_concentration_a, state.weight_concentration_b, state.component_mask
    if config.weight_concentration_prior_type == "dirichlet_process":
        total = a + b
        ratio = jnp.where(mask, b / total, 1.0)
        stick = jnp.concatenate([jnp.ones(1, a.dtype), jnp.cumprod(ratio)[:-1]])
        w = jnp.where(mask, a / total * stick, 0.0)
    else:
        w = jnp.where(mask, a, 0.0)
    return w / jnp.sum(w)


def precisions(state: BGMMState, config: BGMMConfig) -> Array:
    """Precision matrices ``P P^T`` (scikit-learn's ``precisions_``), covariance-type shape."""
    p = state.precisions_cholesky
    if config.covariance_type in ("full", "tied"):
        return p @ jnp.swapaxes(p, -1, -2)
    return p**2


def score_samples(X: Array, state: BGMMState, config: BGMMConfig) -> Array:
    """log sum_k exp(E[log pi_k] + E[log N(x | mu_k, Lambda_k)]) per row; (N,).

    This is scikit-learn's ``score_samples`` of a BGMM (an expected, not a predictive, density).
    """
    return logsumexp(estimate_weighted_log_prob(X, state, config), axis=1)


def predict_proba(X: Array, state: BGMMState, config: BGMMConfig) -> Array:
    """Responsibilities of new data; (N, K)."""
    weighted = estimate_weighted_log_prob(X, state, config)
    return jnp.exp(weighted - logsumexp(weighted, axis=1, keepdims=True))


def full_covariances(state: BGMMState, config: BGMMConfig) -> Array:
    """Covariances (``covariances_``) expanded to (K, d, d) whatever the covariance type."""
    cov = state.covariances
    k, d = state.means.shape
    if config.covariance_type == "full":
        return cov
    if config.covariance_type == "tied":
        return jnp.broadcast_to(cov, (k, d, d))
    if config.covariance_type == "diag":
        return jax.vmap(jnp.diag)(cov)
    return cov[:, None, None] * jnp.eye(d, dtype=cov.dtype)


def sample(key: Array, state: BGMMState, n_samples: int, config: BGMMConfig) -> tuple[Array, Array]:
    """Draw from the mixture with weights ``weights_``, means and ``covariances_``.

    Like scikit-learn, samples come grouped by component (labels sorted).

    Returns:
        X (n_samples, d) and labels (n_samples,) int32.
    """
    key_label, key_noise = jax.random.split(key)
    w = mixture_weights(state, config)
    labels = jnp.sort(
        jax.random.categorical(key_label, jnp.log(w), shape=(n_samples,)).astype(jnp.int32)
    )
    chol = jnp.linalg.cholesky(full_covariances(state, config))
    z = jax.random.normal(key_noise, (n_samples, state.means.shape[1]), state.means.dtype)
    x = state.means[labels] + jnp.einsum("nij,nj->ni", chol[labels], z)
    return x, labels
