"""The Bayesian ProMP's posterior predictive: Student-t mixtures and their conditionals.

From a fitted BGMM over joint vectors ``[c, w]`` (context dimensions first), the posterior
predictive of a new pair is a mixture of multivariate Student-t distributions (paper Eq. 5;
Bishop PRML 10.81-10.82). This module uses the *covariance* form of the scale throughout
(docs/method.md, Sec. 3), with ``d = D_c + D_w`` the joint dimension (docs/method.md, Sec. 3):

    dof_k   = nu_k + 1 - d
    Sigma_k = (1 + beta_k) / (beta_k dof_k) * W_k^{-1}
            = (1 + beta_k) nu_k / (beta_k dof_k) * covariances_k     (scikit-learn's storage)
    pi_k    = E[pi_k]  (scikit-learn's ``weights_``; alpha_k / sum(alpha) for a Dirichlet prior)

Conditioning on a context ``c`` (paper Eqs. 6-10) gives another Student-t mixture over ``w``:

    log pi_k(c) = log pi_k + log St(c | m_k^c, Sigma_k^cc, dof_k) - log normaliser   (Eq. 7)
    dof'_k      = dof_k + D_c                                                   (Eq. 8)
    mu_k(c)     = m_k^w + Sigma_k^wc (Sigma_k^cc)^{-1} (c - m_k^c)              (Eq. 9)
    L_k(c)      = (dof_k + delta_k^2(c)) / dof'_k * S_k                         (Eq. 10)

with ``delta_k^2(c) = (c - m_k^c)^T (Sigma_k^cc)^{-1} (c - m_k^c)`` and the Schur complement
``S_k = Sigma_k^ww - Sigma_k^wc (Sigma_k^cc)^{-1} Sigma_k^cw``. The scale splits into an
aleatoric part ``dof_k / dof'_k S_k`` (Eq. 12, independent of ``c``) and an epistemic part
``delta_k^2(c) / dof'_k S_k`` (Eq. 13). Because every conditional scale is a context-dependent
*scalar* times the fixed ``S_k``, :class:`Conditional` stores the scalars and
:class:`ConditionalModel` the matrices (and their Cholesky factors), once per fit.

Moments need ``dof'_k > 2`` (docs/method.md, Sec. 5). Rule used everywhere moments are taken
(:func:`moment_log_weights`): components with ``dof'_k - 2 <= dof_margin`` (default 0.5) are
left out and the conditional weights renormalised over the rest; if no component qualifies,
the one of largest ``dof'`` is kept. With scikit-learn's default ``degrees_of_freedom_prior = d``
one has ``dof'_k = N_k + 1 + D_c``, so only (near-)empty components with ``D_c = 1`` are ever
left out, and at least one component always qualifies when K = min(5, N - 1).

All functions are pure; functions of one context vmap over batches (see :func:`conditional`).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve, solve_triangular
from jax.scipy.special import gammaln, logsumexp

from bpromp_jax import bgmm

Array = jax.Array

DOF_MARGIN = 0.5  # components need dof' > 2 + DOF_MARGIN for moments (docs/method.md, Sec. 5)

#: How a point prediction of w at a context is made from the conditional mixture
#: (docs/method.md, Sec. 8): the mixture mean sum_k pi_k(c) mu_k(c), or the conditional mean
#: mu_k(c) of the single component of largest pi_k(c).
PREDICTIONS = ("mixture_mean", "top_component")


def check_prediction(prediction: str) -> str:
    """``prediction`` if it is one of :data:`PREDICTIONS`; ValueError naming it otherwise."""
    if prediction not in PREDICTIONS:
        raise ValueError(f"unknown prediction {prediction!r}; choose one of {PREDICTIONS}")
    return prediction


class Prediction(NamedTuple):
    """p(tau | c) at one context, as a teaching session reports it.

    Attributes:
        mean: (T, D) E[tau | c].
        aleatoric_std: (T, D) the demonstrator's variability (Eq. 12).
        epistemic_std: (T, D) the model's lack of knowledge (Eq. 13).
    """

    mean: np.ndarray
    aleatoric_std: np.ndarray
    epistemic_std: np.ndarray


class StudentTMixture(NamedTuple):
    """A mixture of multivariate Student-t distributions (covariance-form scales).

    Attributes:
        log_weights: (K,) log mixture weights, -inf for unused components.
        locations: (K, d).
        scales: (K, d, d) scale matrices (the covariance is dof / (dof - 2) * scale).
        dofs: (K,) degrees of freedom.
    """

    log_weights: Array
    locations: Array
    scales: Array
    dofs: Array


class ConditionalModel(NamedTuple):
    """Everything about p(w | c) that does not depend on c, per component k.

    Attributes:
        log_weights: (K,) log pi_k of the joint predictive (-inf for masked components).
        context_means: (K, D_c) m_k^c.
        context_chol: (K, D_c, D_c) lower Cholesky factor of Sigma_k^cc.
        context_logdet: (K,) log|Sigma_k^cc|.
        weight_means: (K, D_w) m_k^w.
        regression: (K, D_w, D_c) Sigma_k^wc (Sigma_k^cc)^{-1}.
        schur: (K, D_w, D_w) S_k.
        schur_chol: (K, D_w, D_w) lower Cholesky factor of S_k.
        schur_logdet: (K,) log|S_k|.
        dofs: (K,) dof_k = nu_k + 1 - d of the joint predictive.
    """

    log_weights: Array
    context_means: Array
    context_chol: Array
    context_logdet: Array
    weight_means: Array
    regression: Array
    schur: Array
    schur_chol: Array
    schur_logdet: Array
    dofs: Array

    @property
    def n_context(self) -> int:
        """D_c, the context dimension (last axis of ``context_means`` (K, D_c))."""
        return self.context_means.shape[-1]

    @property
    def n_weights(self) -> int:
        """D_w, the weight dimension (last axis of ``weight_means`` (K, D_w))."""
        return self.weight_means.shape[-1]


class Conditional(NamedTuple):
    """p(w | c) at one context (leading batch axes when vmapped), as scalars per component.

    The scale matrices are ``(aleatoric_factor + epistemic_factor)[..., k] * S_k``; use
    :func:`scale_matrices` to build them.

    Attributes:
        log_weights: (K,) log pi_k(c) (Eq. 7).
        means: (K, D_w) mu_k(c) (Eq. 9).
        dofs: (K,) dof'_k (Eq. 8).
        mahalanobis: (K,) delta_k^2(c).
        aleatoric_factor: (K,) dof_k / dof'_k (Eq. 12).
        epistemic_factor: (K,) delta_k^2(c) / dof'_k (Eq. 13).
    """

    log_weights: Array
    means: Array
    dofs: Array
    mahalanobis: Array
    aleatoric_factor: Array
    epistemic_factor: Array


# ----------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("config",))
def predictive_mixture(state: bgmm.BGMMState, config: bgmm.BGMMConfig) -> StudentTMixture:
    """The posterior predictive over the joint vector (Eq. 5, covariance form)."""
    d = state.means.shape[-1]
    dof = state.degrees_of_freedom + 1.0 - d
    beta = state.mean_precision
    factor = (1.0 + beta) * state.degrees_of_freedom / (beta * dof)
    scales = factor[:, None, None] * bgmm.full_covariances(state, config)
    w = bgmm.mixture_weights(state, config)
    log_w = jnp.where(state.component_mask, jnp.log(jnp.where(w > 0, w, 1.0)), -jnp.inf)
    return StudentTMixture(log_w, state.means, scales, dof)


def student_t_logpdf(x: Array, location: Array, scale_chol: Array, dof: Array) -> Array:
    """log St(x | location, L L^T, dof) for one d-dimensional x; ().

    Args:
        x, location: (d,). scale_chol: (d, d) lower Cholesky factor of the scale. dof: ().
    """
    d = x.shape[-1]
    z = solve_triangular(scale_chol, x - location, lower=True)
    maha = jnp.sum(z**2)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(scale_chol)))
    return (
        gammaln(0.5 * (dof + d))
        - gammaln(0.5 * dof)
        - 0.5 * d * jnp.log(dof * math.pi)
        - 0.5 * logdet
        - 0.5 * (dof + d) * jnp.log1p(maha / dof)
    )


def mixture_logpdf(mixture: StudentTMixture, x: Array) -> Array:
    """log density of a Student-t mixture at one point x (d,); ()."""
    chol = jnp.linalg.cholesky(mixture.scales)
    comp = jax.vmap(student_t_logpdf, in_axes=(None, 0, 0, 0))(
        x, mixture.locations, chol, mixture.dofs
    )
    return logsumexp(mixture.log_weights + comp)


@functools.partial(jax.jit, static_argnames=("config", "n_context"))
def conditional_model(
    state: bgmm.BGMMState, config: bgmm.BGMMConfig, n_context: int
) -> ConditionalModel:
    """Precompute p(w | c) for a BGMM over ``[c, w]`` whose first ``n_context`` dims are c."""
    joint = predictive_mixture(state, config)
    dc = int(n_context)
    s = joint.scales
    s_cc, s_wc, s_ww = s[:, :dc, :dc], s[:, dc:, :dc], s[:, dc:, dc:]
    chol_cc = jnp.linalg.cholesky(s_cc)
    # Sigma_wc Sigma_cc^{-1} via Cholesky solves (Sigma_cc symmetric).
    regression = jnp.swapaxes(
        jax.vmap(lambda c, b: cho_solve((c, True), b))(chol_cc, jnp.swapaxes(s_wc, -1, -2)),
        -1,
        -2,
    )
    schur = s_ww - regression @ jnp.swapaxes(s_wc, -1, -2)
    schur = 0.5 * (schur + jnp.swapaxes(schur, -1, -2))
    chol_schur = jnp.linalg.cholesky(schur)
    return ConditionalModel(
        log_weights=joint.log_weights,
        context_means=joint.locations[:, :dc],
        context_chol=chol_cc,
        context_logdet=2.0 * jnp.sum(jnp.log(jnp.diagonal(chol_cc, axis1=-2, axis2=-1)), -1),
        weight_means=joint.locations[:, dc:],
        regression=regression,
        schur=schur,
        schur_chol=chol_schur,
        schur_logdet=2.0 * jnp.sum(jnp.log(jnp.diagonal(chol_schur, axis1=-2, axis2=-1)), -1),
        dofs=joint.dofs,
    )


@jax.jit
def context_log_density(model: ConditionalModel, context: Array) -> Array:
    """log p(c) under the context marginal of the predictive (a Student-t mixture); ()."""
    comp = jax.vmap(student_t_logpdf, in_axes=(None, 0, 0, 0))(
        context, model.context_means, model.context_chol, model.dofs
    )
    return logsumexp(model.log_weights + comp)


def context_marginal(model: ConditionalModel) -> StudentTMixture:
    """The predictive's marginal over contexts: a Student-t mixture over c."""
    scales = model.context_chol @ jnp.swapaxes(model.context_chol, -1, -2)
    return StudentTMixture(model.log_weights, model.context_means, scales, model.dofs)


@jax.jit
def condition(model: ConditionalModel, context: Array) -> Conditional:
    """p(w | c) at one context ``c`` (D_c,) (Eqs. 6-10, 12-13). vmap for batches."""
    diff = context - model.context_means  # (K, D_c)
    z = jax.vmap(lambda chol, v: solve_triangular(chol, v, lower=True))(model.context_chol, diff)
    maha = jnp.sum(z**2, axis=-1)
    dc = model.n_context
    dof = model.dofs
    log_t = (
        gammaln(0.5 * (dof + dc))
        - gammaln(0.5 * dof)
        - 0.5 * dc * jnp.log(dof * math.pi)
        - 0.5 * model.context_logdet
        - 0.5 * (dof + dc) * jnp.log1p(maha / dof)
    )
    joint = model.log_weights + log_t
    log_weights = joint - logsumexp(joint)  # Eq. 7
    means = model.weight_means + jnp.einsum("kwc,kc->kw", model.regression, diff)  # Eq. 9
    dof_cond = dof + dc  # Eq. 8
    return Conditional(
        log_weights=log_weights,
        means=means,
        dofs=dof_cond,
        mahalanobis=maha,
        aleatoric_factor=dof / dof_cond,  # Eq. 12
        epistemic_factor=maha / dof_cond,  # Eq. 13
    )


@jax.jit
def conditional(model: ConditionalModel, contexts: Array) -> Conditional:
    """:func:`condition` for a batch of contexts (B, D_c); every field gets a leading B."""
    return jax.vmap(condition, in_axes=(None, 0))(model, contexts)


def scale_matrices(model: ConditionalModel, cond: Conditional) -> tuple[Array, Array, Array]:
    """Total, aleatoric and epistemic scale matrices (..., K, D_w, D_w) (Eqs. 10-13)."""
    al = cond.aleatoric_factor[..., None, None] * model.schur
    ep = cond.epistemic_factor[..., None, None] * model.schur
    return al + ep, al, ep


@functools.partial(jax.jit, static_argnames=("dof_margin",))
def moment_log_weights(cond: Conditional, dof_margin: float = DOF_MARGIN) -> Array:
    """Conditional log weights renormalised over components with finite variance; (..., K).

    Components with ``dof' - 2 <= dof_margin`` get -inf (docs/method.md, Sec. 5).
    """
    ok = cond.dofs - 2.0 > dof_margin
    best = cond.dofs == jnp.max(cond.dofs, axis=-1, keepdims=True)
    ok = jnp.where(jnp.any(ok, axis=-1, keepdims=True), ok, best)
    lw = jnp.where(ok, cond.log_weights, -jnp.inf)
    return lw - logsumexp(lw, axis=-1, keepdims=True)


class WeightMoments(NamedTuple):
    """Mean and covariances of p(w | c) at one context (moment-matched mixture).

    ``total = aleatoric + epistemic``. ``aleatoric`` holds the within-component aleatoric
    part (Eq. 12) plus the spread between component means (different ways of doing the task);
    ``epistemic`` is the within-component epistemic part (Eq. 13). Each Student-t scale is
    turned into a covariance by dof' / (dof' - 2).

    Attributes:
        mean: (D_w,). total, aleatoric, epistemic: (D_w, D_w).
    """

    mean: Array
    total: Array
    aleatoric: Array
    epistemic: Array


def prediction_log_weights(
    cond: Conditional, dof_margin: float = DOF_MARGIN, prediction: str = "mixture_mean"
) -> Array:
    """The component weights a point prediction uses, in log space; (..., K).

    ``"mixture_mean"``: :func:`moment_log_weights`. ``"top_component"``: 0 for the component of
    largest weight among those :func:`moment_log_weights` keeps (the first on ties), -inf for
    the others.
    """
    lw = moment_log_weights(cond, dof_margin)
    if check_prediction(prediction) == "mixture_mean":
        return lw
    top = jnp.argmax(lw, axis=-1)
    one_hot = jnp.arange(lw.shape[-1]) == top[..., None]
    return jnp.where(one_hot, jnp.zeros_like(lw), -jnp.inf)


@functools.partial(jax.jit, static_argnames=("dof_margin", "prediction"))
def weight_moments(
    model: ConditionalModel,
    cond: Conditional,
    dof_margin: float = DOF_MARGIN,
    prediction: str = "mixture_mean",
) -> WeightMoments:
    """Moments of p(w | c) for ONE context (vmap for batches).

    ``prediction="top_component"`` gives the moments of the single component of largest
    conditional weight (its mean mu_k(c), Eq. 9, and its own aleatoric / epistemic parts; no
    spread between components); the default is the whole moment-matched mixture.
    """
    w = jnp.exp(prediction_log_weights(cond, dof_margin, prediction))  # (K,)
    safe = jnp.where(w > 0, cond.dofs, 3.0)
    var_factor = jnp.where(w > 0, safe / (safe - 2.0), 0.0)
    if prediction == "top_component":  # exactly mu_k(c), whatever the other components hold
        mean = cond.means[jnp.argmax(w)]
    else:
        mean = jnp.sum(w[:, None] * cond.means, axis=0)
    centred = cond.means - mean
    between = jnp.einsum("k,ki,kj->ij", w, centred, centred)
    al = jnp.einsum("k,kij->ij", w * var_factor * cond.aleatoric_factor, model.schur)
    ep = jnp.einsum("k,kij->ij", w * var_factor * cond.epistemic_factor, model.schur)
    return WeightMoments(mean, al + between + ep, al + between, ep)


@functools.partial(jax.jit, static_argnames=("n_samples", "prediction"))
def sample_weights(
    key: Array,
    model: ConditionalModel,
    cond: Conditional,
    n_samples: int,
    prediction: str | None = None,
) -> Array:
    """Draw ``n_samples`` weight vectors from p(w | c) at ONE context; (n_samples, D_w).

    ``prediction=None`` uses all components with their conditional weights (Eq. 6); a
    prediction rule draws from the components :func:`prediction_log_weights` keeps
    (``"top_component"``: the most likely one alone, the distribution that
    ``weight_moments`` summarises). Each draw is the Student-t construction
    ``mu + L z / sqrt(u / dof)``, ``u ~ chi^2_dof``.
    """
    k_comp, k_norm, k_chi = jax.random.split(key, 3)
    log_w = (
        cond.log_weights
        if prediction is None
        else prediction_log_weights(cond, DOF_MARGIN, prediction)
    )
    labels = jax.random.categorical(k_comp, log_w, shape=(n_samples,))
    dof = cond.dofs[labels]
    scale = (cond.aleatoric_factor + cond.epistemic_factor)[labels]
    dtype = cond.means.dtype
    z = jax.random.normal(k_norm, (n_samples, model.n_weights), dtype)
    u = 2.0 * jax.random.gamma(k_chi, 0.5 * dof, dtype=dtype)
    lz = jnp.einsum("nij,nj->ni", model.schur_chol[labels], z)
    return cond.means[labels] + lz * jnp.sqrt(scale / (u / dof))[:, None]
