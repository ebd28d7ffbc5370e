"""Properties of the functional BGMM core: monotone ELBO, masking, vmap, float32, k-means."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sklearn.cluster import KMeans
from sklearn.metrics import adjusted_rand_score

from bpromp_jax import bgmm, kmeans
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import blobs, paper_like_data, sklearn_from_resp

fit_jit = jax.jit(bgmm.fit, static_argnames="config")
fit_resp_jit = jax.jit(bgmm.fit_from_responsibilities, static_argnames="config")
priors_jit = jax.jit(bgmm.default_priors, static_argnames="covariance_type")


def _fit(X, k, config, key=0, pad_rows=0, pad_components=0, garbage=np.nan, priors_kw=None):
    """Fit with trailing padding; returns the FitResult (padding removed from the state)."""
    X = np.asarray(X)
    n, d = X.shape
    Xp = np.concatenate([X, np.full((pad_rows, d), garbage)]) if pad_rows else X
    sm = jnp.arange(n + pad_rows) < n
    cm = jnp.arange(k + pad_components) < k
    Xj = jnp.asarray(Xp)
    pri = priors_jit(Xj, sm, cm, covariance_type=config.covariance_type, **(priors_kw or {}))
    return fit_jit(jax.random.key(key), Xj, pri, sm, cm, config=config)


def _trim(result: bgmm.FitResult, k: int, covariance_type: str) -> dict:
    s = result.state
    out = {
        "a": s.weight_concentration_a[:k],
        "b": s.weight_concentration_b[:k],
        "means": s.means[:k],
        "dof": s.degrees_of_freedom[:k],
        "cov": s.covariances if covariance_type == "tied" else s.covariances[:k],
        "lb": result.lower_bound,
        "n_iter": result.n_iter,
    }
    return {key: np.asarray(v) for key, v in out.items()}


@pytest.mark.parametrize("covariance_type", bgmm.COVARIANCE_TYPES)
@pytest.mark.parametrize("weight_type", bgmm.WEIGHT_PRIOR_TYPES)
def test_lower_bound_never_decreases(x64, covariance_type, weight_type):
    X = blobs(200, 3, 4, seed=11, spread=3.0)
    config = bgmm.BGMMConfig(
        covariance_type, weight_type, tol=0.0, max_iter=60, init_params="random"
    )
    result = _fit(X, 6, config, key=3)
    lbs = np.asarray(result.lower_bounds)
    assert np.all(np.isfinite(lbs))
    steps = np.diff(lbs)
    # VB coordinate ascent: each sweep can only raise the bound (round-off allowed: 1e-9 rel).
    assert np.all(steps >= -1e-9 * np.abs(lbs[1:])), steps.min()


MASK_CASES = [(init, "full") for init in bgmm.INIT_PARAMS] + [
    ("random", c) for c in ("tied", "diag", "spherical")
]


@pytest.mark.parametrize(("init_params", "covariance_type"), MASK_CASES)
def test_masked_fit_equals_unpadded_fit(x64, init_params, covariance_type):
    """Trailing NaN rows and extra components have no effect, for every initialisation."""
    X = paper_like_data(13, 2, 6, seed=2)
    config = bgmm.BGMMConfig(covariance_type=covariance_type, init_params=init_params, n_init=2)
    plain = _trim(_fit(X, 4, config, key=7), 4, covariance_type)
    padded = _trim(_fit(X, 4, config, key=7, pad_rows=19, pad_components=3), 4, covariance_type)
    assert plain["n_iter"] == padded["n_iter"]
    for name in plain:
        np.testing.assert_allclose(padded[name], plain[name], rtol=1e-10, atol=1e-12, err_msg=name)


@settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(n=st.integers(2, 30), k=st.integers(1, 5), seed=st.integers(0, 10_000))
def test_one_compiled_function_serves_every_size(x64, n, k, seed):
    """ONE compiled shape (N_max = 30, K_max = 5) reproduces scikit-learn at every N and K."""
    k = min(k, n)
    n_max, k_max, dc, dw = 30, 5, 1, 20
    X = paper_like_data(n, dc, dw, seed=seed)
    rng = np.random.default_rng(seed)
    resp = rng.dirichlet(np.ones(k), size=n)
    prior = paper_covariance_prior(dc, dw)
    sk = sklearn_from_resp(X, resp, covariance_prior=prior)
    Xp = np.full((n_max, dc + dw), np.nan)
    Xp[:n] = X
    resp_p = np.zeros((n_max, k_max))
    resp_p[:n, :k] = resp
    sm, cm = jnp.arange(n_max) < n, jnp.arange(k_max) < k
    pri = priors_jit(jnp.asarray(Xp), sm, cm, covariance_type="full", covariance_prior=prior)
    r = fit_resp_jit(jnp.asarray(Xp), jnp.asarray(resp_p), pri, sm, cm, config=bgmm.BGMMConfig())
    assert int(r.n_iter) == sk.n_iter_
    np.testing.assert_allclose(r.lower_bound, sk.lower_bound_, rtol=1e-8)
    np.testing.assert_allclose(r.state.means[:k], sk.means_, rtol=1e-8, atol=1e-10)
    w = bgmm.mixture_weights(r.state, bgmm.BGMMConfig())
    np.testing.assert_allclose(w[:k], sk.weights_, rtol=1e-8, atol=1e-12)
    assert np.all(np.asarray(w[k:]) == 0.0)


def test_vmapped_batch_equals_fits_one_by_one(x64):
    n_max, k = 24, 3
    config = bgmm.BGMMConfig(init_params="kmeans")
    sizes = [5, 12, 24, 17]
    data = np.full((len(sizes), n_max, 21), np.nan)
    for i, n in enumerate(sizes):
        data[i, :n] = paper_like_data(n, 1, 20, seed=i)
    sm = jnp.arange(n_max)[None, :] < jnp.asarray(sizes)[:, None]
    cm = jnp.ones((len(sizes), k), bool)
    keys = jax.random.split(jax.random.key(0), len(sizes))

    def one(key, X, s, c):
        pri = bgmm.default_priors(X, s, c, "full", covariance_prior=paper_covariance_prior(1, 20))
        return bgmm.fit(key, X, pri, s, c, config)

    batched = jax.jit(jax.vmap(one))(keys, jnp.asarray(data), sm, cm)
    for i in range(len(sizes)):
        single = jax.jit(one)(keys[i], jnp.asarray(data[i]), sm[i], cm[i])
        np.testing.assert_allclose(batched.lower_bound[i], single.lower_bound, rtol=1e-10)
        np.testing.assert_allclose(
            batched.state.means[i], single.state.means, rtol=1e-9, atol=1e-12
        )
        assert int(batched.n_iter[i]) == int(single.n_iter)


@pytest.mark.parametrize("shape", [(40, 1, 20), (400, 2, 20), (60, 3, 120)])
def test_float32_fit_is_finite_and_close_to_float64(shape):
    n, dc, dw = shape
    X = paper_like_data(n, dc, dw, seed=1)
    k = 5
    labels = KMeans(n_clusters=k, n_init=1, random_state=0).fit(X).labels_
    resp = np.eye(k)[labels]
    prior = paper_covariance_prior(dc, dw)
    sm, cm = bgmm.default_masks(n, k)
    config = bgmm.BGMMConfig()

    def run(dtype):
        Xj = jnp.asarray(X, dtype)
        pri = bgmm.default_priors(Xj, sm, cm, "full", covariance_prior=jnp.asarray(prior, dtype))
        return fit_resp_jit(Xj, jnp.asarray(resp, dtype), pri, sm, cm, config=config)

    r32 = run(jnp.float32)
    assert r32.state.means.dtype == jnp.float32
    for leaf in jax.tree_util.tree_leaves(r32.state):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    assert np.all(np.isfinite(np.asarray(r32.lower_bounds)[: int(r32.n_iter)]))
    assert np.isfinite(float(r32.lower_bound))
    with jax.enable_x64(True):
        r64 = run(jnp.float64)
        w64 = np.asarray(bgmm.mixture_weights(r64.state, config))
    w32 = np.asarray(bgmm.mixture_weights(r32.state, config))
    np.testing.assert_allclose(w32, w64, atol=2e-3)
    np.testing.assert_allclose(r32.state.means, r64.state.means, atol=2e-3 * np.abs(X).max())
    np.testing.assert_allclose(float(r32.lower_bound), float(r64.lower_bound), rtol=1e-4)


def test_kmeans_matches_sklearn_partition(x64):
    X = blobs(300, 4, 5, seed=3, spread=8.0)
    sm, cm = bgmm.default_masks(len(X), 5)
    centres, _ = kmeans.kmeans_plusplus(jax.random.key(1), jnp.asarray(X), sm, cm)
    _, labels = kmeans.lloyd(jnp.asarray(X), centres, sm, cm)
    ref = KMeans(n_clusters=5, n_init=10, random_state=0).fit(X).labels_
    assert adjusted_rand_score(ref, np.asarray(labels)) == pytest.approx(1.0)


def test_kmeans_plusplus_seeds_are_distinct_unmasked_rows(x64):
    X = blobs(50, 2, 3, seed=4)
    sm = jnp.arange(60) < 50
    Xp = jnp.concatenate([jnp.asarray(X), jnp.full((10, 2), 1e6)])
    cm = jnp.array([True, True, True, True, False])
    centres, idx = kmeans.kmeans_plusplus(jax.random.key(2), Xp, sm, cm)
    idx = np.asarray(idx)
    assert idx[4] == -1
    assert len(set(idx[:4])) == 4 and np.all(idx[:4] < 50)
    np.testing.assert_array_equal(np.asarray(centres)[:4], X[idx[:4]])


@pytest.mark.parametrize("init_params", bgmm.INIT_PARAMS)
def test_initial_responsibilities_are_valid(x64, init_params):
    X = jnp.asarray(blobs(40, 3, 3, seed=5))
    sm = jnp.arange(40) < 35
    cm = jnp.array([True, True, True, False])
    resp = np.asarray(kmeans.initial_responsibilities(jax.random.key(0), X, sm, cm, init_params))
    assert np.all(resp >= 0) and np.all(resp[35:] == 0) and np.all(resp[:, 3] == 0)
    if init_params == "random_from_data":
        assert resp.sum() == 3 and np.all(resp.sum(0)[:3] == 1)
    elif init_params == "k-means++":
        assert np.all(resp.sum(0)[:3] == 1)
    else:
        np.testing.assert_allclose(resp[:35].sum(1), 1.0)


def test_sampling_matches_the_mixture(x64):
    X = blobs(300, 2, 2, seed=6)
    config = bgmm.BGMMConfig()
    result = _fit(X, 2, config, key=0)
    x, labels = jax.jit(bgmm.sample, static_argnames=("n_samples", "config"))(
        jax.random.key(5), result.state, n_samples=40_000, config=config
    )
    x, labels = np.asarray(x), np.asarray(labels)
    assert np.all(np.diff(labels) >= 0)  # grouped by component, as scikit-learn
    w = np.asarray(bgmm.mixture_weights(result.state, config))
    counts = np.bincount(labels, minlength=2) / len(labels)
    np.testing.assert_allclose(counts, w, atol=0.01)  # ~4 binomial standard errors
    for k in range(2):
        xs = x[labels == k]
        cov = np.asarray(result.state.covariances[k])
        np.testing.assert_allclose(
            xs.mean(0), result.state.means[k], atol=4 * np.sqrt(cov.max() / len(xs))
        )
        np.testing.assert_allclose(np.cov(xs.T), cov, atol=0.05 * np.abs(cov).max())


def test_n_init_returns_the_initialisation_with_the_best_lower_bound(x64):
    """n_init = 6: the fit equals scikit-learn's best of the 6 runs started from the same
    6 initial responsibilities (keys ``split(key, 6)``), judged by scikit-learn's lower bound."""
    X = blobs(80, 2, 4, seed=2, spread=3.0)
    s_mask, c_mask = np.ones(len(X), bool), np.ones(5, bool)
    config = bgmm.BGMMConfig(n_init=6, init_params="random")
    priors = priors_jit(X, s_mask, c_mask, "full")
    key = jax.random.key(0)
    best = fit_jit(key, X, priors, s_mask, c_mask, config=config)
    runs = [
        sklearn_from_resp(
            X, np.asarray(kmeans.initial_responsibilities(k, X, s_mask, c_mask, "random"))
        )
        for k in jax.random.split(key, 6)
    ]
    bounds = np.array([r.lower_bound_ for r in runs])
    assert bounds.max() - bounds.min() > 1e-3  # the initialisations differ: the choice matters
    np.testing.assert_allclose(float(best.lower_bound), bounds.max(), rtol=1e-8)
    winner = runs[int(np.argmax(bounds))]
    np.testing.assert_allclose(np.asarray(best.state.means), winner.means_, rtol=1e-7, atol=1e-9)
