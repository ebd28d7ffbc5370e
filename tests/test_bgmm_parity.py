"""Parity of the JAX BGMM with scikit-learn's BayesianGaussianMixture (float64).

Both start from the same initial responsibilities (scikit-learn's ``_initialize_parameters``
and ours ``_initial_responsibilities`` are overridden), so every fitted attribute must agree.
Tolerance: RTOL = 1e-8, measured as max|ours - sklearn| / max|sklearn| per attribute.
"""

import numpy as np
import pytest
from sklearn.cluster import KMeans

from bpromp_jax import BayesianGaussianMixture
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import (
    FITTED_ARRAYS,
    SklearnFromResp,
    blobs,
    paper_like_data,
)

RTOL = 1e-8
COVARIANCE_TYPES = ["full", "tied", "diag", "spherical"]
WEIGHT_TYPES = ["dirichlet_process", "dirichlet_distribution"]


class OursFromResp(BayesianGaussianMixture):
    """Our estimator started from given responsibilities."""

    def _initial_responsibilities(self, X):
        return self.resp0_


def _close(ours, ref, name, rtol=RTOL):
    ours = np.asarray(ours, dtype=float)
    ref = np.asarray(ref, dtype=float)
    assert ours.shape == ref.shape, f"{name}: shape {ours.shape} != {ref.shape}"
    scale = max(float(np.max(np.abs(ref))), 1e-300)
    err = float(np.max(np.abs(ours - ref))) / scale
    assert err <= rtol, f"{name}: relative error {err:.3e} > {rtol:.0e}"


def fit_both(X, resp, **params):
    sk = SklearnFromResp(**params)
    sk.resp0_ = resp
    sk.fit(X)
    ours = OursFromResp(**params)
    ours.resp0_ = resp
    ours.fit(X)
    return ours, sk


def assert_same_fit(ours, sk, X_new):
    assert ours.n_iter_ == sk.n_iter_
    assert ours.converged_ == sk.converged_
    _close(ours.lower_bound_, np.ravel(sk.lower_bound_)[0], "lower_bound_")
    _close(ours.lower_bounds_, np.ravel(sk.lower_bounds_), "lower_bounds_")
    for name in [
        *FITTED_ARRAYS,
        "degrees_of_freedom_prior_",
        "weight_concentration_prior_",
        "mean_precision_prior_",
    ]:
        _close(getattr(ours, name), getattr(sk, name), name)
    if isinstance(sk.weight_concentration_, tuple):
        assert isinstance(ours.weight_concentration_, tuple)
        for i in range(2):
            _close(ours.weight_concentration_[i], sk.weight_concentration_[i], f"wc[{i}]")
    else:
        _close(ours.weight_concentration_, sk.weight_concentration_, "weight_concentration_")
    _close(ours.score_samples(X_new), sk.score_samples(X_new), "score_samples")
    _close(ours.predict_proba(X_new), sk.predict_proba(X_new), "predict_proba", rtol=1e-7)
    np.testing.assert_array_equal(ours.predict(X_new), sk.predict(X_new))


def _random_resp(n, k, seed):
    rng = np.random.default_rng(seed)
    resp = rng.uniform(size=(n, k))
    return resp / resp.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("covariance_type", COVARIANCE_TYPES)
@pytest.mark.parametrize("weight_type", WEIGHT_TYPES)
def test_parity_generic_mixture(x64, covariance_type, weight_type):
    X = blobs(150, 4, 3, seed=1)
    resp = _random_resp(len(X), 4, seed=2)
    ours, sk = fit_both(
        X,
        resp,
        n_components=4,
        covariance_type=covariance_type,
        weight_concentration_prior_type=weight_type,
        max_iter=300,
        tol=1e-6,
    )
    assert_same_fit(ours, sk, blobs(40, 4, 3, seed=3))


def _paper_prior(covariance_type, dc, dw):
    cov = paper_covariance_prior(dc, dw)
    return {
        "full": cov,
        "tied": cov,
        "diag": np.diag(cov).copy(),
        "spherical": float(np.mean(np.diag(cov))),
    }[covariance_type]


PAPER_SHAPES = [  # (N, D_c, M*D): N = 2..400, d = 21, 22, 123
    (2, 1, 20),
    (6, 2, 20),
    (40, 1, 20),
    (400, 2, 20),
    (30, 3, 120),
    (200, 3, 120),
]


@pytest.mark.parametrize("shape", PAPER_SHAPES, ids=lambda s: f"N{s[0]}-d{s[1] + s[2]}")
@pytest.mark.parametrize("weight_type", WEIGHT_TYPES)
def test_parity_paper_shaped(x64, shape, weight_type):
    n, dc, dw = shape
    X = paper_like_data(n, dc, dw, seed=n)
    k = min(5, n - 1)  # docs/method.md, Sec. 2
    labels = KMeans(n_clusters=k, n_init=1, random_state=0).fit(X).labels_
    resp = np.eye(k)[labels]
    ours, sk = fit_both(
        X,
        resp,
        n_components=k,
        covariance_type="full",
        weight_concentration_prior_type=weight_type,
        covariance_prior=_paper_prior("full", dc, dw),
    )
    assert_same_fit(ours, sk, paper_like_data(17, dc, dw, seed=99))


@pytest.mark.parametrize("covariance_type", ["tied", "diag", "spherical"])
def test_parity_paper_prior_other_covariance_types(x64, covariance_type):
    n, dc, dw = 60, 2, 20
    X = paper_like_data(n, dc, dw, seed=5)
    labels = KMeans(n_clusters=5, n_init=1, random_state=0).fit(X).labels_
    ours, sk = fit_both(
        X,
        np.eye(5)[labels],
        n_components=5,
        covariance_type=covariance_type,
        covariance_prior=_paper_prior(covariance_type, dc, dw),
    )
    assert_same_fit(ours, sk, paper_like_data(9, dc, dw, seed=6))


def test_parity_non_default_priors(x64):
    X = blobs(80, 3, 2, seed=4)
    resp = _random_resp(len(X), 3, seed=5)
    ours, sk = fit_both(
        X,
        resp,
        n_components=3,
        weight_concentration_prior=0.3,
        mean_precision_prior=2.5,
        mean_prior=np.array([0.5, -1.0, 2.0]),
        degrees_of_freedom_prior=4.5,
        covariance_prior=np.diag([2.0, 1.0, 0.5]),
        reg_covar=1e-4,
        max_iter=20,
        tol=0.0,
    )
    assert not ours.converged_ and ours.n_iter_ == 20
    assert_same_fit(ours, sk, X[:10])


def test_parity_warm_start(x64):
    """Warm start continues exactly as scikit-learn's, and 5 + 5 iterations equal 10."""
    X = blobs(100, 3, 3, seed=7)
    resp = _random_resp(len(X), 3, seed=8)
    kw = dict(n_components=3, max_iter=5, tol=0.0, warm_start=True)
    sk = SklearnFromResp(**kw)
    sk.resp0_ = resp
    ours = OursFromResp(**kw)
    ours.resp0_ = resp
    for _ in range(2):
        with pytest.warns(Warning):
            sk.fit(X)
        with pytest.warns(Warning):
            ours.fit(X)
    assert_same_fit(ours, sk, X[:20])
    once = OursFromResp(n_components=3, max_iter=10, tol=0.0)
    once.resp0_ = resp
    with pytest.warns(Warning):
        once.fit(X)
    _close(ours.means_, once.means_, "means after 5 + 5 vs 10 iterations", rtol=1e-12)


def test_parity_max_iter_zero(x64):
    X = blobs(50, 2, 2, seed=9)
    resp = _random_resp(len(X), 2, seed=10)
    ours, sk = fit_both(X, resp, n_components=2, max_iter=0)
    assert ours.n_iter_ == 0 and not ours.converged_
    assert ours.lower_bound_ == -np.inf == sk.lower_bound_
    _close(ours.means_, sk.means_, "means_")
    _close(ours.covariances_, sk.covariances_, "covariances_")
