"""Synthetic data shared by the tests."""

import numpy as np
from sklearn.mixture import BayesianGaussianMixture as SklearnBGMM


def paper_like_data(n: int, n_context: int, n_weights: int, seed: int = 0) -> np.ndarray:
    """Data shaped like the paper's [c, w]: contexts in [0.05, 1], weights a smooth function.

    Returns (n, n_context + n_weights).
    """
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=(n, n_context))
    basis = rng.normal(size=(n_context, n_weights))
    w = np.sin(3.0 * c @ basis) + 0.5 * (c @ basis) + 0.05 * rng.normal(size=(n, n_weights))
    return np.concatenate([c, w], axis=1)


def blobs(n: int = 120, d: int = 3, k: int = 3, seed: int = 0, spread: float = 6.0) -> np.ndarray:
    """A generic Gaussian mixture sample (n, d) with k well separated blobs."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=spread, size=(k, d))
    labels = rng.integers(0, k, size=n)
    scales = rng.uniform(0.5, 1.5, size=(k, d))
    return centres[labels] + rng.normal(size=(n, d)) * scales[labels]


# Fitted array attributes shared by scikit-learn's estimator and ours.
FITTED_ARRAYS = [
    "weights_",
    "means_",
    "covariances_",
    "precisions_",
    "precisions_cholesky_",
    "mean_precision_",
    "degrees_of_freedom_",
    "mean_prior_",
    "covariance_prior_",
]


class SklearnFromResp(SklearnBGMM):
    """scikit-learn's estimator started from given responsibilities ``resp0_``."""

    def _initialize_parameters(self, X, random_state, xp=None):
        self._initialize(X, self.resp0_.copy())


def sklearn_from_resp(X, resp, **kw):
    """Fit scikit-learn's BGMM from the responsibilities ``resp`` (n, K)."""
    model = SklearnFromResp(n_components=resp.shape[1], **kw)
    model.resp0_ = resp
    return model.fit(X)
