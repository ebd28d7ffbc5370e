"""The scikit-learn-compatible estimator: sklearn's own checks, API, errors, randomness."""

import jax
import numpy as np
import pytest
from sklearn.exceptions import NotFittedError
from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM
from sklearn.utils._param_validation import InvalidParameterError
from sklearn.utils.estimator_checks import parametrize_with_checks

from bpromp_jax import BayesianGaussianMixture
from tests.helpers import FITTED_ARRAYS, blobs


def _checks_in_float64(check):
    def run(estimator):
        # scikit-learn's checks compare results to ~1e-7: they assume float64 arithmetic.
        with jax.enable_x64(True):
            check(estimator)

    return run


@parametrize_with_checks([BayesianGaussianMixture(), BayesianGaussianMixture(n_components=2)])
def test_sklearn_estimator_checks(estimator, check):
    _checks_in_float64(check)(estimator)


def test_same_constructor_defaults_as_sklearn():
    ours = BayesianGaussianMixture().get_params()
    ref = SklearnBGMM().get_params()
    assert ours == ref


@pytest.mark.parametrize("covariance_type", ["full", "tied", "diag", "spherical"])
def test_fitted_attributes_have_sklearn_names_and_shapes(x64, covariance_type):
    X = blobs(90, 3, 3, seed=0, spread=15.0)
    kw = dict(
        n_components=3, covariance_type=covariance_type, random_state=0, tol=1e-10, max_iter=2000
    )
    ours = BayesianGaussianMixture(**kw).fit(X)
    ref = SklearnBGMM(**kw).fit(X)
    for name in FITTED_ARRAYS:
        a, b = getattr(ours, name), getattr(ref, name)
        assert isinstance(a, np.ndarray) == isinstance(b, np.ndarray), name
        assert np.shape(a) == np.shape(b), name
    assert isinstance(ours.weight_concentration_, tuple)
    assert [np.shape(v) for v in ours.weight_concentration_] == [
        np.shape(v) for v in ref.weight_concentration_
    ]
    assert ours.n_features_in_ == 3 and isinstance(ours.converged_, bool)
    assert len(ours.lower_bounds_) == ours.n_iter_
    # Well separated blobs: both find the same mixture up to the order of the components.
    order = np.argsort(ours.means_[:, 0])
    ref_order = np.argsort(ref.means_[:, 0])
    np.testing.assert_allclose(ours.means_[order], ref.means_[ref_order], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ours.score(X), ref.score(X), rtol=1e-6)


def test_random_state_is_honoured(x64):
    X = blobs(60, 2, 3, seed=1, spread=2.0)
    a = BayesianGaussianMixture(n_components=4, init_params="random", random_state=3).fit(X)
    b = BayesianGaussianMixture(n_components=4, init_params="random", random_state=3).fit(X)
    c = BayesianGaussianMixture(n_components=4, init_params="random", random_state=4).fit(X)
    np.testing.assert_array_equal(a.means_, b.means_)
    assert not np.allclose(a.means_, c.means_)
    np.testing.assert_array_equal(a.sample(20)[0], b.sample(20)[0])


BAD_INPUTS = [
    (np.array([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]]), "NaN"),
    (np.array([[0.0, 1.0], [np.inf, 2.0], [1.0, 1.0]]), "infinity"),
    (np.ones(5), "Expected 2D array"),
    (np.ones((1, 3)), "minimum of 2"),
]


@pytest.mark.parametrize(("X", "match"), BAD_INPUTS)
def test_bad_data_is_rejected(X, match):
    with pytest.raises(ValueError, match=match):
        BayesianGaussianMixture().fit(X)


def test_bad_parameters_are_rejected():
    X = blobs(20, 2, 2)
    with pytest.raises(ValueError, match="n_samples >= n_components"):
        BayesianGaussianMixture(n_components=30).fit(X)
    with pytest.raises(InvalidParameterError, match="covariance_type"):
        BayesianGaussianMixture(covariance_type="banana").fit(X)
    with pytest.raises(InvalidParameterError, match="init_params"):
        BayesianGaussianMixture(init_params="kmeans+++").fit(X)
    with pytest.raises(ValueError, match="degrees_of_freedom_prior"):
        BayesianGaussianMixture(degrees_of_freedom_prior=0.5).fit(X)
    with pytest.raises(ValueError, match="shape"):
        BayesianGaussianMixture(covariance_prior=np.eye(3)).fit(X)
    with pytest.raises(ValueError, match="positive-definite"):
        BayesianGaussianMixture(covariance_prior=-np.eye(2)).fit(X)
    with pytest.raises(ValueError, match="means"):
        BayesianGaussianMixture(mean_prior=np.zeros(5)).fit(X)


def test_predict_before_fit_and_wrong_features():
    with pytest.raises(NotFittedError):
        BayesianGaussianMixture().predict(np.ones((3, 2)))
    model = BayesianGaussianMixture(n_components=2, random_state=0).fit(blobs(30, 2, 2))
    with pytest.raises(ValueError, match="features"):
        model.predict(np.ones((3, 4)))
    with pytest.raises(ValueError, match="n_samples"):
        model.sample(0)


def test_overflowing_data_raise_instead_of_nan(x64):
    # Covariances overflow to inf: scikit-learn raises a ValueError too; never a NaN model.
    X = np.random.default_rng(0).normal(size=(20, 2)) * 1e160
    with pytest.raises(ValueError, match="ill-defined empirical covariance"):
        BayesianGaussianMixture(n_components=2, random_state=0).fit(X)
