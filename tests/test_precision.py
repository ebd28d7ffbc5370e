"""Precision follows the input (README, "Precision"): float64 data are fitted in float64 without
the global ``jax_enable_x64`` (a scoped context that leaves the flag as it was), float32 data in
float32; checked against scikit-learn, which always computes in float64."""

import jax
import numpy as np
import pytest
from sklearn.cluster import KMeans

from bpromp_jax import BayesianGaussianMixture, BayesianProMP, mixture
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data
from tests.test_bgmm_parity import assert_same_fit, fit_both

pytestmark = pytest.mark.filterwarnings("error::UserWarning")  # no dtype truncation warnings


@pytest.fixture(autouse=True)
def default_config():
    """These tests run without the global flag, and check that it stays off."""
    assert not jax.config.jax_enable_x64
    yield
    assert not jax.config.jax_enable_x64


def _kmeans_resp(X, k):
    return np.eye(k)[KMeans(n_clusters=k, n_init=1, random_state=0).fit(X).labels_]


@pytest.mark.parametrize("shape", [(6, 2, 20), (40, 1, 20), (30, 3, 120)])
def test_float64_data_fit_like_scikit_learn_without_the_global_flag(shape, monkeypatch):
    n, dc, dw = shape
    X = paper_like_data(n, dc, dw, seed=n)
    k = min(5, n - 1)
    ours, sk = fit_both(
        X, _kmeans_resp(X, k), n_components=k, covariance_prior=paper_covariance_prior(dc, dw)
    )
    monkeypatch.setattr("tests.test_bgmm_parity.RTOL", 1e-6)
    assert_same_fit(ours, sk, paper_like_data(17, dc, dw, seed=99))
    assert ours.means_.dtype == ours.covariance_prior_.dtype == np.float64
    np.testing.assert_allclose(ours.covariance_prior_, sk.covariance_prior_, rtol=1e-12)
    # VB never lowers the bound (scikit-learn's own check, at its tolerance)
    assert np.all(np.diff(ours.lower_bounds_) >= -1e-9 * np.abs(ours.lower_bounds_[1:]))


DEGENERATE = {
    "duplicated rows": lambda X: np.repeat(X[:10], 4, axis=0),
    "collinear columns": lambda X: np.column_stack([X[:, :2], 2 * X[:, :1] - X[:, 1:2]]),
    "a constant column": lambda X: np.column_stack([X[:, :2], np.full(len(X), 3.0)]),
    "an offset of 1e8": lambda X: X + 1e8,
}


@pytest.mark.parametrize("case", DEGENERATE)
def test_degenerate_float64_data_fit_as_scikit_learn_does(case):
    rng = np.random.default_rng(0)
    X = DEGENERATE[case](rng.normal(size=(40, 3)) + np.repeat(np.eye(3)[:2] * 5, 20, 0)[:, :3])
    ours, sk = fit_both(X, _kmeans_resp(X, 3), n_components=3, max_iter=200)
    assert np.isfinite(ours.lower_bound_)
    np.testing.assert_allclose(ours.lower_bound_, np.ravel(sk.lower_bound_)[0], rtol=1e-6)
    np.testing.assert_allclose(ours.means_, sk.means_, rtol=1e-6, atol=1e-6)


def test_float32_data_fit_in_float32():
    X = paper_like_data(40, 1, 20, seed=1)
    resp = _kmeans_resp(X, 5)
    ours64, _ = fit_both(X, resp, n_components=5)
    ours32, _ = fit_both(X.astype(np.float32), resp, n_components=5)
    assert ours32.means_.dtype == np.float32 and np.asarray(ours32.state_.means).dtype == np.float32
    assert np.all(np.isfinite(ours32.means_))
    # float32 round-off, not float64's: the bounds agree to float32 precision only
    rel = abs(ours32.lower_bound_ - ours64.lower_bound_) / abs(ours64.lower_bound_)
    assert 1e-12 < rel < 1e-4


def test_repeated_fits_do_not_recompile():
    X = paper_like_data(30, 1, 20, seed=2)
    BayesianGaussianMixture(n_components=3, random_state=0).fit(X)
    before = mixture._fit._cache_size()
    model = BayesianGaussianMixture(n_components=3, random_state=1).fit(X + 0.01)
    model.score_samples(X)
    assert mixture._fit._cache_size() == before


def test_bayesian_promp_follows_its_input():
    rng = np.random.default_rng(0)
    c = rng.uniform(0.05, 1.0, (12, 1))
    tr = np.sin(np.linspace(0, 3, 40))[None, :, None] * c[:, :, None] + 0.01 * rng.normal(
        size=(12, 40, 1)
    )
    model = BayesianProMP(random_state=0).fit(c, tr)
    with jax.enable_x64(True):
        ref = BayesianProMP(random_state=0).fit(c, tr)
        ref_mean, ref_h = ref.predict([[0.3], [0.7]]), ref.epistemic_entropy([[0.3], [0.7]])
    assert not jax.config.jax_enable_x64
    assert model.model_.schur.dtype == np.float64
    np.testing.assert_allclose(model.predict([[0.3], [0.7]]), ref_mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(model.epistemic_entropy([[0.3], [0.7]]), ref_h, rtol=1e-10)
    m32 = BayesianProMP(random_state=0).fit(c.astype(np.float32), tr.astype(np.float32))
    assert m32.model_.schur.dtype == np.float32
    assert np.all(np.isfinite(m32.predict([[0.3], [0.7]])))


def test_score_samples_far_from_the_data_stays_finite_like_scikit_learn():
    """float64 all the way: log-likelihoods of points at 1e19 and 1e39 are finite and equal
    scikit-learn's (which overflowed to -inf and NaN in float32)."""
    X = paper_like_data(40, 1, 2, seed=3)
    ours, sk = fit_both(X, _kmeans_resp(X, 3), n_components=3)
    far = np.array([[1e19, 0.0, 0.0], [1e39, 0.0, 0.0]])
    got, ref = ours.score_samples(far), sk.score_samples(far)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=1e-9)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_pickling_keeps_the_precision_of_a_fitted_model(dtype):
    """pickle.loads(pickle.dumps(model)) (and deepcopy) computes as the original, in its
    precision: a float64 BayesianProMP and BayesianGaussianMixture stay float64 (JAX arrays
    unpickled plainly in a process without x64 come back float32, the entropies ~1e-5 apart)."""
    import copy
    import pickle

    from bpromp_jax import BayesianGaussianMixture, BayesianProMP

    rng = np.random.default_rng(0)
    c, tr = rng.random((8, 1)).astype(dtype), rng.random((8, 30, 1)).astype(dtype)
    model = BayesianProMP(n_basis=4, random_state=0).fit(c, tr)
    grid = np.linspace(0.0, 1.0, 9, dtype=dtype)[:, None]
    for other in (pickle.loads(pickle.dumps(model)), copy.deepcopy(model)):
        assert other.model_.schur.dtype == model.model_.schur.dtype == dtype
        np.testing.assert_array_equal(other.epistemic_entropy(grid), model.epistemic_entropy(grid))
        np.testing.assert_array_equal(other.predict(grid), model.predict(grid))
    X = rng.random((30, 2)).astype(dtype)
    mixture = BayesianGaussianMixture(n_components=2, random_state=0).fit(X)
    again = pickle.loads(pickle.dumps(mixture))
    np.testing.assert_array_equal(again.score_samples(X), mixture.score_samples(X))
    assert again.means_.dtype == mixture.means_.dtype == dtype
