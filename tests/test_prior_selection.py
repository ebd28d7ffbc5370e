"""``mean_precision_prior="auto"``: the full evidence lower bound and the choice of beta_0.

The full bound is checked against references computed here with NumPy/SciPy: the closed-form
log marginal likelihood of the Normal-Wishart model (K = 1, where the variational posterior is
exact) and PRML 10.71-10.77 written from the sufficient statistics (any K, any q). The choice is
checked against a loop of separate fits, under jit and vmap with padded rows, in float32, and
through the strategies, the estimator, the session and the console script.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.special import betaln, digamma, gammaln, multigammaln

from bpromp_jax import BayesianProMP, acquisition, bgmm, cli, strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from bpromp_jax.session import TeachingSession
from tests.helpers import blobs, paper_like_data

GRID = bgmm.MEAN_PRECISION_GRID
fit_jit = jax.jit(bgmm.fit, static_argnames="config")
bound_jit = jax.jit(bgmm.fit_full_lower_bound, static_argnames="config")
select_jit = jax.jit(bgmm.fit_select_mean_precision, static_argnames=("config", "grid"))
fit_model_jit = jax.jit(acquisition.fit_model, static_argnames="config")
# a jit of its own: tests/test_acquisition.py counts the compiled programs of acquisition_step
step_jit = jax.jit(acquisition.acquisition_step.__wrapped__, static_argnames="config")
DIRICHLET = bgmm.BGMMConfig(weight_concentration_prior_type="dirichlet_distribution")


# ----------------------------------------------------------------------------------------------
# Independent references
# ----------------------------------------------------------------------------------------------


def log_marginal_likelihood(X, beta0, m0, nu0, cov0) -> float:
    """log p(X) of x_n ~ N(mu, Lambda^{-1}), (mu, Lambda) ~ NW(m0, beta0, W0 = cov0^{-1}, nu0)
    (Murphy 2007, "Conjugate Bayesian analysis of the Gaussian distribution", Eq. 266)."""
    n, d = X.shape
    xbar = X.mean(axis=0)
    scatter = (X - xbar).T @ (X - xbar)
    beta_n, nu_n = beta0 + n, nu0 + n
    cov_n = cov0 + scatter + beta0 * n / beta_n * np.outer(xbar - m0, xbar - m0)
    return (
        -0.5 * n * d * np.log(np.pi)
        + multigammaln(0.5 * nu_n, d)
        - multigammaln(0.5 * nu0, d)
        + 0.5 * nu0 * np.linalg.slogdet(cov0)[1]
        - 0.5 * nu_n * np.linalg.slogdet(cov_n)[1]
        + 0.5 * d * np.log(beta0 / beta_n)
    )


def bishop_bound(X, resp, state, priors, weight_type) -> float:
    """PRML 10.70 as the sum of 10.71-10.77 from N_k, xbar_k, S_k (NumPy); K = resp's columns,
    the state's first K components."""
    X, r = np.asarray(X, float), np.asarray(resp, float)
    d = X.shape[1]
    k = r.shape[1]
    s = jax.tree.map(lambda a: np.asarray(a, float), state)
    a, b, beta, m, nu = (
        s.weight_concentration_a[:k],
        s.weight_concentration_b[:k],
        s.mean_precision[:k],
        s.means[:k],
        s.degrees_of_freedom[:k],
    )
    W = np.linalg.inv(s.covariances[:k] * nu[:, None, None])  # covariances_ = W^{-1} / nu
    beta0, m0, nu0 = (
        float(priors.mean_precision),
        np.asarray(priors.mean),
        priors.degrees_of_freedom,
    )
    cov0 = np.asarray(priors.covariance, float)
    nu0, W0 = float(nu0), np.linalg.inv(cov0)
    g0 = float(priors.weight_concentration)

    def log_b(w, v):  # PRML B.79
        return -0.5 * v * np.linalg.slogdet(w)[1] - 0.5 * v * d * np.log(2) - multigammaln(v / 2, d)

    nk = r.sum(0)
    xk = r.T @ X / nk[:, None]
    sk = np.einsum("nk,nki,nkj->kij", r, X[:, None] - xk, X[:, None] - xk) / nk[:, None, None]
    e_log_lam = np.array(
        [
            digamma((nu[j] - np.arange(d)) / 2).sum() + d * np.log(2) + np.linalg.slogdet(W[j])[1]
            for j in range(k)
        ]
    )
    if weight_type == "dirichlet_distribution":
        e_log_pi = digamma(a) - digamma(a.sum())
        log_p_pi = gammaln(k * g0) - k * gammaln(g0) + (g0 - 1) * e_log_pi.sum()
        log_q_pi = gammaln(a.sum()) - gammaln(a).sum() + ((a - 1) * e_log_pi).sum()
    else:  # stick breaking: v_k ~ Beta(1, gamma), q(v_k) = Beta(a_k, b_k)
        e_log_v, e_log_1mv = digamma(a) - digamma(a + b), digamma(b) - digamma(a + b)
        e_log_pi = e_log_v + np.concatenate([[0.0], np.cumsum(e_log_1mv)[:-1]])
        log_p_pi = np.sum(-betaln(1.0, g0) + (g0 - 1) * e_log_1mv)
        log_q_pi = np.sum(-betaln(a, b) + (a - 1) * e_log_v + (b - 1) * e_log_1mv)
    total = 0.0
    for j in range(k):
        dx, dm = xk[j] - m[j], m[j] - m0
        total += (
            0.5
            * nk[j]
            * (  # 10.71
                e_log_lam[j]
                - d / beta[j]
                - nu[j] * np.trace(sk[j] @ W[j])
                - nu[j] * dx @ W[j] @ dx
                - d * np.log(2 * np.pi)
            )
        )
        total += 0.5 * (  # 10.74
            d * np.log(beta0 / (2 * np.pi))
            + e_log_lam[j]
            - d * beta0 / beta[j]
            - beta0 * nu[j] * dm @ W[j] @ dm
        )
        total += log_b(W0, nu0) + 0.5 * (nu0 - d - 1) * e_log_lam[j]
        total -= 0.5 * nu[j] * np.trace(cov0 @ W[j])
        entropy_lam = -log_b(W[j], nu[j]) - 0.5 * (nu[j] - d - 1) * e_log_lam[j] + 0.5 * nu[j] * d
        total -= (  # 10.77
            0.5 * e_log_lam[j] + 0.5 * d * np.log(beta[j] / (2 * np.pi)) - 0.5 * d - entropy_lam
        )
    total += np.sum(r * e_log_pi)  # 10.72
    total += log_p_pi - log_q_pi  # 10.73, 10.76
    total -= np.sum(np.where(r > 0, r * np.log(np.where(r > 0, r, 1.0)), 0.0))  # 10.75
    return float(total)


# ----------------------------------------------------------------------------------------------
# The full lower bound
# ----------------------------------------------------------------------------------------------


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    seed=st.integers(0, 10_000),
    d=st.integers(1, 3),
    n=st.integers(1, 24),
    log_beta0=st.floats(-4.0, 1.0),
    offset=st.floats(-3.0, 3.0),
)
def test_one_component_bound_is_the_log_marginal_likelihood(x64, seed, d, n, log_beta0, offset):
    """K = 1, Dirichlet distribution: q is the exact posterior, so the full bound is log p(X)
    (rows padded to 32 with NaN; reg_covar = 0, a mean prior away from the data mean)."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d)) * rng.uniform(0.3, 3.0, size=d) + rng.normal(size=d)
    a = rng.normal(size=(d, d))
    cov0 = a @ a.T + 0.5 * np.eye(d)
    m0, nu0, beta0 = X.mean(0) + offset, d - 1 + rng.uniform(0.5, 4.0), 10.0**log_beta0
    Xp = np.concatenate([X, np.full((32 - n, d), np.nan)])
    sm, cm = jnp.arange(32) < n, jnp.ones(1, bool)
    priors = bgmm.default_priors(
        jnp.asarray(Xp),
        sm,
        cm,
        mean_precision_prior=beta0,
        mean_prior=m0,
        degrees_of_freedom_prior=nu0,
        covariance_prior=cov0,
        reg_covar=0.0,
    )
    result = fit_jit(jax.random.key(seed), jnp.asarray(Xp), priors, sm, cm, config=DIRICHLET)
    got = float(bound_jit(jnp.asarray(Xp), result.state, priors, sm, config=DIRICHLET))
    expected = log_marginal_likelihood(X, beta0, m0, nu0, cov0)
    np.testing.assert_allclose(got, expected, rtol=1e-9)


@pytest.mark.parametrize("weight_type", bgmm.WEIGHT_PRIOR_TYPES)
def test_bound_is_bishops_for_any_responsibilities_and_state(x64, weight_type):
    """K = 3 (and a masked fourth slot), a state from one set of responsibilities and q(Z)
    from another: every term of PRML 10.70 against its statistics form."""
    rng = np.random.default_rng(1)
    X = blobs(40, d=3, k=3, seed=2)
    config = bgmm.BGMMConfig(weight_concentration_prior_type=weight_type)
    sm, cm = jnp.ones(40, bool), jnp.arange(4) < 3
    priors = bgmm.default_priors(
        jnp.asarray(X),
        sm,
        cm,
        mean_precision_prior=0.3,
        mean_prior=np.ones(3),
        degrees_of_freedom_prior=4.5,
        covariance_prior=np.diag([1.0, 2.0, 0.5]),
    )
    resp_state = np.concatenate([rng.dirichlet(np.ones(3), 40), np.zeros((40, 1))], axis=1)
    state = bgmm.m_step(jnp.asarray(X), jnp.asarray(resp_state), priors, cm, config)
    resp = rng.dirichlet(np.full(3, 0.5), 40)
    log_resp = np.concatenate([np.log(resp), np.full((40, 1), -np.inf)], axis=1)
    got = bgmm.full_lower_bound(jnp.asarray(X), state, priors, jnp.asarray(log_resp), sm, config)
    expected = bishop_bound(X, resp, state, priors, weight_type)
    np.testing.assert_allclose(float(got), expected, rtol=1e-8)


@pytest.mark.parametrize("weight_type", bgmm.WEIGHT_PRIOR_TYPES)
def test_scikit_learns_bound_drops_only_constants_and_they_depend_on_beta0(x64, weight_type):
    """Along a VB run, full bound - scikit-learn's bound is the same at every iteration (the
    dropped terms do not depend on q), and it changes with beta_0 (so only the full bound
    compares fits under different priors). reg_covar = 0: with it the M step is that of
    S_k + reg_covar I, not of the data, and the difference drifts by ~1e-7 relative."""
    X = jnp.asarray(blobs(60, d=2, k=3, seed=3))
    config = bgmm.BGMMConfig(weight_concentration_prior_type=weight_type)
    sm, cm = bgmm.default_masks(60, 3)
    offsets = []
    for beta0 in (0.01, 1.0):
        priors = bgmm.default_priors(X, sm, cm, mean_precision_prior=beta0, reg_covar=0.0)
        resp = jax.nn.one_hot(jnp.arange(60) % 3, 3, dtype=X.dtype)
        state = bgmm.m_step(X, resp, priors, cm, config)
        diffs = []
        for _ in range(6):
            _, log_resp = bgmm.e_step(X, state, sm, config)
            state = bgmm.m_step(X, bgmm.responsibilities(log_resp, sm), priors, cm, config)
            full = bgmm.full_lower_bound(X, state, priors, log_resp, sm, config)
            diffs.append(float(full - bgmm.lower_bound(state, log_resp, sm, config)))
        np.testing.assert_allclose(diffs, diffs[0], rtol=0, atol=1e-9 * abs(diffs[0]))
        offsets.append(diffs[0])
    assert abs(offsets[0] - offsets[1]) > 1.0


def test_full_bound_refuses_other_covariance_types():
    X = jnp.ones((4, 2))
    state = bgmm.BGMMState(*[None] * 8)
    with pytest.raises(ValueError, match="full"):
        bgmm.full_lower_bound(X, state, None, None, None, bgmm.BGMMConfig(covariance_type="diag"))


# ----------------------------------------------------------------------------------------------
# The choice
# ----------------------------------------------------------------------------------------------


def _separate_fits(X, n_demos, prior, config, key):
    """Full bounds and fits of separate fits at each grid value (the compiled entry point:
    beta_0 as data, one program for the grid)."""
    configs = [dataclasses.replace(config, mean_precision_prior=v) for v in GRID]
    fits = [acquisition.fit_model_compiled(key, X, n_demos, prior, config=c)[1] for c in configs]
    return np.array([float(f.full_lower_bounds[0]) for f in fits]), fits


def test_auto_is_the_argmax_of_separate_fits(x64):
    """Blobs far apart relative to their spread pull beta_0 below 1: the choice is inside the
    grid, and it is the fit a loop of separate fits ranks first by the full bound."""
    X = jnp.asarray(blobs(30, d=3, k=3, seed=5, spread=4.0))
    prior = jnp.eye(3)
    config = acquisition.AcquisitionConfig(n_context=1, mean_precision_prior="auto")
    key = jax.random.key(7)
    compiled = acquisition._fit_model_traced_prior
    before = compiled._cache_size()
    bounds, fits = _separate_fits(X, 30, prior, config, key)
    assert compiled._cache_size() - before <= 1  # beta_0 as data: one program for the grid
    best = int(np.argmax(bounds))
    assert 0 < best < len(GRID) - 1, bounds  # an interior choice: the argmax matters
    _, auto = fit_model_jit(key, X, 30, prior, config=config)
    assert float(auto.mean_precision_prior) == GRID[best]
    np.testing.assert_allclose(auto.full_lower_bounds, bounds, rtol=1e-10)
    for name in ("means", "covariances", "weight_concentration_a", "degrees_of_freedom"):
        got, want = getattr(auto.state, name), getattr(fits[best].state, name)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=name)
    assert int(auto.n_iter) == int(fits[best].n_iter)
    # the separate fits are those of beta_0 as a compile-time constant (``fit_model``)
    for i in (best, len(GRID) - 1):
        fixed = dataclasses.replace(config, mean_precision_prior=GRID[i])
        _, static = fit_model_jit(key, X, 30, prior, config=fixed)
        assert float(fits[i].mean_precision_prior) == GRID[i]
        np.testing.assert_allclose(fits[i].full_lower_bounds, static.full_lower_bounds, rtol=1e-10)
        np.testing.assert_allclose(fits[i].state.means, static.state.means, rtol=1e-9, atol=1e-12)
    # the core function directly: the same choice
    sm, cm = bgmm.default_masks(30, 5)
    priors = bgmm.default_priors(X, sm, cm, covariance_prior=prior)
    sel = select_jit(key, X, priors, sm, cm, config=config.bgmm, grid=GRID)
    assert int(sel.index) == best and float(sel.mean_precision_prior) == GRID[best]


def test_auto_under_jit_and_vmap_with_padded_rows(x64):
    """Repetitions of different N (2, 5, 9) in one vmapped call, rows past N NaN, K =
    min(5, N - 1): each equals its unpadded single fit."""
    n_max, sizes = 9, [2, 5, 9]
    data = np.stack([paper_like_data(n_max, 1, 4, seed=s) for s in range(3)])
    padded = data.copy()
    for r, n in enumerate(sizes):
        padded[r, n:] = np.nan
    prior = jnp.asarray(paper_covariance_prior(1, 4))
    config = acquisition.AcquisitionConfig(n_context=1, mean_precision_prior="auto")
    keys = jax.random.split(jax.random.key(3), 3)

    def one(k, x, n):
        return acquisition.fit_model(k, x, n, prior, config)

    models, fits = jax.jit(jax.vmap(one))(keys, jnp.asarray(padded), jnp.asarray(sizes))
    for r, n in enumerate(sizes):
        model, single = fit_model_jit(keys[r], jnp.asarray(data[r, :n]), n, prior, config=config)
        k = min(5, n - 1)
        assert float(fits.mean_precision_prior[r]) == float(single.mean_precision_prior)
        np.testing.assert_allclose(fits.full_lower_bounds[r], single.full_lower_bounds, rtol=1e-9)
        np.testing.assert_allclose(fits.state.means[r, :k], single.state.means[:k], rtol=1e-9)
        np.testing.assert_allclose(models.context_means[r, :k], model.context_means[:k], rtol=1e-9)


def test_auto_in_float32_stays_finite():
    """Float32, paper-shaped data (D_c = 1, 20 weights), three repetitions of N = 3, 8, 12 in
    one vmapped call: every grid value's bound and the chosen fit are finite, and the chosen
    fit's float32 bound is its float64 value to float32 accuracy."""
    sizes = [3, 8, 12]
    data = np.stack([paper_like_data(16, 1, 20, seed=s) for s in range(3)])
    prior = paper_covariance_prior(1, 20)
    config = acquisition.AcquisitionConfig(n_context=1, mean_precision_prior="auto")
    keys = jax.random.split(jax.random.key(0), 3)
    p32 = jnp.asarray(prior, jnp.float32)
    _, f32 = jax.jit(jax.vmap(lambda k, x, n: acquisition.fit_model(k, x, n, p32, config)))(
        keys, jnp.asarray(data, jnp.float32), jnp.asarray(sizes)
    )
    assert f32.full_lower_bounds.dtype == jnp.float32 and f32.full_lower_bounds.shape == (3, 5)
    assert np.all(np.isfinite(f32.full_lower_bounds))
    floats = [leaf for leaf in jax.tree.leaves(f32.state) if leaf.dtype == jnp.float32]
    assert all(np.all(np.isfinite(leaf)) for leaf in floats)
    with jax.enable_x64(True):
        for r, n in enumerate(sizes):
            X = jnp.asarray(data[r])
            sm, cm = jnp.arange(16) < n, jnp.arange(5) < min(5, n - 1)
            state = jax.tree.map(
                lambda a, r=r: jnp.asarray(a[r], jnp.float64) if a.dtype == jnp.float32 else a[r],
                f32.state,
            )
            priors = bgmm.default_priors(
                X, sm, cm, covariance_prior=prior, mean_precision_prior=f32.mean_precision_prior[r]
            )
            exact = bound_jit(X, state, priors, sm, config=config.bgmm)
            i = int(np.argmax(np.asarray(f32.full_lower_bounds[r])))
            np.testing.assert_allclose(f32.full_lower_bounds[r, i], exact, rtol=1e-5)


def test_acquisition_step_and_strategies_use_the_chosen_prior(x64):
    X = jnp.asarray(blobs(30, d=3, k=3, seed=5, spread=4.0))
    prior = jnp.eye(3)
    grid = jnp.linspace(-5.0, 5.0, 7)[:, None]
    key = jax.random.key(7)
    config = acquisition.AcquisitionConfig(n_context=1, mean_precision_prior="auto")
    bounds, _ = _separate_fits(X, 30, prior, config, key)
    step = step_jit(key, X, 30, grid, jnp.zeros(7, bool), prior, config=config)
    assert float(step.mean_precision_prior) == GRID[int(np.argmax(bounds))] < 1.0
    fixed = acquisition.AcquisitionConfig(
        n_context=1, mean_precision_prior=GRID[int(np.argmax(bounds))]
    )
    model_fixed, _ = fit_model_jit(key, X, 30, prior, config=fixed)
    for cls in (strategies.Ours, strategies.Random, strategies.OursDensity):
        s = cls(n_context=1, mean_precision_prior="auto")
        assert s.acquisition_config.mean_precision_prior == "auto"
        assert hash(s) == hash(
            cls(n_context=1, mean_precision_prior="auto", mean_precision_grid=list(GRID))
        )
        model = s.fit(key, X, 30, prior)
        np.testing.assert_allclose(model.context_means, model_fixed.context_means, rtol=1e-9)


@pytest.mark.parametrize(
    "bad", [0, 0.0, -1.0, float("nan"), float("inf"), True, "Auto", "x", [1.0]]
)
def test_bad_mean_precision_prior_is_refused_naming_it(bad):
    with pytest.raises(ValueError, match="mean_precision_prior"):
        acquisition.AcquisitionConfig(n_context=1, mean_precision_prior=bad)
    with pytest.raises(ValueError, match="mean_precision_prior"):
        strategies.Ours(n_context=1, mean_precision_prior=bad)
    with pytest.raises(ValueError, match="mean_precision_prior"):
        BayesianProMP(mean_precision_prior=bad).fit(np.ones((3, 1)), np.ones((3, 10, 1)))


@pytest.mark.parametrize("grid", [(), (1.0, 0.0), (1.0, float("nan")), ("a",)])
def test_bad_grid_is_refused(grid):
    with pytest.raises(ValueError, match="mean_precision_grid"):
        acquisition.AcquisitionConfig(
            n_context=1, mean_precision_prior="auto", mean_precision_grid=grid
        )


# ----------------------------------------------------------------------------------------------
# The estimator, the session and the console script
# ----------------------------------------------------------------------------------------------


def _demos(n=10, seed=0):
    """1-D contexts in two groups at the ends of the box, trajectories far from their mean."""
    rng = np.random.default_rng(seed)
    c = np.concatenate([rng.uniform(0.05, 0.15, n // 2), rng.uniform(0.9, 1.0, n - n // 2)])
    t = np.linspace(0, 1, 30)
    tr = 3.0 * np.sign(c - 0.5)[:, None] * np.sin(np.pi * t)[None] + 0.01 * rng.normal(size=(n, 30))
    return c[:, None], tr[:, :, None]


def test_estimator_auto_is_the_argmax_of_separate_estimators(x64):
    c, tr = _demos()
    kw = dict(n_basis=4, random_state=0)
    auto = BayesianProMP(mean_precision_prior="auto", **kw).fit(c, tr)
    bounds, fitted = [], []
    before = acquisition._fit_model_traced_prior._cache_size()
    for v in GRID:
        m = BayesianProMP(mean_precision_prior=v, **kw).fit(c, tr)
        assert m.mean_precision_prior_ == v
        X = jnp.asarray(np.concatenate([m.contexts_, m.weights_], axis=1))
        mix = m.mixture_  # its fitted components only, unpadded rows
        state = mix.state_._replace(component_mask=jnp.ones(mix.n_components, bool))
        bounds.append(
            float(
                bgmm.fit_full_lower_bound(
                    X, state, mix.priors_, jnp.ones(len(X), bool), mix.config_
                )
            )
        )
        fitted.append(m)
    # one compiled fit for every prior of the sweep (beta_0 enters it as data)
    assert acquisition._fit_model_traced_prior._cache_size() - before <= 1
    best = int(np.argmax(bounds))
    assert best < len(GRID) - 1, bounds  # the groups far from the data mean pull beta_0 down
    assert auto.mean_precision_prior_ == GRID[best]
    np.testing.assert_allclose(auto.mixture_.means_, fitted[best].mixture_.means_, rtol=1e-9)
    np.testing.assert_allclose(auto.predict([[0.5]]), fitted[best].predict([[0.5]]), rtol=1e-9)
    assert BayesianProMP(mean_precision_prior=None, **kw).fit(c, tr).mean_precision_prior_ == 1.0
    assert BayesianProMP(**kw).fit(c, tr).mean_precision_prior_ == 0.01  # the default


def test_session_and_console_script_take_auto_and_refuse_bad_values(tmp_path, capsys):
    path = tmp_path / "s"
    args = ["init", path, "--contexts", "fill", "--bounds", "0", "1.1", "--dims", "angle"]
    assert (
        cli.main(
            [
                str(a)
                for a in [*args, "--mean-precision-prior", "auto", "--steps", "30", "--basis", "4"]
            ]
        )
        == 0
    )
    settings_ = json.loads((path / "session.json").read_text())
    assert settings_["estimator"]["mean_precision_prior"] == "auto"
    s = TeachingSession.open(path)
    assert s.estimator().mean_precision_prior == "auto"
    c, tr = _demos()
    for ci, ti in zip(c, tr, strict=True):
        s.add(ci, ti)
    s.next()
    expected = BayesianProMP(mean_precision_prior="auto", n_basis=4, n_steps=30, random_state=0)
    expected = expected.fit(c, tr).mean_precision_prior_
    assert s.history()[-1]["mean_precision_prior"] == expected
    capsys.readouterr()
    for bad in ("0", "-1", "nan", "Auto", "x"):
        rc = cli.main(
            [str(a) for a in [*args[:1], tmp_path / "t", *args[2:], "--mean-precision-prior", bad]]
        )
        err = capsys.readouterr().err
        assert rc == 2 and "--mean-precision-prior" in err and len(err.splitlines()) == 1
        assert not (tmp_path / "t").exists()
    for bad in (0.0, "Auto", "x"):
        with pytest.raises(ValueError, match="mean_precision_prior"):
            TeachingSession.create(
                tmp_path / "u", ["fill"], [0, 1], ["angle"], mean_precision_prior=bad
            )
        assert not (tmp_path / "u").exists()


def test_every_bound_nan_falls_back_to_the_largest_prior():
    """NaN bounds lose; when every bound is NaN the least committal grid value wins (1 on the
    default grid), never the most extreme 1e-4."""
    from bpromp_jax import bgmm

    grid = bgmm.MEAN_PRECISION_GRID
    nan = jnp.full(len(grid), jnp.nan)
    assert grid[int(bgmm.best_mean_precision_index(nan, grid))] == 1.0
    some = nan.at[1].set(-5.0).at[3].set(-7.0)
    assert int(bgmm.best_mean_precision_index(some, grid)) == 1
    assert int(bgmm.best_mean_precision_index(jnp.array([2.0, 2.0, 1.0]), (0.1, 0.5, 1.0))) == 0
