"""Student-t predictive and conditioning, checked against SciPy and closed-form Gaussians."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.special import logsumexp

from bpromp_jax import BayesianGaussianMixture, bgmm, predictive
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data


def _fit(n=30, dc=1, dw=4, k=3, seed=0):
    X = paper_like_data(n, dc, dw, seed=seed)
    est = BayesianGaussianMixture(
        n_components=k, covariance_prior=paper_covariance_prior(dc, dw), random_state=0
    ).fit(X)
    return est, X


def _scipy_joint(est):
    """The predictive Student-t mixture from scikit-learn's attributes (PRML 10.81-10.82)."""
    d = est.means_.shape[1]
    comps = []
    for k in range(est.n_components):
        nu, beta = est.degrees_of_freedom_[k], est.mean_precision_[k]
        dof = nu + 1 - d
        W = np.linalg.inv(est.covariances_[k] * nu)  # Wishart scale matrix
        precision = dof * beta / (1 + beta) * W  # PRML 10.82 (precision form)
        comps.append((est.weights_[k], est.means_[k], np.linalg.inv(precision), dof))
    return comps


def test_predictive_mixture_matches_bishop(x64):
    est, _ = _fit()
    mix = predictive.predictive_mixture(est.state_, est.config_)
    for k, (w, m, scale, dof) in enumerate(_scipy_joint(est)):
        np.testing.assert_allclose(np.exp(mix.log_weights[k]), w, rtol=1e-12)
        np.testing.assert_allclose(mix.locations[k], m, rtol=1e-12)
        np.testing.assert_allclose(mix.scales[k], scale, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(mix.dofs[k], dof, rtol=1e-12)
    x = est.means_[0] + 0.1
    ref = logsumexp(
        [np.log(w) + stats.multivariate_t(m, s, df=v).logpdf(x) for w, m, s, v in _scipy_joint(est)]
    )
    np.testing.assert_allclose(predictive.mixture_logpdf(mix, jnp.asarray(x)), ref, rtol=1e-10)


@pytest.mark.parametrize("dc", [1, 2, 3])
def test_conditional_equals_brute_force_joint_over_marginal(x64, dc):
    """p(w | c) = p(c, w) / p(c) evaluated with scipy.stats.multivariate_t densities."""
    est, _X = _fit(n=40, dc=dc, dw=4, k=3, seed=dc)
    comps = _scipy_joint(est)
    model = predictive.conditional_model(est.state_, est.config_, n_context=dc)
    rng = np.random.default_rng(0)
    c = rng.uniform(0.05, 1.0, size=dc)
    cond = predictive.condition(model, jnp.asarray(c))
    total, _, _ = predictive.scale_matrices(model, cond)
    for _ in range(5):
        w = est.means_[rng.integers(3), dc:] + 0.3 * rng.normal(size=4)
        joint = logsumexp(
            [
                np.log(p) + stats.multivariate_t(m, s, df=v).logpdf(np.r_[c, w])
                for p, m, s, v in comps
            ]
        )
        marginal = logsumexp(
            [
                np.log(p) + stats.multivariate_t(m[:dc], s[:dc, :dc], df=v).logpdf(c)
                for p, m, s, v in comps
            ]
        )
        ours = logsumexp(
            [
                float(cond.log_weights[k])
                + stats.multivariate_t(
                    np.asarray(cond.means[k]), np.asarray(total[k]), df=float(cond.dofs[k])
                ).logpdf(w)
                for k in range(3)
            ]
        )
        np.testing.assert_allclose(ours, joint - marginal, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        predictive.context_log_density(model, jnp.asarray(c)), marginal, rtol=1e-10
    )


def test_gaussian_limit_matches_closed_form_conditioning(x64):
    """As dof -> infinity the conditional is Gaussian conditioning of each component."""
    est, _ = _fit(n=40, dc=2, dw=3, k=2, seed=4)
    state = est.state_._replace(degrees_of_freedom=jnp.asarray(est.state_.degrees_of_freedom) * 1e6)
    mix = predictive.predictive_mixture(state, est.config_)
    model = predictive.conditional_model(state, est.config_, n_context=2)
    c = np.array([0.3, 0.7])
    cond = predictive.condition(model, jnp.asarray(c))
    total, _, _ = predictive.scale_matrices(model, cond)
    log_resp = []
    for k in range(2):
        m, s = np.asarray(mix.locations[k]), np.asarray(mix.scales[k])
        gain = s[2:, :2] @ np.linalg.inv(s[:2, :2])
        np.testing.assert_allclose(cond.means[k], m[2:] + gain @ (c - m[:2]), rtol=1e-10)
        np.testing.assert_allclose(total[k], s[2:, 2:] - gain @ s[:2, 2:], rtol=1e-5)
        log_resp.append(
            float(mix.log_weights[k]) + stats.multivariate_normal(m[:2], s[:2, :2]).logpdf(c)
        )
    log_resp = np.array(log_resp) - logsumexp(log_resp)
    np.testing.assert_allclose(cond.log_weights, log_resp, atol=1e-5)


def test_aleatoric_and_epistemic_split_eq10_and_epistemic_grows_with_distance(x64):
    est, _ = _fit(n=25, dc=1, dw=4, k=1)
    model = predictive.conditional_model(est.state_, est.config_, n_context=1)
    m = float(model.context_means[0, 0])
    cs = jnp.asarray(m + np.linspace(0.0, 2.0, 9))[:, None]
    cond = predictive.conditional(model, cs)
    total, al, ep = predictive.scale_matrices(model, cond)
    # Eqs. 10-13 from scikit-learn's attributes: L = (dof + delta^2) / (dof + D_c) S, split into
    # dof / (dof + D_c) S (aleatoric) and delta^2 / (dof + D_c) S (epistemic)
    [(_, loc, scale, dof)] = _scipy_joint(est)
    schur = scale[1:, 1:] - np.outer(scale[1:, 0], scale[0, 1:]) / scale[0, 0]
    for i, c in enumerate(np.asarray(cs[:, 0])):
        delta2 = (c - loc[0]) ** 2 / scale[0, 0]
        np.testing.assert_allclose(al[i, 0], dof / (dof + 1) * schur, rtol=1e-9)
        np.testing.assert_allclose(ep[i, 0], delta2 / (dof + 1) * schur, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(total[i, 0], (dof + delta2) / (dof + 1) * schur, rtol=1e-9)
    np.testing.assert_allclose(np.diff(np.asarray(al[:, 0, 0, 0])), 0.0, atol=1e-15)
    ep_trace = np.trace(np.asarray(ep[:, 0]), axis1=-2, axis2=-1)
    assert np.all(np.diff(ep_trace) > 0) and ep_trace[0] < 1e-12
    # Quadratic growth in the distance (Eq. 13).
    dist = np.asarray(cs[:, 0]) - m
    np.testing.assert_allclose(
        ep_trace[1:] / dist[1:] ** 2, ep_trace[-1] / dist[-1] ** 2, rtol=1e-9
    )


def test_epistemic_part_shrinks_where_demonstrations_are_added(x64):
    rng = np.random.default_rng(3)
    X = paper_like_data(12, 1, 4, seed=3)
    X[:, 0] = rng.uniform(0.05, 0.5, size=12)  # nothing demonstrated above 0.5
    prior = paper_covariance_prior(1, 4)

    def epistemic_at(data, c):
        est = BayesianGaussianMixture(n_components=1, covariance_prior=prior).fit(data)
        model = predictive.conditional_model(est.state_, est.config_, n_context=1)
        cond = predictive.condition(model, jnp.asarray([c]))
        mom = predictive.weight_moments(model, cond)
        return float(jnp.trace(mom.epistemic))

    more = paper_like_data(6, 1, 4, seed=4)
    more[:, 0] = rng.uniform(0.85, 0.95, size=6)
    assert epistemic_at(np.vstack([X, more]), 0.9) < 0.5 * epistemic_at(X, 0.9)


def test_vmapped_conditional_equals_a_loop(x64):
    est, _ = _fit(n=30, dc=2, dw=4, k=3)
    model = predictive.conditional_model(est.state_, est.config_, n_context=2)
    cs = jnp.asarray(np.random.default_rng(0).uniform(size=(7, 2)))
    batched = jax.jit(predictive.conditional)(model, cs)
    for i in range(7):
        single = predictive.condition(model, cs[i])
        for a, b in zip(
            jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single), strict=True
        ):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-14)


def test_weight_moments_match_monte_carlo_samples(x64):
    est, _ = _fit(n=40, dc=1, dw=3, k=2, seed=5)
    model = predictive.conditional_model(est.state_, est.config_, n_context=1)
    cond = predictive.condition(model, jnp.asarray([0.5]))
    mom = predictive.weight_moments(model, cond)
    w = np.asarray(predictive.sample_weights(jax.random.key(0), model, cond, 200_000))
    scale = np.sqrt(np.diag(np.asarray(mom.total)))
    np.testing.assert_allclose(w.mean(0), mom.mean, atol=5 * scale.max() / np.sqrt(len(w)))
    np.testing.assert_allclose(np.cov(w.T), mom.total, atol=0.05 * np.abs(mom.total).max())
    np.testing.assert_allclose(mom.total, mom.aleatoric + mom.epistemic, rtol=1e-12)


def test_dof_rule_drops_only_near_empty_components(x64):
    cond = predictive.Conditional(
        log_weights=jnp.log(jnp.array([0.5, 0.3, 0.2])),
        means=jnp.zeros((3, 2)),
        dofs=jnp.array([2.0 + 1e-12, 2.4, 7.0]),
        mahalanobis=jnp.ones(3),
        aleatoric_factor=jnp.ones(3),
        epistemic_factor=jnp.ones(3),
    )
    w = np.exp(np.asarray(predictive.moment_log_weights(cond)))
    np.testing.assert_allclose(w, [0.0, 0.0, 1.0])
    none_ok = cond._replace(dofs=jnp.array([2.1, 2.2, 2.05]))
    w = np.exp(np.asarray(predictive.moment_log_weights(none_ok)))
    np.testing.assert_allclose(w, [0.0, 1.0, 0.0])


def test_float32_conditional_is_finite_at_weight_dimension_120():
    X = paper_like_data(40, 3, 120, seed=1)
    est = BayesianGaussianMixture(
        n_components=5, covariance_prior=paper_covariance_prior(3, 120), random_state=0
    ).fit(X)
    assert est.means_.dtype == np.float64  # cast back to the input dtype
    model = predictive.conditional_model(est.state_, est.config_, n_context=3)
    assert model.schur.dtype == jnp.float32
    cond = predictive.conditional(
        model, jnp.asarray(np.random.default_rng(0).uniform(size=(50, 3)))
    )
    mom = jax.vmap(lambda c: predictive.weight_moments(model, c))(cond)
    for leaf in [*jax.tree_util.tree_leaves(cond._replace(log_weights=0.0)), *mom]:
        assert np.all(np.isfinite(np.asarray(leaf)))
    log_w = np.asarray(cond.log_weights)  # -inf is allowed there, NaN is not
    assert not np.any(np.isnan(log_w)) and np.allclose(np.exp(log_w).sum(-1), 1.0, rtol=1e-5)
    assert np.all(np.isfinite(np.asarray(mom.total)))


def test_masked_components_get_no_weight(x64):
    X = paper_like_data(20, 1, 4, seed=2)
    sm, cm = jnp.ones(20, bool), jnp.array([True, True, False, False, False])
    config = bgmm.BGMMConfig()
    pri = bgmm.default_priors(
        jnp.asarray(X), sm, cm, "full", covariance_prior=paper_covariance_prior(1, 4)
    )
    fit = jax.jit(bgmm.fit, static_argnames="config")
    result = fit(jax.random.key(0), jnp.asarray(X), pri, sm, cm, config=config)
    model = predictive.conditional_model(result.state, config, n_context=1)
    cond = predictive.condition(model, jnp.asarray([0.4]))
    assert np.all(np.isneginf(np.asarray(cond.log_weights[2:])))
    np.testing.assert_allclose(np.exp(cond.log_weights).sum(), 1.0)
    assert np.all(np.isfinite(np.asarray(predictive.weight_moments(model, cond).total)))
