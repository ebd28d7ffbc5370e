"""Independent NumPy/SciPy reference for the epistemic entropy (paper Secs. III-C, IV).

Written from the paper's Eqs. 5-16 with the departures of docs/method.md; it imports nothing
from ``bpromp_jax`` and is deliberately plain: one context at a time, a Python loop over
components and over pairs of components, ``numpy.linalg.solve``/``slogdet`` on every matrix.
It is a yardstick for correctness and speed, not an implementation to use.

Input: the fitted attributes of a scikit-learn ``BayesianGaussianMixture(covariance_type=
"full")`` over joint vectors ``[c, w]`` with the ``n_context`` context dimensions FIRST, given
as a dict or as the estimator itself (scikit-learn's or ``bpromp_jax``'s): ``weights_``
(K,), ``means_`` (K, d), ``covariances_`` (K, d, d) = W_k^{-1} / nu_k, ``degrees_of_freedom_``
(K,) = nu_k, ``mean_precision_`` (K,) = beta_k.

Method (the project's documented specification):

a. Predictive Student-t per component (Bishop 10.81 in covariance form, docs/method.md, Sec. 3):
   dof ``nu_hat = nu + 1 - d``, scale ``Sigma = (1 + beta) nu / (beta nu_hat) covariances_``,
   location ``m = means_``, weight ``pi_hat = weights_``.
b. Conditioning on one context c (Eqs. 6-13): ``delta2 = (c - m_c)^T Sigma_cc^{-1} (c - m_c)``,
   conditional weights proportional to ``pi_hat t(c; m_c, Sigma_cc, nu_hat)``, conditional dof
   ``nu' = nu_hat + D_c``, location ``m_w + Sigma_wc Sigma_cc^{-1} (c - m_c)``, Schur complement
   ``S = Sigma_ww - Sigma_wc Sigma_cc^{-1} Sigma_cw``, scales ``L_al = nu_hat/nu' S``,
   ``L_ep = delta2/nu' S``, ``L = (nu_hat + delta2)/nu' S``.
c. Epistemic GMM (Eq. 14, dof rule of docs/method.md, Sec. 5): keep the components with
   ``nu' - 2 > dof_margin`` (if none, only the one of largest ``nu'``), renormalise their
   conditional weights, covariances ``nu'/(nu' - 2) max(delta2, delta_floor)/nu' S``.
d. Pairwise-distance entropy bounds of a Gaussian mixture (Kolchinsky & Tracey 2017):
   ``H = sum_i pi_i H(p_i) - sum_i pi_i log sum_j pi_j exp(-D(p_i, p_j))`` with
   ``H(p_i) = D_w/2 (log 2 pi + 1) + 1/2 log|Sigma_i|`` (D_w the WEIGHT dimension: Eq. 15's
   "K" is a typo, docs/method.md, Sec. 6); D = Chernoff-alpha divergence (Eq. 16) gives the lower
   bound, D = KL(p_i || p_j) the upper bound.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy import stats
from scipy.special import logsumexp

__all__ = [
    "chernoff_divergence",
    "gaussian_entropy",
    "kl_divergence",
    "monte_carlo_gmm_entropy",
    "reference_conditional",
    "reference_entropy",
    "reference_epistemic_gmm",
    "reference_gmm_entropy_bounds",
    "reference_predictive",
]

_ATTRS = ("weights_", "means_", "covariances_", "degrees_of_freedom_", "mean_precision_")


def _attrs(bgmm_attrs: Any) -> dict[str, np.ndarray]:
    """The five fitted attributes as float64 arrays, from a dict or an estimator."""
    out = {}
    for name in _ATTRS:
        if isinstance(bgmm_attrs, Mapping):
            value = bgmm_attrs[name]
        else:
            value = getattr(bgmm_attrs, name)
        out[name] = np.asarray(value, dtype=np.float64)
    k, d = out["means_"].shape
    if out["covariances_"].shape != (k, d, d):
        raise ValueError(
            f"covariances_ must be (K, d, d) = {(k, d, d)} (covariance_type='full'), "
            f"got {out['covariances_'].shape}"
        )
    for name in ("weights_", "degrees_of_freedom_", "mean_precision_"):
        if out[name].shape != (k,):
            raise ValueError(f"{name} must have shape ({k},), got {out[name].shape}")
    return out


# -- a. predictive Student-t ------------------------------------------------------------------


def reference_predictive(bgmm_attrs: Any) -> dict[str, np.ndarray]:
    """Posterior predictive Student-t mixture of the joint [c, w] (Eq. 5, covariance form).

    Returns a dict with ``weights`` (K,) pi_hat, ``loc`` (K, d) m_k, ``scale`` (K, d, d)
    Sigma_k and ``dof`` (K,) nu_hat_k.
    """
    a = _attrs(bgmm_attrs)
    d = a["means_"].shape[1]
    nu = a["degrees_of_freedom_"]
    beta = a["mean_precision_"]
    nu_hat = nu + 1.0 - d
    scale = np.empty_like(a["covariances_"])
    for k in range(nu.shape[0]):
        factor = (1.0 + beta[k]) * nu[k] / (beta[k] * nu_hat[k])
        scale[k] = factor * a["covariances_"][k]
    return {"weights": a["weights_"], "loc": a["means_"], "scale": scale, "dof": nu_hat}


# -- b. conditioning on one context ------------------------------------------------------------


def reference_conditional(bgmm_attrs: Any, n_context: int, c) -> dict[str, np.ndarray]:
    """Conditional predictive p(w | c) of the Student-t mixture at ONE context (Eqs. 6-13).

    Args:
        bgmm_attrs: dict of fitted attributes or the fitted estimator (see the module doc).
        n_context: D_c, the number of leading context dimensions of the joint vector.
        c: one context, shape (D_c,).

    Returns a dict (K = components, D_w = weight dimension):
        ``weights`` (K,) conditional weights pi_k(c) (sum to 1), ``log_weights`` (K,),
        ``dof`` (K,) nu'_k = nu_hat_k + D_c, ``loc`` (K, D_w) mu_k(c),
        ``delta2`` (K,) Mahalanobis distances of c to the context marginals,
        ``schur`` (K, D_w, D_w) S_k, ``scale`` (K, D_w, D_w) L_k (Eq. 10),
        ``scale_aleatoric`` (Eq. 12), ``scale_epistemic`` (Eq. 13),
        ``predictive_dof`` (K,) nu_hat_k.
    """
    pred = reference_predictive(bgmm_attrs)
    dc = int(n_context)
    k_total, d = pred["loc"].shape
    if not 1 <= dc < d:
        raise ValueError(f"n_context must be in [1, {d - 1}], got {n_context}")
    c = np.asarray(c, dtype=np.float64).reshape(-1)
    if c.shape != (dc,):
        raise ValueError(f"c must have shape ({dc},), got {c.shape}")
    dw = d - dc

    log_w = np.empty(k_total)
    dof = np.empty(k_total)
    loc = np.empty((k_total, dw))
    delta2 = np.empty(k_total)
    schur = np.empty((k_total, dw, dw))
    for k in range(k_total):
        m = pred["loc"][k]
        sigma = pred["scale"][k]
        nu_hat = pred["dof"][k]
        m_c, m_w = m[:dc], m[dc:]
        s_cc = sigma[:dc, :dc]
        s_cw = sigma[:dc, dc:]
        s_wc = sigma[dc:, :dc]
        s_ww = sigma[dc:, dc:]
        diff = c - m_c
        delta2[k] = diff @ np.linalg.solve(s_cc, diff)
        # Eq. 7: the context marginal of a multivariate t is a t with the same dof.
        log_t = stats.multivariate_t(loc=m_c, shape=s_cc, df=nu_hat).logpdf(c)
        with np.errstate(divide="ignore"):
            log_w[k] = np.log(pred["weights"][k]) + log_t
        dof[k] = nu_hat + dc  # Eq. 8
        loc[k] = m_w + s_wc @ np.linalg.solve(s_cc, diff)  # Eq. 9
        schur[k] = s_ww - s_wc @ np.linalg.solve(s_cc, s_cw)
    log_weights = log_w - logsumexp(log_w)
    nu_hat = pred["dof"]
    scale_al = (nu_hat / dof)[:, None, None] * schur  # Eq. 12
    scale_ep = (delta2 / dof)[:, None, None] * schur  # Eq. 13
    scale = ((nu_hat + delta2) / dof)[:, None, None] * schur  # Eq. 10
    return {
        "weights": np.exp(log_weights),
        "log_weights": log_weights,
        "dof": dof,
        "loc": loc,
        "delta2": delta2,
        "schur": schur,
        "scale": scale,
        "scale_aleatoric": scale_al,
        "scale_epistemic": scale_ep,
        "predictive_dof": nu_hat.copy(),
    }


# -- c. the epistemic Gaussian mixture ---------------------------------------------------------


def reference_epistemic_gmm(
    bgmm_attrs: Any,
    n_context: int,
    c,
    dof_margin: float = 0.5,
    delta_floor: float = 1e-12,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Moment-matched Gaussian mixture of the epistemic part at ONE context (Eq. 14).

    Components with ``nu' - 2 > dof_margin`` are kept (their variance is finite); if none
    qualifies, only the component of largest ``nu'``. Returns ``(weights, means, covs, kept)``:
    renormalised weights (K',), means (K', D_w), covariances (K', D_w, D_w) and the indices of
    the kept components (K',).
    """
    cond = reference_conditional(bgmm_attrs, n_context, c)
    dof = cond["dof"]
    kept = np.flatnonzero(dof - 2.0 > dof_margin)
    if kept.size == 0:
        kept = np.array([int(np.argmax(dof))])
        if not dof[kept[0]] > 2.0:
            warnings.warn(
                f"no component has a conditional dof > 2 (largest {dof[kept[0]]:.3g}): the "
                "moment-matched covariance nu'/(nu' - 2) L_ep is not defined",
                RuntimeWarning,
                stacklevel=2,
            )
    log_w = cond["log_weights"][kept]
    weights = np.exp(log_w - logsumexp(log_w))
    means = cond["loc"][kept]
    covs = np.empty((kept.size, means.shape[1], means.shape[1]))
    for i, k in enumerate(kept):
        nu_p = dof[k]
        covs[i] = (
            nu_p / (nu_p - 2.0) * max(cond["delta2"][k], delta_floor) / nu_p * cond["schur"][k]
        )
    return weights, means, covs, kept


# -- d. entropy bounds of a Gaussian mixture ---------------------------------------------------


def gaussian_entropy(cov) -> float:
    """Differential entropy of N(., cov): D/2 (log 2 pi + 1) + 1/2 log|cov|."""
    cov = np.asarray(cov, dtype=np.float64)
    dim = cov.shape[0]
    sign, logdet = np.linalg.slogdet(cov)
    if sign <= 0:
        raise np.linalg.LinAlgError("covariance is not positive definite")
    return 0.5 * dim * (np.log(2.0 * np.pi) + 1.0) + 0.5 * logdet


def chernoff_divergence(mean_i, cov_i, mean_j, cov_j, alpha: float = 0.5) -> float:
    """Chernoff alpha-divergence C_alpha(p_i, p_j) of two Gaussians (Eq. 16)."""
    dmu = np.asarray(mean_i, dtype=np.float64) - np.asarray(mean_j, dtype=np.float64)
    mix = (1.0 - alpha) * np.asarray(cov_i) + alpha * np.asarray(cov_j)
    quad = dmu @ np.linalg.solve(mix, dmu)
    _, logdet_mix = np.linalg.slogdet(mix)
    _, logdet_i = np.linalg.slogdet(cov_i)
    _, logdet_j = np.linalg.slogdet(cov_j)
    return (1.0 - alpha) * alpha / 2.0 * quad + 0.5 * (
        logdet_mix - (1.0 - alpha) * logdet_i - alpha * logdet_j
    )


def kl_divergence(mean_i, cov_i, mean_j, cov_j) -> float:
    """KL(p_i || p_j) of two Gaussians."""
    cov_i = np.asarray(cov_i, dtype=np.float64)
    cov_j = np.asarray(cov_j, dtype=np.float64)
    dim = cov_i.shape[0]
    dmu = np.asarray(mean_j, dtype=np.float64) - np.asarray(mean_i, dtype=np.float64)
    trace = np.trace(np.linalg.solve(cov_j, cov_i))
    quad = dmu @ np.linalg.solve(cov_j, dmu)
    _, logdet_i = np.linalg.slogdet(cov_i)
    _, logdet_j = np.linalg.slogdet(cov_j)
    return 0.5 * (trace + quad - dim + logdet_j - logdet_i)


def _pairwise_bound(weights, means, covs, distance) -> float:
    weights = np.asarray(weights, dtype=np.float64)
    n = weights.shape[0]
    entropies = np.array([gaussian_entropy(covs[i]) for i in range(n)])
    total = float(weights @ entropies)
    for i in range(n):
        neg_dist = np.array([-distance(means[i], covs[i], means[j], covs[j]) for j in range(n)])
        total -= weights[i] * logsumexp(neg_dist, b=weights)
    return total


def reference_gmm_entropy_bounds(weights, means, covs, alpha: float = 0.5) -> tuple[float, float]:
    """(lower, upper) pairwise-distance bounds on the entropy of a Gaussian mixture.

    Kolchinsky & Tracey 2017: the Chernoff-alpha divergence gives a lower bound, the KL
    divergence an upper bound; both are exact for one component. ``weights`` (n,) must sum to
    one, ``means`` (n, D), ``covs`` (n, D, D).
    """
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    lower = _pairwise_bound(
        weights,
        means,
        covs,
        lambda mi, si, mj, sj: chernoff_divergence(mi, si, mj, sj, alpha),
    )
    upper = _pairwise_bound(weights, means, covs, kl_divergence)
    return lower, upper


def reference_entropy(
    bgmm_attrs: Any,
    n_context: int,
    c,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = 0.5,
    delta_floor: float = 1e-12,
) -> float:
    """Epistemic entropy bound at ONE context c (D_c,): Eqs. 14-16 with the errata.

    ``bound="lower"``: Chernoff-alpha pairwise bound (the paper's acquisition function);
    ``bound="upper"``: KL pairwise bound.
    """
    if bound not in ("lower", "upper"):
        raise ValueError(f"bound must be 'lower' or 'upper', got {bound!r}")
    weights, means, covs, _ = reference_epistemic_gmm(
        bgmm_attrs, n_context, c, dof_margin=dof_margin, delta_floor=delta_floor
    )
    if bound == "lower":
        return _pairwise_bound(
            weights,
            means,
            covs,
            lambda mi, si, mj, sj: chernoff_divergence(mi, si, mj, sj, alpha),
        )
    return _pairwise_bound(weights, means, covs, kl_divergence)


# -- Monte Carlo ---------------------------------------------------------------------------------


def monte_carlo_gmm_entropy(weights, means, covs, n_samples: int, seed: int) -> tuple[float, float]:
    """Monte Carlo entropy of a Gaussian mixture: (estimate, standard error).

    Draws ``n_samples`` from the mixture and averages ``-log p(x)``, with ``log p`` the
    logsumexp over components of ``log pi_k + log N(x; mu_k, Sigma_k)``.
    """
    weights = np.asarray(weights, dtype=np.float64)
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    rng = np.random.default_rng(seed)
    labels = rng.choice(weights.shape[0], size=n_samples, p=weights / weights.sum())
    dim = means.shape[1]
    x = np.empty((n_samples, dim))
    for k in range(weights.shape[0]):
        idx = np.flatnonzero(labels == k)
        if idx.size:
            x[idx] = rng.multivariate_normal(means[k], covs[k], size=idx.size, method="cholesky")
    log_terms = np.empty((n_samples, weights.shape[0]))
    for k in range(weights.shape[0]):
        with np.errstate(divide="ignore"):
            log_pi = np.log(weights[k])
        log_terms[:, k] = log_pi + np.atleast_1d(
            stats.multivariate_normal(means[k], covs[k]).logpdf(x)
        )
    log_p = logsumexp(log_terms, axis=1)
    estimate = float(-log_p.mean())
    stderr = float(log_p.std(ddof=1) / np.sqrt(n_samples))
    return estimate, stderr
