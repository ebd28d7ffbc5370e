"""``BayesianProMP``: the estimator users import (scikit-learn conventions, numpy out).

It wraps the functional core: :mod:`bpromp_jax.promp` (basis and weights),
:class:`bpromp_jax.BayesianGaussianMixture` (the joint model over ``[c, w]``),
:mod:`bpromp_jax.predictive` (p(w | c)), :mod:`bpromp_jax.entropy` and
:mod:`bpromp_jax.acquisition`. Defaults are the paper's (20 RBFs, K = min(5, N - 1), covariance
prior standard deviations 0.1 on contexts and 1 on weights, scikit-learn's other defaults) but
two that the pouring experiments decide (docs/method.md, Sec. 15): the most likely component
is executed and beta_0 = 0.01. ``BayesianProMP(**PAPER_SETTINGS)`` is the paper's model.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from numbers import Integral, Real
from types import MappingProxyType
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike
from sklearn.base import BaseEstimator
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from bpromp_jax import acquisition, bgmm, entropy, predictive, promp, strategies
from bpromp_jax._pickling import PreservesPrecision
from bpromp_jax.mixture import BayesianGaussianMixture, _bucket
from bpromp_jax.strategies import Ours, Strategy
from bpromp_jax.validation import (
    AUTO,
    check_box,
    check_density_weight,
    check_finite,
    check_int,
    check_mean_precision_prior,
    real_array,
)


class TrajectoryDistribution(NamedTuple):
    """p(tau | c) summarised for a batch of B contexts (numpy arrays).

    Attributes:
        mean: (B, T, D) E[tau | c].
        total_std, aleatoric_std, epistemic_std: (B, T, D) per-step standard deviations
            (``total^2 = aleatoric^2 + epistemic^2``).
        total_cov, aleatoric_cov, epistemic_cov: (B, T*D, T*D) time-major covariances, or None
            unless ``full_covariance=True``.
    """

    mean: np.ndarray
    total_std: np.ndarray
    aleatoric_std: np.ndarray
    epistemic_std: np.ndarray
    total_cov: np.ndarray | None = None
    aleatoric_cov: np.ndarray | None = None
    epistemic_cov: np.ndarray | None = None


class ConditionedProMP(NamedTuple):
    """A ProMP conditioned on a context and on via-points (numpy arrays).

    Attributes:
        weights: (K,) component weights after the via-points.
        means: (K, M*D) and covs: (K, M*D, M*D) of the per-component Gaussians over w.
        mean_trajectory: (T, D).
    """

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    mean_trajectory: np.ndarray


def paper_covariance_prior(
    n_context: int, n_weights: int, context_std: float = 0.1, weight_std: float = 1.0
) -> np.ndarray:
    """The paper's diagonal covariance prior over ``[c, w]`` (docs/method.md, Sec. 2); (d, d)."""
    return np.diag([context_std**2] * n_context + [weight_std**2] * n_weights)


def _seed(random_state) -> int:
    """An int32 seed for a JAX key from a scikit-learn ``random_state``."""
    return int(check_random_state(random_state).randint(np.iinfo(np.int32).max))


def _is_key(random_state) -> bool:
    return isinstance(random_state, jax.Array) and jnp.issubdtype(
        random_state.dtype, jax.dtypes.prng_key
    )


def _key(random_state) -> jax.Array:
    """A JAX key from ``random_state``: an int seeds ``jax.random.key``, a key is itself, a
    RandomState or None draws a seed."""
    if _is_key(random_state):
        return random_state
    if isinstance(random_state, Integral):
        return jax.random.key(int(random_state))
    return jax.random.key(_seed(random_state))


@functools.partial(jax.jit, static_argnames=("prediction",))
def _moments(model, cond, prediction="mixture_mean"):
    """Weight moments for conditionals ``cond`` (batched over contexts)."""
    return jax.vmap(lambda c: predictive.weight_moments(model, c, prediction=prediction))(cond)


def _is_float32(a) -> bool:
    """Whether ``a`` (an array or a list of arrays) holds float32 values only."""
    if isinstance(a, np.ndarray | jax.Array):
        return a.dtype == np.float32
    if isinstance(a, Sequence) and not isinstance(a, str | bytes) and len(a) > 0:
        return all(isinstance(t, np.ndarray | jax.Array) and t.dtype == np.float32 for t in a)
    return False


def _in_model_precision(method):
    """Run a fitted model's method in the precision it was fitted in (README, "Precision"):
    float64 math within a scoped ``jax.enable_x64(True)`` for a float64 fit."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        check_is_fitted(self)
        with jax.enable_x64(self._dtype() == np.float64):
            return method(self, *args, **kwargs)

    return wrapper


#: K_max of the paper's rule K = min(5, N - 1) (docs/method.md, Sec. 2).
_PAPER_MAX_COMPONENTS = 5

#: The defaults that differ from the paper's model, decided by the pouring experiments
#: (docs/method.md, Sec. 15; benchmarks/RESULTS.md): execute the most likely component, fit
#: with the mean-precision prior beta_0 = 0.01.
DEFAULT_PREDICTION = "top_component"
DEFAULT_MEAN_PRECISION_PRIOR = 0.01
#: The paper's settings of those parameters: the conditional mixture's mean and scikit-learn's
#: beta_0 = 1; ``BayesianProMP(**PAPER_SETTINGS)`` (``TeachingSession.create(...,
#: **PAPER_SETTINGS)``, ``bpromp-jax init --paper``) fits and predicts as the paper does.
PAPER_SETTINGS: Mapping[str, Any] = MappingProxyType(
    {"prediction": "mixture_mean", "mean_precision_prior": 1.0}
)


class BayesianProMP(PreservesPrecision, BaseEstimator):
    """Contextual ProMP learned with a variational Bayesian GMM over ``[c, w]``.

    Parameters:
        n_basis: RBFs per dimension (paper: 20).
        n_components: K_max of the rule K = min(K_max, N - 1); None for the paper's 5.
        n_steps: T to align list inputs to (None: the longest demonstration).
        normalize_basis: normalise the RBF features (the paper does not say; default False).
        ridge: ridge term of the weight least squares (Eq. 2).
        context_std, weight_std: standard deviations of the diagonal covariance prior
            (docs/method.md, Sec. 2).
        context_bounds: (D_c, 2) box of valid contexts, or None (no check; required by
            ``next_context`` unless ``bounds`` is passed there).
        alpha: Chernoff alpha of the entropy bound (Eq. 16).
        prediction: the point prediction of ``predict`` and the distribution of
            ``predict_distribution``: ``"top_component"`` (the default: the component of
            largest conditional weight pi_k(c) alone, mean mu_k(c), Eq. 9) or
            ``"mixture_mean"`` (the paper's reading: the moment-matched mixture, mean
            sum_k pi_k(c) mu_k(c)); docs/method.md, Secs. 8 and 15.
        mean_precision_prior: the BGMM's mean-precision prior beta_0: a number > 0 (default
            0.01, docs/method.md Sec. 15; the paper's is 1), None (scikit-learn's default, 1)
            or ``"auto"``: one fit per value of :data:`bpromp_jax.bgmm.MEAN_PRECISION_GRID`
            (vmapped) and the fit of the largest full evidence lower bound is kept
            (docs/method.md, Sec. 13).
        strategy: how ``next_context`` / ``next_contexts`` choose: a registered name
            (:data:`bpromp_jax.strategies.STRATEGIES`; default ``"entropy"``, the paper's
            argmax of H_lower, Algorithm 1), an import path ``"package.module:Class"``, a
            strategy class, or a strategy object (:class:`bpromp_jax.strategies.Strategy`). A
            name, import path or class is built with this estimator's BGMM settings,
            ``alpha``, ``prediction`` and ``mean_precision_prior``, those of them it takes
            (:func:`bpromp_jax.strategies.strategy_options`); an object keeps its own.
        random_state: seeds the BGMM initialisation, the strategy's draws and sampling: an
            int, a ``jax.random.key``, a RandomState or None. The fit uses
            ``k_fit, k_select = jax.random.split(key)`` as the experiment runner does for one
            repetition (:func:`bpromp_jax.experiment.model_step`), so the same demonstrations
            and key give the runner's request.
        **BGMM settings** ``weight_concentration_prior_type``, ``max_iter``, ``tol``, ``n_init``,
        ``init_params`` are passed to :class:`bpromp_jax.BayesianGaussianMixture`.

    The fit, the requests and the entropies run through the strategy's padded, compiled
    functions, the ones the experiment runner evaluates: ``fit`` is
    :func:`bpromp_jax.acquisition.fit_model` and ``strategy.fit`` on the demonstrations padded
    to a power of two (at least 8 rows), ``next_context`` is ``strategy.select`` (grid) or
    ``strategy.select_in_box`` (box), ``next_contexts`` ``strategy.select_batch`` /
    ``select_batch_in_box``.

    Fitted attributes: ``basis_`` (:class:`bpromp_jax.promp.RBFBasis`), ``mixture_`` (the
    fitted :class:`bpromp_jax.BayesianGaussianMixture` over ``[c, w]``, contexts first),
    ``model_`` (:class:`bpromp_jax.predictive.ConditionalModel`), ``model_fit_``
    (:class:`bpromp_jax.acquisition.ModelFit`), ``strategy_`` (the strategy object) and
    ``strategy_model_`` (its model), ``weights_`` (N, M*D), ``contexts_`` (N, D_c),
    ``n_context_``, ``n_steps_``, ``n_dims_``, ``mean_precision_prior_`` (the beta_0 fitted
    with: the chosen one under ``"auto"``, 1.0 for None).
    """

    # checked by ``fit`` before any work (scikit-learn's parameter validation)
    _parameter_constraints: ClassVar[dict] = {
        "n_basis": [Interval(Integral, 1, None, closed="left")],
        "n_components": [Interval(Integral, 1, None, closed="left"), None],
        "n_steps": [Interval(Integral, 2, None, closed="left"), None],
        "normalize_basis": ["boolean"],
        "ridge": [Interval(Real, 0, None, closed="left")],
        "context_std": [Interval(Real, 0, None, closed="neither")],
        "weight_std": [Interval(Real, 0, None, closed="neither")],
        "context_bounds": ["array-like", None],
        "alpha": [Interval(Real, 0, 1, closed="neither")],
        "prediction": [StrOptions(set(predictive.PREDICTIONS))],
        "mean_precision_prior": [
            Interval(Real, 0, None, closed="neither"),
            StrOptions({AUTO}),
            None,
        ],
        "strategy": [str, type, Strategy],
        **{
            name: BayesianGaussianMixture._parameter_constraints[name]
            for name in (
                "weight_concentration_prior_type",
                "max_iter",
                "tol",
                "n_init",
                "init_params",
            )
        },
        "random_state": ["random_state", jax.Array],
    }

    def __init__(
        self,
        *,
        n_basis: int = 20,
        n_components: int | None = None,
        n_steps: int | None = None,
        normalize_basis: bool = False,
        ridge: float = 0.0,
        context_std: float = 0.1,
        weight_std: float = 1.0,
        context_bounds: ArrayLike | None = None,
        alpha: float = 0.5,
        prediction: str = DEFAULT_PREDICTION,
        mean_precision_prior: float | str | None = DEFAULT_MEAN_PRECISION_PRIOR,
        strategy: str | type | Strategy = "entropy",
        weight_concentration_prior_type: str = "dirichlet_process",
        max_iter: int = 100,
        tol: float = 1e-3,
        n_init: int = 1,
        init_params: str = "kmeans",
        random_state: int | np.random.RandomState | jax.Array | None = None,
    ):
        self.n_basis = n_basis
        self.n_components = n_components
        self.n_steps = n_steps
        self.normalize_basis = normalize_basis
        self.ridge = ridge
        self.context_std = context_std
        self.weight_std = weight_std
        self.context_bounds = context_bounds
        self.alpha = alpha
        self.prediction = prediction
        self.mean_precision_prior = mean_precision_prior
        self.strategy = strategy
        self.weight_concentration_prior_type = weight_concentration_prior_type
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.init_params = init_params
        self.random_state = random_state

    def _validate_params(self) -> None:
        """scikit-learn's parameter validation, and bools refused as beta_0."""
        super()._validate_params()
        check_mean_precision_prior(self.mean_precision_prior)

    # -- input handling --------------------------------------------------------------------

    def _bounds(self, n_context: int) -> np.ndarray | None:
        if self.context_bounds is None:
            return None
        return check_box(self.context_bounds, n_context, name="context_bounds")

    def _check_contexts(self, contexts, n_context: int | None = None) -> np.ndarray:
        c = real_array("contexts", contexts)
        if c.ndim == 1:
            c = c[:, None] if n_context in (None, 1) else c[None, :]
        if c.ndim != 2:
            raise ValueError(f"contexts must be a 2-D array (N, D_c), got shape {c.shape}")
        if c.shape[0] == 0:
            raise ValueError("contexts is empty: pass at least one context")
        if n_context is not None and c.shape[1] != n_context:
            raise ValueError(
                f"contexts have {c.shape[1]} dimensions, the model was fitted with {n_context}"
            )
        check_finite("contexts", c)
        bounds = self._bounds(c.shape[1])
        if bounds is not None:
            out = (c < bounds[:, 0]) | (c > bounds[:, 1])
            if np.any(out):
                i, j = np.argwhere(out)[0]
                raise ValueError(
                    f"context {i} is outside the declared bounds in dimension {j}: "
                    f"{c[i, j]} not in [{bounds[j, 0]}, {bounds[j, 1]}]"
                )
        return c

    def _trajectories(self, trajectories) -> np.ndarray:
        if isinstance(trajectories, np.ndarray | jax.Array) and np.ndim(trajectories) in (2, 3):
            tr = real_array("trajectories", trajectories)
            if tr.ndim == 2:  # (N, T): one dimension
                tr = tr[:, :, None]
            if tr.shape[1] < 2:
                raise ValueError(f"trajectories need at least 2 time steps, got {tr.shape[1]}")
            check_finite("trajectories", tr)
            if self.n_steps is not None and self.n_steps != tr.shape[1]:
                tr = promp.align_trajectories(list(tr), self.n_steps)
            return tr
        if isinstance(trajectories, Sequence) and not isinstance(trajectories, str | bytes):
            if len(trajectories) == 0:
                raise ValueError("no trajectories given")
            trajectories = [real_array(f"trajectory {i}", t) for i, t in enumerate(trajectories)]
            lengths = [len(t) for t in trajectories]
            n_steps = self.n_steps if self.n_steps is not None else max(lengths)
            return promp.align_trajectories(trajectories, n_steps)
        raise ValueError(
            "trajectories must be an array (N, T, D) or a list of (T_i, D) arrays, "
            f"got {type(trajectories).__name__}"
        )

    # -- fitting ---------------------------------------------------------------------------

    def fit(
        self, contexts: ArrayLike, trajectories: ArrayLike | Sequence[ArrayLike]
    ) -> BayesianProMP:
        """Fit to contexts (N, D_c) and trajectories (N, T, D) or a list of (T_i, D).

        The computation's precision follows the input, as in scikit-learn: float32 when both
        are float32 arrays, float64 otherwise (a scoped ``jax.enable_x64``; the global setting
        is left as it was). Returns self.

        Raises:
            ValueError: a parameter out of its range (e.g. ``context_std <= 0``, ``alpha`` not
                in (0, 1), an unknown ``prediction``), or bad contexts / trajectories.
        """
        self._validate_params()
        dtype = np.float32 if _is_float32(contexts) and _is_float32(trajectories) else np.float64
        with jax.enable_x64(dtype == np.float64):
            return self._fit(contexts, trajectories, dtype)

    def _fit(self, contexts, trajectories, dtype):
        c = self._check_contexts(contexts)
        tr = self._trajectories(trajectories)
        n = c.shape[0]
        if tr.shape[0] != n:
            raise ValueError(f"got {n} contexts but {tr.shape[0]} trajectories")
        if n < 2:
            raise ValueError(f"a Bayesian ProMP needs at least 2 demonstrations, got {n}")
        _, n_steps, n_dims = tr.shape
        basis = promp.rbf_basis(
            n_steps, self.n_basis, n_dims, normalize=self.normalize_basis, dtype=dtype
        )
        w = np.asarray(promp.fit_weights(basis, jnp.asarray(tr, dtype), self.ridge), dtype=dtype)
        return self._fit_joint(c, w, basis, n_steps, n_dims, dtype)

    def _max_components(self) -> int:
        return _PAPER_MAX_COMPONENTS if self.n_components is None else int(self.n_components)

    def _bgmm_config(self) -> bgmm.BGMMConfig:
        return bgmm.BGMMConfig(
            weight_concentration_prior_type=self.weight_concentration_prior_type,
            tol=float(self.tol),
            max_iter=int(self.max_iter),
            n_init=int(self.n_init),
            init_params=self.init_params,
        )

    def _acquisition_config(self, n_context: int) -> acquisition.AcquisitionConfig:
        """This estimator's BGMM (and entropy) settings."""
        return acquisition.AcquisitionConfig(
            n_context=n_context,
            max_components=self._max_components(),
            bgmm=self._bgmm_config(),
            alpha=float(self.alpha),
            mean_precision_prior=self.mean_precision_prior,
        )

    def _strategy(self, n_context: int) -> Strategy:
        """The strategy object: a registered name, an import path or a class built with this
        estimator's settings (those it takes); an object as it is."""
        spec, options = self.strategy, {}
        if isinstance(spec, str | type):
            takes = strategies.strategy_options(spec)
            settings = {
                "max_components": self._max_components(),
                "bgmm": self._bgmm_config(),
                "alpha": float(self.alpha),
                "prediction": self.prediction,
                "mean_precision_prior": self.mean_precision_prior,
            }
            options = {k: v for k, v in settings.items() if k in takes}
        return strategies.resolve_strategy(spec, n_context, **options)

    def _fit_joint(self, c, w, basis, n_steps, n_dims, dtype):
        """The strategy's fit and the BGMM over rows [c, w] (N, D_c + D_w), padded."""
        n = c.shape[0]
        dc, dw = c.shape[1], w.shape[1]
        strategy = self._strategy(dc)
        config = strategy.acquisition_config or self._acquisition_config(dc)
        prior = jnp.asarray(
            paper_covariance_prior(dc, dw, self.context_std, self.weight_std), dtype
        )
        X = np.zeros((_bucket(n), dc + dw), dtype)
        X[:n] = np.concatenate([c.astype(dtype), w], axis=1)
        X = jnp.asarray(X)
        key = _key(self.random_state)
        k_fit, _ = jax.random.split(key)
        n_demos = jnp.asarray(n, jnp.int32)
        # the BGMM (as the runner measures it) and the strategy's own model, which is this
        # fit when the strategy says so (Ours, Random: the same compiled fit on this key)
        model, model_fit = acquisition.fit_model_compiled(k_fit, X, n_demos, prior, config=config)
        self.strategy_ = strategy
        if strategy.fits_conditional_model and strategy.acquisition_config == config:
            self.strategy_model_ = model
        else:
            self.strategy_model_ = strategy.fit(k_fit, X, n_demos, prior)
        self.key_, self.data_, self.covariance_prior_ = key, X, prior
        self.model_fit_ = model_fit
        return self._set_derived(c, w, basis, n_steps, n_dims, model, config)

    def _set_derived(self, c, w, basis, n_steps, n_dims, model, config) -> BayesianProMP:
        """The fitted attributes that follow from the fit (``model_fit_``) and the data (a
        fit, or :meth:`load`)."""
        fit = self.model_fit_
        n = c.shape[0]
        beta0 = float(fit.mean_precision_prior)
        self.mixture_ = BayesianGaussianMixture.from_fit(
            bgmm.FitResult(*fit[:5]),
            fit.priors,
            n_features=c.shape[1] + w.shape[1],
            dtype=c.dtype,
            n_components=min(config.max_components, max(n - 1, 1)),
            covariance_type="full",
            covariance_prior=np.asarray(fit.priors.covariance),
            weight_concentration_prior_type=config.bgmm.weight_concentration_prior_type,
            mean_precision_prior=beta0,
            max_iter=config.bgmm.max_iter,
            tol=config.bgmm.tol,
            n_init=config.bgmm.n_init,
            init_params=config.bgmm.init_params,
            random_state=self.random_state if not _is_key(self.random_state) else None,
        )
        self.mean_precision_prior_ = beta0
        self.basis_ = basis
        self.model_ = model
        self.geometry_ = entropy.pair_geometry(self.model_)
        self.contexts_ = c
        self.weights_ = w
        self.n_context_, self.n_steps_, self.n_dims_ = c.shape[1], n_steps, n_dims
        return self

    def save(self, path) -> None:
        """Write the fitted model to ``path`` (one ``.npz``: arrays, and the parameters and a
        format version as JSON; no pickle), atomically. :meth:`load` reads it back without
        refitting (:mod:`bpromp_jax.saving`)."""
        from bpromp_jax import saving

        saving.save_model(self, path)

    @classmethod
    def load(cls, path) -> BayesianProMP:
        """The model :meth:`save` wrote, as it was fitted (precision included); ValueError for
        a file that is not one, or of another format version."""
        from bpromp_jax import saving

        return saving.load_model(path, cls)

    # -- prediction ------------------------------------------------------------------------

    def _dtype(self):
        return self.model_.schur.dtype

    def _conditioned(self, contexts) -> tuple[jax.Array, predictive.Conditional]:
        """Validated contexts (B, D_c) in the model's dtype and the model conditioned on them
        (Eqs. 6-10, batched); ValueError for a context so far from the data that its distance
        to a component overflows (the predictive would be NaN)."""
        check_is_fitted(self)
        c = self._check_contexts(contexts, self.n_context_)
        cj = jnp.asarray(c, self._dtype())
        cond = predictive.conditional(self.model_, cj)
        maha = np.asarray(cond.mahalanobis)
        far = ~np.all(np.isfinite(maha), axis=-1)
        if np.any(far):
            i = int(np.argmax(far))
            raise ValueError(
                f"context {i} ({c[i].tolist()}) is too far from the demonstrations: its distance "
                f"to the mixture overflows in {np.dtype(self._dtype()).name}; declare "
                "context_bounds or query nearer the data"
            )
        return cj, cond

    def _conditioned_at(self, context) -> predictive.Conditional:
        """The model conditioned on ONE context (D_c,) (checked as ``_conditioned``)."""
        one = np.atleast_2d(np.asarray(context, dtype=float)).reshape(1, -1)
        return jax.tree.map(lambda a: a[0], self._conditioned(one)[1])

    def predict(self, contexts: ArrayLike) -> np.ndarray:
        """Predicted trajectories for contexts (B, D_c); (B, T, D): the mean of the most likely
        component (``prediction="top_component"``, the default) or E[tau | c]
        (``"mixture_mean"``)."""
        return self.predict_distribution(contexts).mean

    @_in_model_precision
    def predict_distribution(
        self, contexts: ArrayLike, full_covariance: bool = False
    ) -> TrajectoryDistribution:
        """Mean and total / aleatoric / epistemic spread of p(tau | c) (TrajectoryDistribution).

        Under ``prediction="top_component"`` these are the moments of the component of largest
        conditional weight at each context.
        """
        c, cond = self._conditioned(contexts)
        mom = _moments(self.model_, cond, predictive.check_prediction(self.prediction))
        phi = promp.block_basis(self.basis_).astype(mom.mean.dtype)  # (T*D, M*D)
        shape = (c.shape[0], self.n_steps_, self.n_dims_)

        def traj_cov(cov):
            return jnp.einsum("ta,bac,sc->bts", phi, cov, phi)

        def traj_std(cov):
            var = jnp.einsum("ta,bac,tc->bt", phi, cov, phi)
            return np.sqrt(np.maximum(np.asarray(var, dtype=float), 0.0)).reshape(shape)

        mean = np.asarray(jnp.einsum("ta,ba->bt", phi, mom.mean), dtype=float).reshape(shape)
        out = TrajectoryDistribution(
            mean=mean,
            total_std=traj_std(mom.total),
            aleatoric_std=traj_std(mom.aleatoric),
            epistemic_std=traj_std(mom.epistemic),
        )
        if full_covariance:
            out = out._replace(
                total_cov=np.asarray(traj_cov(mom.total), dtype=float),
                aleatoric_cov=np.asarray(traj_cov(mom.aleatoric), dtype=float),
                epistemic_cov=np.asarray(traj_cov(mom.epistemic), dtype=float),
            )
        return out

    def aleatoric_covariance(self, contexts: ArrayLike) -> np.ndarray:
        """Aleatoric covariance of tau (time-major) for contexts (B, D_c); (B, T*D, T*D)."""
        return self.predict_distribution(contexts, full_covariance=True).aleatoric_cov

    @_in_model_precision
    def sample(
        self,
        context: ArrayLike,
        n_samples: int = 1,
        random_state: int | np.random.RandomState | jax.Array | None = None,
    ) -> np.ndarray:
        """Trajectories drawn from p(tau | c) at ONE context (D_c,); (n_samples, T, D): from the
        distribution ``predict_distribution`` summarises (under ``"top_component"`` its most
        likely component alone, under ``"mixture_mean"`` the whole conditional mixture)."""
        check_int("n_samples", n_samples, 1)
        rule = predictive.check_prediction(self.prediction)
        cond = self._conditioned_at(context)
        rs = self.random_state if random_state is None else random_state
        key = rs if _is_key(rs) else jax.random.key(_seed(rs))
        w = predictive.sample_weights(key, self.model_, cond, int(n_samples), prediction=rule)
        return np.asarray(promp.reconstruct(self.basis_, w), dtype=float)

    @_in_model_precision
    def epistemic_entropy(self, contexts: ArrayLike, bound: str = "lower") -> np.ndarray:
        """H_lower (or the KL upper bound) of the epistemic part at contexts (B, D_c); (B,)."""
        c, _ = self._conditioned(contexts)
        h = entropy.epistemic_entropy(
            self.model_, c, alpha=float(self.alpha), bound=bound, geometry=self.geometry_
        )
        return np.asarray(h, dtype=float)

    def _search_strategy(self, n_starts, search_steps, density_weight) -> Strategy:
        """The fitted strategy, its box search or information density set by the call's
        options (only the entropy strategies, ``"entropy"`` and ``"ours_density"``, take
        them)."""
        options = {
            k: v for k, v in (("n_starts", n_starts), ("n_steps", search_steps)) if v is not None
        }
        strategy = self.strategy_
        if not options and density_weight is None:
            return strategy
        if not isinstance(strategy, Ours):
            raise ValueError(
                "n_starts, search_steps and density_weight set the entropy strategy's search; "
                f"strategy {strategy.name!r} has settings of its own"
            )
        if "n_starts" in options:
            check_int("n_starts", options["n_starts"], 1)
        if "n_steps" in options:
            check_int("search_steps", options["n_steps"], 0)
        if density_weight is not None:
            lam = check_density_weight(density_weight)
            if isinstance(strategy, strategies.OursDensity) or lam > 0:
                fields = {f.name: getattr(strategy, f.name) for f in dataclasses.fields(Ours)}
                strategy = strategies.OursDensity(**fields, density_weight=lam)
        return dataclasses.replace(strategy, **options)

    def _keys(self, random_state) -> tuple[jax.Array, jax.Array]:
        """(the round's key, the selection's key): the fit's, or from ``random_state``."""
        key = self.key_ if random_state is None else _key(random_state)
        return key, jax.random.split(key)[1]

    def _grid(self, grid, exclude) -> tuple[jax.Array, jax.Array]:
        g = jnp.asarray(self._check_contexts(grid, self.n_context_), self._dtype())
        if exclude is None:
            return g, jnp.zeros(g.shape[0], bool)
        ex = np.asarray(exclude, dtype=bool)
        if ex.shape != (g.shape[0],):
            raise ValueError(f"exclude must have shape ({g.shape[0]},), got {ex.shape}")
        if np.all(ex):
            raise ValueError("every grid point is excluded")
        return g, jnp.asarray(ex)

    def _box(self, bounds) -> jax.Array:
        b = self._bounds(self.n_context_) if bounds is None else check_box(bounds, self.n_context_)
        if b is None:
            raise ValueError("next_context needs a grid, bounds, or the context_bounds parameter")
        declared = self._bounds(self.n_context_)
        if declared is not None and (
            np.any(b[:, 0] < declared[:, 0]) or np.any(b[:, 1] > declared[:, 1])
        ):
            raise ValueError(
                f"bounds {b.tolist()} reach outside context_bounds {declared.tolist()}: the "
                "context found there could not be predicted"
            )
        return jnp.asarray(b, self._dtype())

    @_in_model_precision
    def next_context(
        self,
        grid: ArrayLike | None = None,
        bounds: ArrayLike | None = None,
        exclude: ArrayLike | None = None,
        n_starts: int | None = None,
        search_steps: int | None = None,
        random_state: int | np.random.RandomState | jax.Array | None = None,
        density_weight: float | None = None,
    ) -> np.ndarray:
        """The context to demonstrate next, by the strategy: ``strategy.select`` over ``grid``
        (G, D_c), or ``strategy.select_in_box`` in ``bounds`` (D_c, 2) (default:
        ``context_bounds``); (D_c,).

        For the paper's entropy strategy that is the argmax of H_lower over the grid, or, in a
        box, the best of 512 uniform contexts polished by projected gradient ascent from it and
        ``n_starts`` (32) random starts for ``search_steps`` (100) steps. ``exclude`` (G,) bool
        marks grid points not to propose (e.g. already demonstrated). ``density_weight``
        lambda > 0 (beyond the paper) maximises the information density
        H_lower(c) + lambda log p(c) instead, p the density of the demonstrated contexts
        (docs/method.md, Sec. 11). ``random_state`` None uses the fit's selection key (the
        runner's request for the fit's ``random_state``).
        """
        strategy = self._search_strategy(n_starts, search_steps, density_weight)
        _, key = self._keys(random_state)
        if grid is not None:
            g, ex = self._grid(grid, exclude)
            index, _ = strategy.select(key, self.strategy_model_, g, ex)
            return np.asarray(g[index], dtype=float)
        context = strategy.select_in_box(key, self.strategy_model_, self._box(bounds))
        return np.asarray(context, dtype=float)

    @_in_model_precision
    def next_contexts(
        self,
        q: int,
        grid: ArrayLike | None = None,
        bounds: ArrayLike | None = None,
        exclude: ArrayLike | None = None,
        n_starts: int | None = None,
        search_steps: int | None = None,
        random_state: int | np.random.RandomState | jax.Array | None = None,
        density_weight: float | None = None,
    ) -> np.ndarray:
        """``q`` contexts for one round of demonstrations (beyond the paper); (q, D_c).

        The strategy's ``select_batch`` (grid) or ``select_batch_in_box`` (box): the
        kriging-believer rule (docs/method.md, Sec. 12), :meth:`next_context`, then the
        predicted weights there are believed as a pseudo-demonstration, the model is refitted
        and the next context chosen, ``q`` times, in one compiled call. On a ``grid`` the
        contexts are distinct grid points. Round j fits with ``jax.random.split(key, q)[j]``
        (the runner's rounds), so the first context of a round can differ from
        :meth:`next_context`'s, which uses the fit's model. Options as for
        :meth:`next_context`; ``random_state`` None uses the fit's key. This estimator is
        left as it is.
        """
        check_int("q", q, 1)
        strategy = self._search_strategy(n_starts, search_steps, density_weight)
        key, _ = self._keys(random_state)
        n = jnp.asarray(len(self.contexts_), jnp.int32)
        X, prior = self.data_, self.covariance_prior_
        if grid is not None:
            g, ex = self._grid(grid, exclude)
            allowed = int(np.sum(~np.asarray(ex)))
            if q > allowed:
                raise ValueError(f"q = {q} exceeds the {allowed} grid points not excluded")
            picks = strategy.select_batch(key, X, n, prior, g, ex, int(q))
            return np.asarray(g[picks], dtype=float)
        contexts = strategy.select_batch_in_box(key, X, n, prior, self._box(bounds), int(q))
        return np.asarray(contexts, dtype=float)

    @_in_model_precision
    def condition_via_points(
        self, context: ArrayLike, times: ArrayLike, positions: ArrayLike, noise: float = 1e-6
    ) -> ConditionedProMP:
        """Condition p(w | c) at ONE context on via-points.

        Each component's Student-t is moment-matched to a Gaussian (covariance
        dof'/(dof' - 2) times its scale; the dof rule of :mod:`bpromp_jax.predictive`) and then
        conditioned on ``positions`` (V, D) at integer ``times`` (V,) with ``noise`` variance.
        The components are those of ``prediction`` (``"top_component"``: the most likely one
        at ``context`` alone, weight 1; ``"mixture_mean"``: every one, reweighted by the
        via-points' likelihood).
        """
        rule = predictive.check_prediction(self.prediction)
        cond = self._conditioned_at(context)
        log_w = predictive.prediction_log_weights(cond, prediction=rule)
        w = jnp.exp(log_w)
        dof = jnp.where(w > 0, cond.dofs, 3.0)
        factor = dof / (dof - 2.0) * (cond.aleatoric_factor + cond.epistemic_factor)
        covs = factor[:, None, None] * self.model_.schur
        k = self.mixture_.n_components  # the fitted components (the masked slots dropped)
        weights, means, covs = promp.condition_mixture(
            self.basis_, w[:k], cond.means[:k], covs[:k], times, positions, noise
        )
        mean_w = jnp.sum(weights[:, None] * means, axis=0)
        return ConditionedProMP(
            weights=np.asarray(weights, dtype=float),
            means=np.asarray(means, dtype=float),
            covs=np.asarray(covs, dtype=float),
            mean_trajectory=np.asarray(promp.reconstruct(self.basis_, mean_w), dtype=float),
        )
