"""``BayesianProMP``: the estimator users import (scikit-learn conventions, numpy out).

It wraps the functional core: :mod:`bpromp_jax.promp` (basis and weights),
:class:`bpromp_jax.BayesianGaussianMixture` (the joint model over ``[c, w]``),
:mod:`bpromp_jax.predictive` (p(w | c)), :mod:`bpromp_jax.entropy` and
:mod:`bpromp_jax.acquisition`. Defaults are the paper's: 20 RBFs, K = min(5, N - 1), covariance
prior standard deviations 0.1 on contexts and 1 on weights, scikit-learn's other defaults.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from numbers import Integral, Real
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike
from sklearn.base import BaseEstimator, clone
from sklearn.utils import check_random_state
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import check_is_fitted

from bpromp_jax import acquisition, bgmm, entropy, predictive, promp
from bpromp_jax._pickling import PreservesPrecision
from bpromp_jax.mixture import BayesianGaussianMixture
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


@functools.partial(jax.jit, static_argnames=("prediction",))
def _moments(model, cond, prediction="mixture_mean"):
    """Weight moments for conditionals ``cond`` (batched over contexts)."""
    return jax.vmap(lambda c: predictive.weight_moments(model, c, prediction=prediction))(cond)


_full_bound = jax.jit(bgmm.fit_full_lower_bound, static_argnames="config")


def _full_lower_bound(mixture: BayesianGaussianMixture, X: np.ndarray) -> float:
    """:func:`bpromp_jax.bgmm.fit_full_lower_bound` of a fitted mixture on its data X (N, d),
    rows padded to a power of two (one compiled bound serves many N)."""
    n = X.shape[0]
    n_pad = max(8, 1 << (n - 1).bit_length())
    Xp = np.zeros((n_pad, X.shape[1]), X.dtype)
    Xp[:n] = X
    mask = jnp.arange(n_pad) < n
    state, priors = mixture._slot_state, mixture.priors_
    return float(_full_bound(jnp.asarray(Xp), state, priors, mask, config=mixture.config_))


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


class BayesianProMP(PreservesPrecision, BaseEstimator):
    """Contextual ProMP learned with a variational Bayesian GMM over ``[c, w]``.

    Parameters:
        n_basis: RBFs per dimension (paper: 20).
        n_components: K; None for the paper's rule K = min(5, N - 1).
        n_steps: T to align list inputs to (None: the longest demonstration).
        normalize_basis: normalise the RBF features (the paper does not say; default False).
        ridge: ridge term of the weight least squares (Eq. 2).
        context_std, weight_std: standard deviations of the diagonal covariance prior
            (docs/method.md, Sec. 2).
        context_bounds: (D_c, 2) box of valid contexts, or None (no check; required by
            ``next_context`` unless ``bounds`` is passed there).
        alpha: Chernoff alpha of the entropy bound (Eq. 16).
        prediction: the point prediction of ``predict`` and the distribution of
            ``predict_distribution``: ``"mixture_mean"`` (the moment-matched mixture, mean
            sum_k pi_k(c) mu_k(c)) or ``"top_component"`` (the component of largest conditional
            weight pi_k(c) alone, mean mu_k(c), Eq. 9); docs/method.md, Sec. 8.
        mean_precision_prior: the BGMM's mean-precision prior beta_0: a number > 0, None
            (scikit-learn's default, 1) or ``"auto"``: one fit per value of
            :data:`bpromp_jax.bgmm.MEAN_PRECISION_GRID` and the fit of the largest full
            evidence lower bound is kept (docs/method.md, Sec. 13).
        random_state: seeds the BGMM initialisation and sampling.
        **BGMM settings** ``weight_concentration_prior_type``, ``max_iter``, ``tol``, ``n_init``,
        ``init_params`` are passed to :class:`bpromp_jax.BayesianGaussianMixture`.

    Fitted attributes: ``basis_`` (:class:`bpromp_jax.promp.RBFBasis`), ``mixture_`` (the
    fitted :class:`bpromp_jax.BayesianGaussianMixture` over ``[c, w]``, contexts first),
    ``model_`` (:class:`bpromp_jax.predictive.ConditionalModel`), ``weights_`` (N, M*D),
    ``contexts_`` (N, D_c), ``n_context_``, ``n_steps_``, ``n_dims_``,
    ``mean_precision_prior_`` (the beta_0 fitted with: the chosen one under ``"auto"``, 1.0
    for None).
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
        **{
            name: BayesianGaussianMixture._parameter_constraints[name]
            for name in (
                "weight_concentration_prior_type",
                "max_iter",
                "tol",
                "n_init",
                "init_params",
                "random_state",
            )
        },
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
        prediction: str = "mixture_mean",
        mean_precision_prior: float | str | None = None,
        weight_concentration_prior_type: str = "dirichlet_process",
        max_iter: int = 100,
        tol: float = 1e-3,
        n_init: int = 1,
        init_params: str = "kmeans",
        random_state: int | np.random.RandomState | None = None,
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

    def _fit_joint(self, c, w, basis, n_steps, n_dims, dtype):
        """The mixture over rows [c, w] (N, D_c + D_w) and everything derived from it."""
        n = c.shape[0]
        dc, dw = c.shape[1], w.shape[1]
        k = (
            self.n_components
            if self.n_components is not None
            else min(_PAPER_MAX_COMPONENTS, n - 1)
        )
        if not 1 <= k <= n:
            raise ValueError(f"n_components must be in [1, N = {n}], got {k}")
        prior = paper_covariance_prior(dc, dw, self.context_std, self.weight_std)
        X = np.concatenate([c.astype(dtype), w], axis=1)
        auto = self.mean_precision_prior == AUTO
        random_state = self.random_state
        if auto and not isinstance(random_state, Integral):  # one draw: the same start for all
            random_state = _seed(random_state)

        def fit_mixture(beta0):
            mixture = BayesianGaussianMixture(
                n_components=k,
                covariance_type="full",
                covariance_prior=prior,
                weight_concentration_prior_type=self.weight_concentration_prior_type,
                mean_precision_prior=beta0,
                max_iter=self.max_iter,
                tol=self.tol,
                n_init=self.n_init,
                init_params=self.init_params,
                random_state=random_state,
            )
            # K_max slots, the last max(0, K_max - K) masked: one compiled fit and one compiled
            # predictive serve every N (the paper's K = min(5, N - 1) changes with N)
            mixture._component_slots = max(_PAPER_MAX_COMPONENTS, k)
            return mixture.fit(X)

        if auto:
            # one fit per grid value (one compiled fit serves them all, beta_0 being data),
            # the fit of the largest full lower bound kept (docs/method.md, Sec. 13)
            grid = bgmm.MEAN_PRECISION_GRID
            fits = [fit_mixture(beta0) for beta0 in grid]
            bounds = np.array([_full_lower_bound(m, X) for m in fits])
            best = int(bgmm.best_mean_precision_index(jnp.asarray(bounds), grid))
            self.mixture_, self.mean_precision_prior_ = fits[best], grid[best]
        else:
            self.mixture_ = fit_mixture(self.mean_precision_prior)
            beta0 = self.mean_precision_prior
            self.mean_precision_prior_ = 1.0 if beta0 is None else float(beta0)
        return self._set_derived(c, w, basis, n_steps, n_dims)

    def _set_derived(self, c, w, basis, n_steps, n_dims) -> BayesianProMP:
        """The fitted attributes that follow from ``mixture_`` and the data (a fit, or
        :meth:`load`)."""
        self.basis_ = basis
        self.model_ = predictive.conditional_model(
            self.mixture_._slot_state, self.mixture_.config_, n_context=c.shape[1]
        )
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
        """Predicted trajectories for contexts (B, D_c); (B, T, D): E[tau | c] (the default
        ``prediction``) or the mean of the most likely component."""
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
        random_state: int | np.random.RandomState | None = None,
    ) -> np.ndarray:
        """Trajectories drawn from p(tau | c) at ONE context (D_c,); (n_samples, T, D)."""
        check_int("n_samples", n_samples, 1)
        cond = self._conditioned_at(context)
        seed = _seed(self.random_state if random_state is None else random_state)
        w = predictive.sample_weights(jax.random.key(seed), self.model_, cond, int(n_samples))
        return np.asarray(promp.reconstruct(self.basis_, w), dtype=float)

    @_in_model_precision
    def epistemic_entropy(self, contexts: ArrayLike, bound: str = "lower") -> np.ndarray:
        """H_lower (or the KL upper bound) of the epistemic part at contexts (B, D_c); (B,)."""
        c, _ = self._conditioned(contexts)
        h = entropy.epistemic_entropy(
            self.model_, c, alpha=float(self.alpha), bound=bound, geometry=self.geometry_
        )
        return np.asarray(h, dtype=float)

    @_in_model_precision
    def next_context(
        self,
        grid: ArrayLike | None = None,
        bounds: ArrayLike | None = None,
        exclude: ArrayLike | None = None,
        n_starts: int = 32,
        n_steps: int = 100,
        random_state: int | np.random.RandomState | None = None,
        density_weight: float = 0.0,
    ) -> np.ndarray:
        """The context to demonstrate next: argmax of H_lower over ``grid`` (G, D_c), or by
        continuous search in ``bounds`` (D_c, 2) (default: ``context_bounds``).

        ``exclude`` (G,) bool marks grid points not to propose (e.g. already demonstrated).
        ``density_weight`` lambda > 0 (beyond the paper) maximises the information density
        H_lower(c) + lambda log p(c) instead, p the density of the demonstrated contexts
        (docs/method.md, Sec. 11); 0 is the paper's acquisition.
        """
        check_is_fitted(self)
        check_int("n_starts", n_starts, 1)
        check_int("n_steps", n_steps, 0)
        lam = check_density_weight(density_weight)
        if grid is not None:
            g, _ = self._conditioned(grid)
            ex = None
            if exclude is not None:
                ex = np.asarray(exclude, dtype=bool)
                if ex.shape != (g.shape[0],):
                    raise ValueError(f"exclude must have shape ({g.shape[0]},), got {ex.shape}")
                if np.all(ex):
                    raise ValueError("every grid point is excluded")
                ex = jnp.asarray(ex)
            # lambda = 0: H_lower alone, the paper's acquisition (select_from_grid's score)
            scores = acquisition.information_density(self.model_, g, lam, float(self.alpha))
            context = g[acquisition.argmax_grid(scores, ex)]
            return np.asarray(context, dtype=float)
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
        seed = _seed(self.random_state if random_state is None else random_state)
        context, _ = acquisition.continuous_search(
            jax.random.key(seed),
            self.model_,
            jnp.asarray(b, self._dtype()),
            n_starts=int(n_starts),
            n_steps=int(n_steps),
            alpha=float(self.alpha),
            density_weight=lam,
        )
        return np.asarray(context, dtype=float)

    @_in_model_precision
    def next_contexts(
        self,
        q: int,
        grid: ArrayLike | None = None,
        bounds: ArrayLike | None = None,
        exclude: ArrayLike | None = None,
        n_starts: int = 32,
        n_steps: int = 100,
        random_state: int | np.random.RandomState | None = None,
        density_weight: float = 0.0,
    ) -> np.ndarray:
        """``q`` contexts for one round of demonstrations (beyond the paper); (q, D_c).

        The kriging-believer rule (docs/method.md, Sec. 12): :meth:`next_context`, then the
        predicted weights there are believed as a pseudo-demonstration, the mixture is refitted
        and the next context chosen, ``q`` times. On a ``grid`` the contexts are distinct grid
        points (chosen ones are excluded from later rounds); ``q = 1`` is :meth:`next_context`.
        ``density_weight`` as for :meth:`next_context`. This estimator is left as it is.
        """
        check_is_fitted(self)
        check_int("q", q, 1)
        check_density_weight(density_weight)
        ex = None
        if grid is not None:
            g = self._check_contexts(grid, self.n_context_)
            ex = np.zeros(len(g), bool) if exclude is None else np.array(exclude, dtype=bool)
            if ex.shape == (len(g),) and q > int(np.sum(~ex)):
                raise ValueError(f"q = {q} exceeds the {int(np.sum(~ex))} grid points not excluded")
        dtype = self._dtype()
        believer, c, w = self, self.contexts_, self.weights_
        picks = []
        for j in range(int(q)):
            if j:
                row = np.asarray(picks[-1], dtype=dtype)[None]
                mom = _moments(
                    believer.model_,
                    predictive.conditional(believer.model_, jnp.asarray(row)),
                    predictive.check_prediction(self.prediction),
                )
                c = np.concatenate([c, row])
                w = np.concatenate([w, np.asarray(mom.mean, dtype=dtype)])
                believer = clone(self)._fit_joint(
                    c, w, self.basis_, self.n_steps_, self.n_dims_, dtype
                )
            context = believer.next_context(
                grid=grid,
                bounds=bounds,
                exclude=ex,
                n_starts=n_starts,
                n_steps=n_steps,
                random_state=random_state,
                density_weight=density_weight,
            )
            if ex is not None:
                ex[int(np.argmin(np.abs(g - context).sum(axis=1)))] = True
            picks.append(context)
        return np.stack(picks)

    @_in_model_precision
    def condition_via_points(
        self, context: ArrayLike, times: ArrayLike, positions: ArrayLike, noise: float = 1e-6
    ) -> ConditionedProMP:
        """Condition p(w | c) at ONE context on via-points.

        Each component's Student-t is moment-matched to a Gaussian (covariance
        dof'/(dof' - 2) times its scale; the dof rule of :mod:`bpromp_jax.predictive`) and then
        conditioned on ``positions`` (V, D) at integer ``times`` (V,) with ``noise`` variance.
        """
        cond = self._conditioned_at(context)
        log_w = predictive.moment_log_weights(cond)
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
