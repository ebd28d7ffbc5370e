"""Tests of the independent NumPy reference ``benchmarks/reference_entropy.py``, and of the JAX
implementation (``bpromp_jax.predictive`` / ``bpromp_jax.entropy``) against it.

Part 1 checks the reference itself with facts that do not come from its own code: the
pairwise-distance bounds bracket a Monte Carlo estimate, they are exact for one Gaussian, the
divergences match numerical integration, the conditional Student-t mixture equals the ratio of
the joint and marginal predictive densities, and the large-dof limit is Gaussian conditioning.
Part 2 compares the JAX module with the reference in float64 (rtol 1e-8).
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest
from scipy import integrate, stats
from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM
from threadpoolctl import threadpool_limits

from benchmarks import reference_entropy as ref
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data

MC_SE = 4.0  # Monte Carlo slack: standard errors


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """One OpenBLAS thread: on the 2-core shared CI machine the default 2 threads make each
    120 x 120 LAPACK call (NumPy's and JAX's CPU eigh/Cholesky alike) up to ~100x slower."""
    with threadpool_limits(1, user_api="blas"):
        yield


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def random_spd(rng: np.random.Generator, dim: int, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(dim, dim))
    return scale * (a @ a.T / dim + 0.05 * np.eye(dim))


def random_gmm(seed: int, dim: int, n_comp: int, spread: float):
    rng = np.random.default_rng(seed)
    weights = rng.dirichlet(np.ones(n_comp))
    means = spread * rng.normal(size=(n_comp, dim))
    covs = np.stack([random_spd(rng, dim, np.exp(rng.uniform(-1, 1))) for _ in range(n_comp)])
    return weights, means, covs


def random_attrs(seed: int, n_context: int, n_weights: int, n_comp: int, dof_excess, beta):
    """A fake fitted BGMM (dict of scikit-learn's attribute names)."""
    rng = np.random.default_rng(seed)
    d = n_context + n_weights
    return {
        "weights_": rng.dirichlet(np.ones(n_comp)),
        "means_": rng.normal(size=(n_comp, d)),
        "covariances_": np.stack([random_spd(rng, d) for _ in range(n_comp)]),
        "degrees_of_freedom_": d + np.broadcast_to(np.asarray(dof_excess, float), (n_comp,)),
        "mean_precision_": np.broadcast_to(np.asarray(beta, float), (n_comp,)).copy(),
    }


def fit_sklearn(n: int, n_context: int, n_weights: int, seed: int = 0) -> SklearnBGMM:
    X = paper_like_data(n, n_context, n_weights, seed=seed)
    est = SklearnBGMM(
        n_components=min(5, n - 1),
        covariance_prior=paper_covariance_prior(n_context, n_weights),
        random_state=0,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return est.fit(X)


# ---------------------------------------------------------------------------------------------
# Part 1: the reference itself
# ---------------------------------------------------------------------------------------------

GMM_CASES = [  # (seed, dimension, components, spread of the means)
    (0, 2, 1, 1.0),
    (1, 2, 3, 0.3),
    (2, 3, 5, 1.0),
    (3, 5, 2, 3.0),
    (4, 8, 4, 1.0),
    (5, 12, 5, 0.5),
    (6, 20, 3, 2.0),
    (7, 20, 5, 1.0),
]


@pytest.mark.parametrize(("seed", "dim", "n_comp", "spread"), GMM_CASES)
def test_bounds_bracket_monte_carlo(seed, dim, n_comp, spread):
    weights, means, covs = random_gmm(seed, dim, n_comp, spread)
    for alpha in (0.5, 0.3):
        lower, upper = ref.reference_gmm_entropy_bounds(weights, means, covs, alpha=alpha)
        assert lower <= upper + 1e-12
    lower, upper = ref.reference_gmm_entropy_bounds(weights, means, covs)
    mc, se = ref.monte_carlo_gmm_entropy(weights, means, covs, n_samples=20_000, seed=seed)
    assert se > 0
    assert lower - MC_SE * se <= mc <= upper + MC_SE * se, (lower, mc, upper, se)
    # Trivial bounds: max_i H(p_i) - ... <= H <= sum_i w_i H(p_i) + H(w); the pairwise upper
    # bound is never worse than the latter.
    h = np.array([ref.gaussian_entropy(c) for c in covs])
    assert upper <= weights @ h - weights @ np.log(weights) + 1e-10
    assert lower >= weights @ h - 1e-10  # H >= sum_i w_i H(p_i) (concavity), bound too


@pytest.mark.parametrize("dim", [1, 2, 7, 20])
def test_single_component_is_exact(dim):
    rng = np.random.default_rng(dim)
    mean = rng.normal(size=(1, dim))
    cov = random_spd(rng, dim)[None]
    lower, upper = ref.reference_gmm_entropy_bounds(np.ones(1), mean, cov)
    closed_form = 0.5 * dim * np.log(2 * np.pi * np.e) + 0.5 * np.log(np.linalg.det(cov[0]))
    scipy_entropy = stats.multivariate_normal(mean[0], cov[0]).entropy()
    np.testing.assert_allclose([lower, upper], closed_form, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(closed_form, scipy_entropy, rtol=1e-12, atol=1e-12)


def test_identical_components_give_the_component_entropy():
    rng = np.random.default_rng(3)
    cov = random_spd(rng, 4)
    weights = np.array([0.2, 0.5, 0.3])
    means = np.tile(rng.normal(size=4), (3, 1))
    lower, upper = ref.reference_gmm_entropy_bounds(weights, means, np.stack([cov] * 3))
    np.testing.assert_allclose([lower, upper], ref.gaussian_entropy(cov), rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.5, 0.3, 0.8])
def test_divergences_match_numerical_integration_1d(alpha):
    m1, s1, m2, s2 = 0.3, 0.7, -0.4, 1.6  # means, standard deviations

    def pdf(x, m, s):
        return stats.norm.pdf(x, m, s)

    # Eq. 16 is C_alpha(p_i || p_j) = -log int p_i^alpha p_j^(1 - alpha) (Kolchinsky & Tracey's
    # definition): the covariance mix (1 - alpha) Sigma_i + alpha Sigma_j comes from it.
    integral, _ = integrate.quad(
        lambda x: pdf(x, m1, s1) ** alpha * pdf(x, m2, s2) ** (1 - alpha), -30, 30
    )
    chernoff = ref.chernoff_divergence([m1], [[s1**2]], [m2], [[s2**2]], alpha)
    np.testing.assert_allclose(chernoff, -np.log(integral), rtol=1e-9)
    kl_num, _ = integrate.quad(
        lambda x: pdf(x, m1, s1) * (stats.norm.logpdf(x, m1, s1) - stats.norm.logpdf(x, m2, s2)),
        -30,
        30,
    )
    np.testing.assert_allclose(ref.kl_divergence([m1], [[s1**2]], [m2], [[s2**2]]), kl_num)


def test_kl_matches_monte_carlo_3d():
    rng = np.random.default_rng(11)
    m1, m2 = rng.normal(size=3), rng.normal(size=3)
    c1, c2 = random_spd(rng, 3), random_spd(rng, 3, 2.0)
    x = rng.multivariate_normal(m1, c1, size=200_000)
    diff = stats.multivariate_normal(m1, c1).logpdf(x) - stats.multivariate_normal(m2, c2).logpdf(x)
    se = diff.std(ddof=1) / np.sqrt(x.shape[0])
    assert abs(ref.kl_divergence(m1, c1, m2, c2) - diff.mean()) < MC_SE * se


def test_predictive_scale_is_the_inverse_of_bishops_precision():
    """PRML 10.81-10.82: precision (nu + 1 - d) beta / (1 + beta) W_k, W_k = precisions_/nu."""
    est = fit_sklearn(12, 2, 4)
    pred = ref.reference_predictive(est)
    d = est.means_.shape[1]
    for k in range(est.n_components):
        nu, beta = est.degrees_of_freedom_[k], est.mean_precision_[k]
        w_k = est.precisions_[k] / nu
        precision = (nu + 1 - d) * beta / (1 + beta) * w_k
        np.testing.assert_allclose(pred["scale"][k], np.linalg.inv(precision), rtol=1e-9)
        assert pred["dof"][k] == pytest.approx(nu + 1 - d)
    # dict and estimator inputs agree
    attrs = {name: getattr(est, name) for name in ref._ATTRS}
    np.testing.assert_array_equal(ref.reference_predictive(attrs)["scale"], pred["scale"])


@pytest.mark.parametrize(("n_context", "n_weights"), [(1, 3), (2, 4), (3, 2)])
def test_conditional_mixture_equals_joint_over_marginal(n_context, n_weights):
    """p(w | c) of Eqs. 6-10 equals p([c, w]) / p(c) for the predictive Student-t mixture."""
    attrs = random_attrs(n_context, n_context, n_weights, 3, [2.0, 5.0, 20.0], [0.5, 2.0, 8.0])
    pred = ref.reference_predictive(attrs)
    rng = np.random.default_rng(100 + n_context)
    for _ in range(3):
        c = rng.normal(size=n_context)
        cond = ref.reference_conditional(attrs, n_context, c)
        for _ in range(3):
            w = rng.normal(size=n_weights)
            x = np.concatenate([c, w])
            joint = sum(
                pred["weights"][k]
                * stats.multivariate_t(pred["loc"][k], pred["scale"][k], df=pred["dof"][k]).pdf(x)
                for k in range(3)
            )
            marginal = sum(
                pred["weights"][k]
                * stats.multivariate_t(
                    pred["loc"][k][:n_context],
                    pred["scale"][k][:n_context, :n_context],
                    df=pred["dof"][k],
                ).pdf(c)
                for k in range(3)
            )
            conditional = sum(
                cond["weights"][k]
                * stats.multivariate_t(cond["loc"][k], cond["scale"][k], df=cond["dof"][k]).pdf(w)
                for k in range(3)
            )
            np.testing.assert_allclose(conditional, joint / marginal, rtol=1e-9)


def test_conditional_weights_and_scale_decomposition():
    attrs = random_attrs(5, 2, 6, 4, [1.0, 3.0, 10.0, 0.5], 1.5)
    rng = np.random.default_rng(5)
    first_al = None
    for _ in range(5):
        cond = ref.reference_conditional(attrs, 2, rng.normal(scale=2.0, size=2))
        assert cond["weights"].sum() == pytest.approx(1.0, abs=1e-14)
        assert np.all(cond["weights"] >= 0)
        np.testing.assert_allclose(
            cond["scale_aleatoric"] + cond["scale_epistemic"], cond["scale"], rtol=1e-13
        )
        np.testing.assert_allclose(cond["dof"], cond["predictive_dof"] + 2)
        assert np.all(cond["delta2"] >= 0)
        if first_al is None:
            first_al = cond["scale_aleatoric"]
        np.testing.assert_array_equal(cond["scale_aleatoric"], first_al)  # independent of c


def test_large_dof_limit_is_gaussian_conditioning():
    n_context, n_weights = 2, 4
    rng = np.random.default_rng(8)
    c = rng.normal(size=n_context)
    errors = []
    for big in (1e2, 1e4, 1e6, 1e8):
        attrs = random_attrs(8, n_context, n_weights, 3, big, big)
        cond = ref.reference_conditional(attrs, n_context, c)
        loc_err = cov_err = 0.0
        resp = np.empty(3)
        for k in range(3):
            m, s = attrs["means_"][k], attrs["covariances_"][k]
            s_cc, s_wc = s[:n_context, :n_context], s[n_context:, :n_context]
            gauss_loc = m[n_context:] + s_wc @ np.linalg.solve(s_cc, c - m[:n_context])
            gauss_cov = s[n_context:, n_context:] - s_wc @ np.linalg.solve(s_cc, s_wc.T)
            nu_p = cond["dof"][k]
            t_cov = nu_p / (nu_p - 2) * cond["scale"][k]  # covariance of the conditional t
            loc_err = max(loc_err, np.max(np.abs(cond["loc"][k] - gauss_loc)))
            cov_err = max(cov_err, np.max(np.abs(t_cov - gauss_cov)) / np.max(np.abs(gauss_cov)))
            resp[k] = attrs["weights_"][k] * stats.multivariate_normal(m[:n_context], s_cc).pdf(c)
        resp /= resp.sum()
        errors.append((loc_err, cov_err, np.max(np.abs(cond["weights"] - resp))))
    errors = np.array(errors)
    assert np.all(errors[:, 0] < 1e-12)  # Eq. 9 is the Gaussian formula at any dof
    assert np.all(np.diff(errors[:, 1:], axis=0) < 0)  # the rest converges ...
    assert np.all(errors[-1, 1:] < 1e-6)  # ... to Gaussian conditioning
    assert errors[0, 1] > 1e-3  # and is not Gaussian at moderate dof


def test_dof_rule_drops_infinite_variance_components():
    # D_c = 1: nu' = nu - d + 2; excess 0 -> nu' = 2 (dropped), 0.4 -> 2.4 (dropped), 5 -> 7.
    attrs = random_attrs(9, 1, 3, 3, [0.0, 0.4, 5.0], 1.0)
    weights, _, covs, kept = ref.reference_epistemic_gmm(attrs, 1, np.array([0.5]))
    np.testing.assert_array_equal(kept, [2])
    np.testing.assert_allclose(weights, [1.0])
    cond = ref.reference_conditional(attrs, 1, np.array([0.5]))
    nu_p = cond["dof"][2]
    np.testing.assert_allclose(
        covs[0], nu_p / (nu_p - 2) * cond["delta2"][2] / nu_p * cond["schur"][2]
    )
    assert np.isfinite(ref.reference_entropy(attrs, 1, np.array([0.5])))
    # none qualifies: keep only the largest dof
    attrs = random_attrs(9, 1, 3, 3, [0.1, 0.45, 0.3], 1.0)
    weights, _, _, kept = ref.reference_epistemic_gmm(attrs, 1, np.array([0.5]))
    np.testing.assert_array_equal(kept, [1])
    # a looser margin keeps all three; weights are the renormalised conditional weights
    weights, _, _, kept = ref.reference_epistemic_gmm(attrs, 1, np.array([0.5]), dof_margin=0.0)
    np.testing.assert_array_equal(kept, [0, 1, 2])
    cond = ref.reference_conditional(attrs, 1, np.array([0.5]))
    np.testing.assert_allclose(weights, cond["weights"], rtol=1e-13)


def test_delta_floor_at_a_component_mean():
    attrs = random_attrs(10, 2, 3, 1, 5.0, 1.0)
    c = attrs["means_"][0, :2].copy()
    _, _, covs, _ = ref.reference_epistemic_gmm(attrs, 2, c, delta_floor=1e-12)
    cond = ref.reference_conditional(attrs, 2, c)
    nu_p = cond["dof"][0]
    np.testing.assert_allclose(covs[0], 1e-12 / (nu_p - 2) * cond["schur"][0])
    assert np.isfinite(ref.reference_entropy(attrs, 2, c))


def test_reference_rejects_bad_input():
    attrs = random_attrs(0, 1, 2, 2, 3.0, 1.0)
    with pytest.raises(ValueError, match="bound"):
        ref.reference_entropy(attrs, 1, [0.0], bound="middle")
    with pytest.raises(ValueError, match="shape"):
        ref.reference_conditional(attrs, 1, [0.0, 1.0])


@functools.cache
def _fitted_1d():
    return fit_sklearn(10, 1, 20, seed=0)


@pytest.mark.parametrize("c", [-0.2, 0.3, 0.55, 0.9, 1.4])
def test_fitted_model_bounds_bracket_monte_carlo(c):
    """scikit-learn fit, D_c = 1, D_w = 20, N = 10, K = 5 (paper's prior)."""
    est = _fitted_1d()
    context = np.array([c])
    weights, means, covs, kept = ref.reference_epistemic_gmm(est, 1, context)
    cond = ref.reference_conditional(est, 1, context)
    assert np.all(cond["dof"][kept] > 2.5)
    assert cond["weights"].sum() == pytest.approx(1.0)
    lower = ref.reference_entropy(est, 1, context, bound="lower")
    upper = ref.reference_entropy(est, 1, context, bound="upper")
    assert (lower, upper) == pytest.approx(ref.reference_gmm_entropy_bounds(weights, means, covs))
    mc, se = ref.monte_carlo_gmm_entropy(weights, means, covs, n_samples=20_000, seed=1)
    assert lower - MC_SE * se <= mc <= upper + MC_SE * se, (lower, mc, upper, se)


def test_fitted_model_entropy_grows_away_from_data():
    est = _fitted_1d()
    h = [ref.reference_entropy(est, 1, np.array([c])) for c in (0.5, 3.0, 10.0)]
    assert np.all(np.isfinite(h))
    assert h[0] < h[1] < h[2]


# ---------------------------------------------------------------------------------------------
# Part 2: the JAX implementation against the reference (float64, rtol 1e-8)
# ---------------------------------------------------------------------------------------------

RTOL = 1e-8
_SLOW = pytest.mark.slow
JAX_CASES = [  # (D_c, D_w, N)
    (1, 20, 10),
    (2, 20, 10),
    (3, 20, 10),
    pytest.param(1, 120, 10, marks=_SLOW),
    pytest.param(2, 120, 10, marks=_SLOW),
    pytest.param(3, 120, 10, marks=_SLOW),
    pytest.param(3, 120, 40, marks=_SLOW),
]


@pytest.fixture(scope="module")
def jax_impl():
    """The JAX side of Part 2."""
    import jax

    import bpromp_jax
    from bpromp_jax import entropy, predictive

    return jax, bpromp_jax, predictive, entropy


@functools.cache
def _jax_fit(n_context: int, n_weights: int, n: int, seed: int | None = None):
    import jax

    from bpromp_jax import BayesianGaussianMixture

    seed = n_context + n_weights + n if seed is None else seed
    X = paper_like_data(n, n_context, n_weights, seed=seed)
    with jax.enable_x64(True), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = BayesianGaussianMixture(
            n_components=min(5, n - 1),
            covariance_prior=paper_covariance_prior(n_context, n_weights),
            random_state=0,
        ).fit(X)
    return est


def _contexts(n_context: int, n: int = 20) -> np.ndarray:
    if n_context == 1:
        return np.linspace(-0.1, 1.2, n)[:, None]
    return np.random.default_rng(n_context).uniform(-0.1, 1.2, size=(n, n_context))


@pytest.mark.parametrize(("n_context", "n_weights", "n"), JAX_CASES)
def test_jax_entropy_matches_reference(jax_impl, n_context, n_weights, n):
    jax, _, predictive, entropy = jax_impl
    est = _jax_fit(n_context, n_weights, n)
    contexts = _contexts(n_context)
    # Reference: the epistemic GMM once per context, then both bounds for each alpha (the
    # composition reference_entropy performs; checked against it at the first context).
    gmms = [ref.reference_epistemic_gmm(est, n_context, c)[:3] for c in contexts]
    want = {
        alpha: np.array([ref.reference_gmm_entropy_bounds(*g, alpha=alpha) for g in gmms])
        for alpha in (0.5, 0.3)
    }
    for j, bound in enumerate(("lower", "upper")):
        direct = ref.reference_entropy(est, n_context, contexts[0], alpha=0.3, bound=bound)
        assert direct == pytest.approx(want[0.3][0, j], rel=1e-14)
    with jax.enable_x64(True):
        model = predictive.conditional_model(est.state_, est.config_, n_context=n_context)
        for j, bound in enumerate(("lower", "upper")):
            for alpha in (0.5, 0.3):
                h_jax = np.asarray(
                    entropy.epistemic_entropy(model, contexts, alpha=alpha, bound=bound)
                )
                assert h_jax.dtype == np.float64
                np.testing.assert_allclose(
                    h_jax, want[alpha][:, j], rtol=RTOL, err_msg=f"{bound} alpha={alpha}"
                )


@pytest.mark.parametrize(
    ("n_context", "n_weights", "n", "seed"),
    [(1, 20, 10, None), (1, 20, 10, 1), pytest.param(3, 120, 10, None, marks=_SLOW)],
)
def test_jax_conditional_and_epistemic_gmm_match_reference(jax_impl, n_context, n_weights, n, seed):
    """Seed 1 leaves one component (almost) empty: nu' ~ 2, dropped by the dof rule."""
    jax, _, predictive, entropy = jax_impl
    est = _jax_fit(n_context, n_weights, n, seed)
    if seed == 1:
        assert np.min(est.degrees_of_freedom_ - (n_context + n_weights)) < 0.5
    contexts = _contexts(n_context, 5)
    with jax.enable_x64(True):
        model = predictive.conditional_model(est.state_, est.config_, n_context=n_context)
        conds = predictive.conditional(model, contexts)
        for b, c in enumerate(contexts):
            r = ref.reference_conditional(est, n_context, c)
            np.testing.assert_allclose(np.exp(conds.log_weights[b]), r["weights"], RTOL, 1e-14)
            np.testing.assert_allclose(conds.means[b], r["loc"], RTOL, 1e-12)
            np.testing.assert_allclose(conds.dofs[b], r["dof"], RTOL)
            np.testing.assert_allclose(conds.mahalanobis[b], r["delta2"], RTOL)
            cond_b = jax.tree.map(lambda a, b=b: a[b], conds)
            total, al, ep = predictive.scale_matrices(model, cond_b)
            for got, want in ((total, "scale"), (al, "scale_aleatoric"), (ep, "scale_epistemic")):
                atol = 1e-12 * np.max(np.abs(r[want]))
                np.testing.assert_allclose(got, r[want], RTOL, atol, err_msg=want)
            weights, means, covs = entropy.epistemic_gaussians(model, cond_b)
            rw, rm, rc, kept = ref.reference_epistemic_gmm(est, n_context, c)
            weights = np.asarray(weights)
            np.testing.assert_array_equal(np.flatnonzero(weights > 0), kept)
            np.testing.assert_allclose(weights[kept], rw, RTOL, 1e-14)
            np.testing.assert_allclose(np.asarray(means)[kept], rm, RTOL, 1e-12)
            np.testing.assert_allclose(np.asarray(covs)[kept], rc, RTOL, 1e-12 * np.max(np.abs(rc)))
        h_jax = np.asarray(entropy.epistemic_entropy(model, contexts))
    h_ref = [ref.reference_entropy(est, n_context, c) for c in contexts]
    np.testing.assert_allclose(h_jax, h_ref, rtol=RTOL)


@pytest.mark.parametrize(("seed", "dim", "n_comp", "spread"), GMM_CASES)
def test_jax_plain_gmm_bounds_match_reference(jax_impl, seed, dim, n_comp, spread):
    jax, _, _, entropy = jax_impl
    weights, means, covs = random_gmm(seed, dim, n_comp, spread)
    with jax.enable_x64(True):
        for alpha in (0.5, 0.3):
            got = entropy.gmm_entropy_bounds(weights, means, covs, alpha=alpha)
            want = ref.reference_gmm_entropy_bounds(weights, means, covs, alpha=alpha)
            np.testing.assert_allclose(np.array(got, dtype=float), want, rtol=RTOL)


@pytest.mark.parametrize(
    ("n_context", "n_weights", "n"), [(2, 20, 10), pytest.param(3, 120, 10, marks=_SLOW)]
)
def test_jax_float32_close_to_reference(jax_impl, n_context, n_weights, n):
    """Float32 (JAX's default): finite and close to the float64 reference."""
    _, _, predictive, entropy = jax_impl
    est = _jax_fit(n_context, n_weights, n)
    contexts = _contexts(n_context)
    state32 = type(est.state_)(
        *(
            np.asarray(a).astype(np.float32)
            if np.issubdtype(np.asarray(a).dtype, np.floating)
            else np.asarray(a)
            for a in est.state_
        )
    )
    model = predictive.conditional_model(state32, est.config_, n_context=n_context)
    h32 = np.asarray(entropy.epistemic_entropy(model, contexts.astype(np.float32)))
    assert h32.dtype == np.float32
    assert np.all(np.isfinite(h32))
    h_ref = np.array([ref.reference_entropy(est, n_context, c) for c in contexts])
    np.testing.assert_allclose(h32, h_ref, rtol=1e-4, atol=1e-3)
