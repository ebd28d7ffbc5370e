"""Entropy bounds: against Monte Carlo and SciPy, fast path against the plain path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import stats

from bpromp_jax import BayesianGaussianMixture, entropy, predictive
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data


def _random_gmm(rng, k, d, spread=2.0):
    weights = rng.dirichlet(np.ones(k))
    means = rng.normal(scale=spread, size=(k, d))
    a = rng.normal(size=(k, d, d)) / np.sqrt(d)
    covs = a @ np.swapaxes(a, -1, -2) + 0.2 * np.eye(d)
    return weights, means, covs


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    k=st.integers(1, 5),
    d=st.integers(1, 8),
    seed=st.integers(0, 10_000),
    spread=st.floats(0.0, 4.0),
)
def test_lower_bound_below_monte_carlo_below_upper_bound(x64, k, d, seed, spread):
    weights, means, covs = _random_gmm(np.random.default_rng(seed), k, d, spread)
    lower, upper = entropy.gmm_entropy_bounds(
        jnp.asarray(weights), jnp.asarray(means), jnp.asarray(covs)
    )
    mc, se = entropy.monte_carlo_entropy(
        jax.random.key(seed), jnp.asarray(weights), jnp.asarray(means), jnp.asarray(covs), 20_000
    )
    assert float(lower) <= float(mc) + 4 * float(se) + 1e-9  # 4 standard errors
    assert float(mc) - 4 * float(se) <= float(upper) + 1e-9


def test_monte_carlo_log_density_matches_scipy(x64):
    weights, means, covs = _random_gmm(np.random.default_rng(0), 3, 4)
    rng = np.random.default_rng(1)
    labels = rng.choice(3, p=weights, size=40_000)
    x = np.stack([rng.multivariate_normal(means[l], covs[l]) for l in labels[:4000]])
    log_p = np.log(
        sum(
            w * stats.multivariate_normal(m, c).pdf(x)
            for w, m, c in zip(weights, means, covs, strict=True)
        )
    )
    mc, se = entropy.monte_carlo_entropy(
        jax.random.key(3), jnp.asarray(weights), jnp.asarray(means), jnp.asarray(covs), 40_000
    )
    assert abs(float(mc) - (-log_p.mean())) < 4 * (float(se) + log_p.std() / np.sqrt(len(x)))


@pytest.mark.parametrize("d", [1, 5, 20])
def test_bounds_are_exact_for_one_component(x64, d):
    _, means, covs = _random_gmm(np.random.default_rng(d), 1, d)
    lower, upper = entropy.gmm_entropy_bounds(jnp.ones(1), jnp.asarray(means), jnp.asarray(covs))
    exact = stats.multivariate_normal(means[0], covs[0]).entropy()
    np.testing.assert_allclose([lower, upper], exact, rtol=1e-12)


def test_divergences_match_closed_forms(x64):
    _, means, covs = _random_gmm(np.random.default_rng(5), 2, 3)
    m1, m2, c1, c2 = means[0], means[1], covs[0], covs[1]
    # Bhattacharyya distance (alpha = 1/2) and KL, written out with numpy.
    c = 0.5 * (c1 + c2)
    dm = m1 - m2
    bhat = dm @ np.linalg.solve(c, dm) / 8 + 0.5 * np.log(
        np.linalg.det(c) / np.sqrt(np.linalg.det(c1) * np.linalg.det(c2))
    )
    kl = 0.5 * (
        np.trace(np.linalg.solve(c2, c1))
        + dm @ np.linalg.solve(c2, dm)
        - 3
        + np.log(np.linalg.det(c2) / np.linalg.det(c1))
    )
    args = [jnp.asarray(a) for a in (m1, c1, m2, c2)]
    np.testing.assert_allclose(entropy.chernoff_divergence(*args, 0.5), bhat, rtol=1e-12)
    np.testing.assert_allclose(entropy.kl_divergence(*args), kl, rtol=1e-12)


def _fitted_model(n, dc, dw, seed=0):
    X = paper_like_data(n, dc, dw, seed=seed)
    est = BayesianGaussianMixture(
        n_components=min(5, n - 1),
        covariance_prior=paper_covariance_prior(dc, dw),
        random_state=seed,
    ).fit(X)
    return predictive.conditional_model(est.state_, est.config_, n_context=dc)


@pytest.mark.parametrize(("dc", "dw"), [(1, 20), (2, 20), (3, 120)])
@pytest.mark.parametrize("alpha", [0.5, 0.3])
def test_fast_path_equals_plain_gaussian_mixture_bounds(x64, dc, dw, alpha):
    model = _fitted_model(30, dc, dw, seed=dc)
    contexts = jnp.asarray(np.random.default_rng(0).uniform(0.0, 1.2, size=(6, dc)))
    lower = entropy.epistemic_entropy(model, contexts, alpha=alpha, bound="lower")
    upper = entropy.epistemic_entropy(model, contexts, alpha=alpha, bound="upper")
    for i in range(len(contexts)):
        cond = predictive.condition(model, contexts[i])
        w, m, c = entropy.epistemic_gaussians(model, cond)
        ref_lower, ref_upper = entropy.gmm_entropy_bounds(w, m, c, alpha)
        np.testing.assert_allclose(lower[i], ref_lower, rtol=1e-8)
        np.testing.assert_allclose(upper[i], ref_upper, rtol=1e-8)
    assert np.all(np.asarray(lower) <= np.asarray(upper) + 1e-9)


def test_bounds_bracket_monte_carlo_on_a_fitted_model(x64):
    model = _fitted_model(12, 1, 20, seed=3)
    for c in [0.05, 0.4, 1.0]:
        cond = predictive.condition(model, jnp.asarray([c]))
        w, m, cov = entropy.epistemic_gaussians(model, cond)
        mc, se = entropy.monte_carlo_entropy(jax.random.key(1), w, m, cov, 20_000)
        lo = entropy.epistemic_entropy(model, jnp.asarray([[c]]), bound="lower")[0]
        hi = entropy.epistemic_entropy(model, jnp.asarray([[c]]), bound="upper")[0]
        assert float(lo) <= float(mc) + 4 * float(se) and float(mc) - 4 * float(se) <= float(hi)


def test_entropy_uses_the_weight_dimension_constant(x64):
    """Eq. 15 with D_w (docs/method.md, Sec. 6): one component gives the Gaussian entropy in D_w."""
    model = _fitted_model(2, 1, 20)  # K = min(5, N - 1) = 1
    c = jnp.asarray([[0.7]])
    cond = predictive.condition(model, c[0])
    _, _, cov = entropy.epistemic_gaussians(model, cond)
    exact = stats.multivariate_normal(np.zeros(20), np.asarray(cov[0])).entropy()
    np.testing.assert_allclose(entropy.epistemic_entropy(model, c)[0], exact, rtol=1e-10)


def test_entropy_is_finite_at_a_component_mean_and_in_float32():
    model = _fitted_model(40, 3, 120, seed=2)
    assert model.schur.dtype == jnp.float32
    grid = jnp.asarray(np.random.default_rng(0).uniform(size=(64, 3)), jnp.float32)
    grid = grid.at[0].set(model.context_means[0])  # delta^2 = 0 exactly
    h = jax.jit(entropy.epistemic_entropy)(model, grid)
    assert np.all(np.isfinite(np.asarray(h)))


def test_bad_options_are_rejected(x64):
    model = _fitted_model(10, 1, 4)
    with pytest.raises(ValueError, match="bound"):
        entropy.epistemic_entropy(model, jnp.zeros((2, 1)), bound="middle")
    with pytest.raises(ValueError, match="alpha"):
        entropy.epistemic_entropy(model, jnp.zeros((2, 1)), alpha=1.5)
