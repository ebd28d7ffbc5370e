"""``BayesianGaussianMixture``: a drop-in replacement for scikit-learn's, on the JAX core.

The estimator only validates, pads and converts; the numerics are :mod:`bpromp_jax.bgmm`.
Swap ``from sklearn.mixture import BayesianGaussianMixture`` for
``from bpromp_jax import BayesianGaussianMixture`` and keep the rest of the code.

Differences a user may notice:

* Randomness: initialisations draw from JAX PRNG keys seeded by ``random_state``; an integer
  ``random_state`` is reproducible, but the draws are not scikit-learn's NumPy draws, so a
  ``kmeans`` start can differ from scikit-learn's (the VB iteration is identical; see the
  parity tests, which share the initial responsibilities).
* Precision follows the input, as in scikit-learn: float64 data are fitted and evaluated in
  float64 (within a scoped ``jax.enable_x64(True)``, whatever the global ``jax_enable_x64``
  setting, which is left as it was) and match scikit-learn to ~1e-10; float32 data in
  float32. Fitted attributes have the input's dtype.
* Compilation: rows are padded (masked) to the next power of two so that fits of different
  sizes reuse compiled code; padding has no effect on the result.
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike
from scipy.special import logsumexp, softmax
from sklearn.base import BaseEstimator, DensityMixin
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import BayesianGaussianMixture as _SklearnBGMM
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_array, check_is_fitted, validate_data

from bpromp_jax import bgmm
from bpromp_jax._pickling import PreservesPrecision

_ILL_DEFINED = (
    "Fitting the mixture model failed because some components have "
    "ill-defined empirical covariance (for instance caused by singleton "
    "or collapsed samples). Try to decrease the number of components, "
    "increase reg_covar, or scale the input data."
)

_fit = jax.jit(bgmm.fit, static_argnames="config")
_iterate = jax.jit(bgmm.iterate, static_argnames="config")
_priors = jax.jit(
    bgmm.default_priors,
    static_argnames=("covariance_type",),
)
_weighted_log_prob = jax.jit(bgmm.estimate_weighted_log_prob, static_argnames="config")
_sample = jax.jit(bgmm.sample, static_argnames=("n_samples", "config"))


def _precision(dtype) -> Any:
    """The scoped JAX precision of computations on ``dtype`` data: float64 math for float64
    (``jax.enable_x64(True)`` for the duration), float32 otherwise. The global flag is
    restored on exit; compiled functions are cached per precision, so repeated calls do not
    recompile."""
    return jax.enable_x64(np.dtype(dtype) == np.float64)


def _bucket(n: int) -> int:
    """Padded row count: the next power of two, at least 8."""
    return max(8, 1 << (int(n) - 1).bit_length())


def _pad_rows(X: np.ndarray, n_pad: int) -> tuple[np.ndarray, np.ndarray]:
    n = X.shape[0]
    out = np.zeros((n_pad, X.shape[1]), dtype=X.dtype)
    out[:n] = X
    mask = np.zeros(n_pad, dtype=bool)
    mask[:n] = True
    return out, mask


def _check_shape(param: np.ndarray, shape: tuple, name: str) -> None:
    if param.shape != shape:
        raise ValueError(
            f"The parameter '{name}' should have the shape of {shape}, but got {param.shape}"
        )


def _first_components(state: bgmm.BGMMState, k: int, config: bgmm.BGMMConfig) -> bgmm.BGMMState:
    """``state`` restricted to its first ``k`` component slots (the masked ones dropped)."""
    if len(state.means) == k:
        return state
    shared = ("covariances", "precisions_cholesky") if config.covariance_type == "tied" else ()
    return state._replace(
        **{
            name: value[:k]
            for name, value in state._asdict().items()
            if name not in shared and np.ndim(value) > 0
        }
    )


class BayesianGaussianMixture(PreservesPrecision, DensityMixin, BaseEstimator):
    """Variational Bayesian estimation of a Gaussian mixture (JAX implementation).

    Same constructor arguments, defaults, fitted attributes and methods as
    :class:`sklearn.mixture.BayesianGaussianMixture` (scikit-learn 1.9); see its documentation
    for each parameter. Fitted attributes (numpy arrays): ``weights_``, ``means_``,
    ``covariances_``, ``precisions_``, ``precisions_cholesky_``, ``weight_concentration_``,
    ``mean_precision_``, ``degrees_of_freedom_``, ``lower_bound_``, ``lower_bounds_``,
    ``converged_``, ``n_iter_``, ``weight_concentration_prior_``, ``mean_precision_prior_``,
    ``mean_prior_``, ``degrees_of_freedom_prior_``, ``covariance_prior_``, ``n_features_in_``.
    ``state_`` and ``config_`` hold the functional core's :class:`~bpromp_jax.bgmm.BGMMState`
    and :class:`~bpromp_jax.bgmm.BGMMConfig` for use with :mod:`bpromp_jax.bgmm`.
    """

    _parameter_constraints: ClassVar[dict] = dict(_SklearnBGMM._parameter_constraints)
    #: Fit in this many component slots, the last ones masked, so that one compiled fit serves
    #: every ``n_components`` up to it (set by :class:`bpromp_jax.BayesianProMP`; the fitted
    #: attributes hold the ``n_components`` components only, ``_slot_state`` all the slots).
    _component_slots: int | None = None

    def __init__(
        self,
        *,
        n_components=1,
        covariance_type="full",
        tol=1e-3,
        reg_covar=1e-6,
        max_iter=100,
        n_init=1,
        init_params="kmeans",
        weight_concentration_prior_type="dirichlet_process",
        weight_concentration_prior=None,
        mean_precision_prior=None,
        mean_prior=None,
        degrees_of_freedom_prior=None,
        covariance_prior=None,
        random_state=None,
        warm_start=False,
        verbose=0,
        verbose_interval=10,
    ):
        self.n_components = n_components
        self.covariance_type = covariance_type
        self.tol = tol
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.n_init = n_init
        self.init_params = init_params
        self.weight_concentration_prior_type = weight_concentration_prior_type
        self.weight_concentration_prior = weight_concentration_prior
        self.mean_precision_prior = mean_precision_prior
        self.mean_prior = mean_prior
        self.degrees_of_freedom_prior = degrees_of_freedom_prior
        self.covariance_prior = covariance_prior
        self.random_state = random_state
        self.warm_start = warm_start
        self.verbose = verbose
        self.verbose_interval = verbose_interval

    # -- validation ------------------------------------------------------------------------

    def _check_priors(self, X: np.ndarray) -> dict[str, Any]:
        """Validate the user's priors (scikit-learn's messages); None means data default."""
        _, d = X.shape
        out: dict[str, Any] = {
            "weight_concentration_prior": self.weight_concentration_prior,
            "mean_precision_prior": self.mean_precision_prior,
        }
        if self.mean_prior is not None:
            mean_prior = check_array(
                self.mean_prior, dtype=[np.float64, np.float32], ensure_2d=False
            )
            _check_shape(mean_prior, (d,), "means")
            out["mean_prior"] = mean_prior
        if self.degrees_of_freedom_prior is not None and not (
            self.degrees_of_freedom_prior > d - 1.0
        ):
            raise ValueError(
                "The parameter 'degrees_of_freedom_prior' should be greater than "
                f"{d - 1}, but got {self.degrees_of_freedom_prior:.3f}."
            )
        out["degrees_of_freedom_prior"] = self.degrees_of_freedom_prior
        cov = self.covariance_prior
        if cov is not None:
            if self.covariance_type in ("full", "tied"):
                cov = check_array(cov, dtype=[np.float64, np.float32], ensure_2d=False)
                _check_shape(cov, (d, d), f"{self.covariance_type} covariance_prior")
                if not np.allclose(cov, cov.T) or np.any(np.linalg.eigvalsh(cov) <= 0.0):
                    raise ValueError(
                        f"'{self.covariance_type} precision' should be symmetric, positive-definite"
                    )
            elif self.covariance_type == "diag":
                cov = check_array(cov, dtype=[np.float64, np.float32], ensure_2d=False)
                _check_shape(cov, (d,), "diag covariance_prior")
                if np.any(np.less_equal(cov, 0.0)):
                    raise ValueError("'diag precision' should be positive")
            elif not (np.isscalar(cov) and cov > 0):
                raise ValueError("'spherical covariance_prior' should be a positive float")
        out["covariance_prior"] = cov
        return out

    def _config(self, n_init: int) -> bgmm.BGMMConfig:
        return bgmm.BGMMConfig(
            covariance_type=self.covariance_type,
            weight_concentration_prior_type=self.weight_concentration_prior_type,
            tol=float(self.tol),
            max_iter=int(self.max_iter),
            n_init=int(n_init),
            init_params=self.init_params,
        )

    # -- fitting ---------------------------------------------------------------------------

    def fit(self, X: ArrayLike, y: None = None) -> BayesianGaussianMixture:
        """Fit the variational posterior to ``X`` (n_samples, n_features); returns self."""
        self.fit_predict(X, y)
        return self

    def fit_predict(self, X: ArrayLike, y: None = None) -> np.ndarray:
        """Fit to ``X`` (n_samples, n_features) and return its component labels (n_samples,)."""
        self._validate_params()
        X = validate_data(self, X, dtype=[np.float64, np.float32], ensure_min_samples=2)
        n = X.shape[0]
        if n < self.n_components:
            raise ValueError(
                "Expected n_samples >= n_components "
                f"but got n_components = {self.n_components}, n_samples = {n}"
            )
        user_priors = self._check_priors(X)
        do_init = not (self.warm_start and hasattr(self, "converged_"))
        config = self._config(self.n_init if do_init else 1)
        dtype = X.dtype  # the computation's precision follows the data (_precision)
        with _precision(dtype):
            X_pad, sample_mask = _pad_rows(X, _bucket(n))
            Xj = jnp.asarray(X_pad, dtype)
            slots = max(self.n_components, (self._component_slots or 0) if do_init else 0)
            component_mask = jnp.arange(slots) < self.n_components
            priors = _priors(
                Xj,
                jnp.asarray(sample_mask),
                component_mask,
                covariance_type=self.covariance_type,
                reg_covar=float(self.reg_covar),
                **user_priors,
            )
            if do_init:
                seed = check_random_state(self.random_state).randint(np.iinfo(np.int32).max)
                init_resp = self._initial_responsibilities(X)
                if init_resp is not None:
                    init_resp = jnp.asarray(
                        _pad_rows(np.asarray(init_resp), X_pad.shape[0])[0], dtype
                    )
                result = _fit(
                    jax.random.key(seed),
                    Xj,
                    priors,
                    jnp.asarray(sample_mask),
                    component_mask,
                    config=config,
                    init_resp=init_resp,
                )
            else:
                state = jax.tree_util.tree_map(
                    lambda a: jnp.asarray(a, dtype) if np.issubdtype(a.dtype, np.floating) else a,
                    self.state_,
                )
                result = _iterate(
                    Xj,
                    state,
                    priors,
                    jnp.asarray(sample_mask),
                    config,
                    jnp.asarray(self.lower_bound_, dtype),
                )
            result = jax.device_get(result)
        slot_state = result.state
        result = result._replace(state=_first_components(slot_state, self.n_components, config))
        if not np.all(np.isfinite(result.state.precisions_cholesky)) or np.isnan(
            result.lower_bound
        ):
            raise ValueError(
                _ILL_DEFINED
                + (
                    " The numerical accuracy can also be improved by passing float64 data"
                    " instead of float32."
                    if dtype == jnp.float32
                    else ""
                )
            )
        with _precision(dtype):  # the derived attributes are computed in the same precision
            self._set_fitted(result, jax.device_get(priors), config, X.dtype)
        self._slot_state = slot_state
        if self.verbose:
            self._print_history()
        if not self.converged_ and self.max_iter > 0:
            warnings.warn(
                "Best performing initialization did not converge. Try different init "
                "parameters, or increase max_iter, tol, or check for degenerate data.",
                ConvergenceWarning,
                stacklevel=2,
            )
        return self.predict(X)

    @classmethod
    def from_fit(
        cls,
        fit: bgmm.FitResult,
        priors: bgmm.BGMMPriors,
        n_features: int,
        dtype: np.dtype | type = np.float64,
        **params,
    ) -> BayesianGaussianMixture:
        """The fitted estimator of a functional-core fit (:func:`bpromp_jax.bgmm.fit` or
        :func:`bpromp_jax.acquisition.fit_model`), without refitting.

        Args:
            fit: the fit; ``fit.state`` may hold more component slots than
                ``params["n_components"]`` (the first ``n_components`` are the fitted ones,
                the others masked), as a fit with a component mask does.
            priors: the priors it was fitted under.
            n_features: d. dtype: the precision of the fitted attributes.
            **params: the constructor's parameters (``n_components`` the unmasked slots).
        """
        mixture = cls(**params)
        mixture.n_features_in_ = int(n_features)
        fit = jax.device_get(fit)
        slots = len(fit.state.means)
        mixture._component_slots = slots if slots > mixture.n_components else None
        config = mixture._config(mixture.n_init)
        with _precision(dtype):
            result = fit._replace(state=_first_components(fit.state, mixture.n_components, config))
            mixture._set_fitted(result, jax.device_get(priors), config, np.dtype(dtype))
        mixture._slot_state = fit.state
        return mixture

    @property
    def slot_state(self) -> bgmm.BGMMState:
        """The fit's :class:`~bpromp_jax.bgmm.BGMMState` over every component slot, masked
        ones included (``state_`` holds the ``n_components`` fitted ones)."""
        check_is_fitted(self)
        return self._slot_state

    def _initial_responsibilities(self, X: np.ndarray) -> np.ndarray | None:
        """Hook: initial responsibilities (n_samples, n_components), or None for ``init_params``.

        Subclasses may override it (as scikit-learn's ``_initialize_parameters``), e.g. to start
        from given responsibilities in tests.
        """
        return None

    def _set_fitted(self, result: bgmm.FitResult, priors, config, out_dtype) -> None:
        def out(a):
            return np.asarray(a, dtype=out_dtype)

        state = result.state
        self.state_ = state
        self.config_ = config
        self.priors_ = priors
        self.weight_concentration_prior_ = float(priors.weight_concentration)
        self.mean_precision_prior_ = float(priors.mean_precision)
        self.mean_prior_ = out(priors.mean)
        self.degrees_of_freedom_prior_ = (
            self.n_features_in_
            if self.degrees_of_freedom_prior is None
            else self.degrees_of_freedom_prior
        )
        self.covariance_prior_ = (
            float(priors.covariance)
            if self.covariance_type == "spherical"
            else out(priors.covariance)
        )
        if self.weight_concentration_prior_type == "dirichlet_process":
            self.weight_concentration_ = (
                out(state.weight_concentration_a),
                out(state.weight_concentration_b),
            )
        else:
            self.weight_concentration_ = out(state.weight_concentration_a)
        self.mean_precision_ = out(state.mean_precision)
        self.means_ = out(state.means)
        self.degrees_of_freedom_ = (
            float(state.degrees_of_freedom[0])
            if self.covariance_type == "tied"
            else out(state.degrees_of_freedom)
        )
        self.covariances_ = out(state.covariances)
        self.precisions_cholesky_ = out(state.precisions_cholesky)
        self.precisions_ = out(bgmm.precisions(state, config))
        self.weights_ = out(bgmm.mixture_weights(state, config))
        self.n_iter_ = int(result.n_iter)
        self.converged_ = bool(result.converged)
        self.lower_bound_ = float(result.lower_bound)
        self.lower_bounds_ = [float(v) for v in np.asarray(result.lower_bounds)[: self.n_iter_]]

    def _print_history(self) -> None:
        print("Initialization 0")
        for i, lb in enumerate(self.lower_bounds_, start=1):
            if i % self.verbose_interval == 0:
                print(f"  Iteration {i}" + (f"\t lower bound {lb:.5f}" if self.verbose > 1 else ""))
        status = "converged" if self.converged_ else "did not converge"
        print(f"Initialization {status}.")

    # -- inference -------------------------------------------------------------------------

    def _weighted_log_prob(self, X) -> np.ndarray:
        check_is_fitted(self)
        X = validate_data(self, X, reset=False)
        n = X.shape[0]
        X_pad, _ = _pad_rows(X, _bucket(n))
        dtype = np.asarray(self.state_.means).dtype
        with _precision(dtype):
            w = _weighted_log_prob(jnp.asarray(X_pad, dtype), self.state_, config=self.config_)
            return np.asarray(w, dtype=np.float64)[:n]

    def score_samples(self, X: ArrayLike) -> np.ndarray:
        """Log-likelihood of each sample; (n_samples,)."""
        return logsumexp(self._weighted_log_prob(X), axis=1)

    def score(self, X: ArrayLike, y: None = None) -> float:
        """Mean log-likelihood of ``X``."""
        return float(np.mean(self.score_samples(X)))

    def predict(self, X: ArrayLike) -> np.ndarray:
        """Most probable component of each sample; (n_samples,)."""
        return np.argmax(self._weighted_log_prob(X), axis=1)

    def predict_proba(self, X: ArrayLike) -> np.ndarray:
        """Responsibilities of each component for each sample; (n_samples, n_components)."""
        return softmax(self._weighted_log_prob(X), axis=1)

    def sample(self, n_samples: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``n_samples`` samples; returns X (n_samples, n_features) and labels."""
        check_is_fitted(self)
        if n_samples < 1:
            raise ValueError(
                f"Invalid value for 'n_samples': {n_samples} . The sampling requires at "
                "least one sample."
            )
        seed = check_random_state(self.random_state).randint(np.iinfo(np.int32).max)
        with _precision(np.asarray(self.state_.means).dtype):
            x, y = _sample(
                jax.random.key(seed), self.state_, n_samples=int(n_samples), config=self.config_
            )
            return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.int64)
