"""The paper's acquisition strategies (Sec. V) behind one interface.

Four ways of choosing the next demonstration's context, each a frozen, hashable dataclass of
static settings (usable as a ``jax.jit`` static argument) with the same four pure methods:

* :class:`Ours` -- the paper's method: a BGMM over ``[c, w]`` (K = min(5, N - 1)) and the argmax
  of the epistemic entropy H_lower(c) (Eqs. 14-16, Algorithm 1).
* :class:`Random` -- the same BGMM (it predicts exactly as :class:`Ours`), contexts drawn
  uniformly.
* :class:`GP` -- an adaptation of Maeda et al. (CoRL 2017): a Gaussian process from contexts to
  the whole weight vector (squared-exponential kernel, length scale 1, output variance 0.1^2),
  querying the context of largest predictive variance.
* :class:`Conkey19` -- an adaptation of Conkey & Hermans (Humanoids 2019): an incrementally
  grown library of joint Gaussians over ``[c, w]``, querying the context farthest (in
  Mahalanobis distance on the context block) from every component.

Interface (:class:`Strategy`)::

    fit(key, X, n_demos, covariance_prior) -> model      X (N_max, D_c + D_w), rows [c, w]
    predict(model, contexts (M, D_c)) -> (M, D_w)        mean weights E[w | c]
    select(key, model, candidates (G, D_c), exclude (G,)) -> (index () int32, scores (G,))
    select_in_box(key, model, bounds (D_c, 2)) -> context (D_c,)

Only the first ``n_demos`` rows of ``X`` are demonstrations; the rest is padding and may hold
anything (NaN included): every strategy masks it, so one compiled function serves every
``n_demos`` of a run, and all four methods ``vmap`` over repetitions (key, X, n_demos). The
returned ``scores`` are the raw acquisition values (exclusion not applied; NaN scores never
win). ``select`` never returns an excluded candidate provided at least one is allowed. The
methods check shapes (at trace time) but not values: call :func:`check_inputs` on concrete
inputs first for clear errors (empty candidate sets, wrong context dimension, NaN, n_demos out
of range).

Build strategies with :func:`make_strategy` (names in :data:`STRATEGIES`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve, solve_triangular
from jax.scipy.special import logsumexp

from bpromp_jax import acquisition, bgmm, entropy, predictive
from bpromp_jax.bayesian_promp import _check_finite
from bpromp_jax.predictive import DOF_MARGIN, ConditionalModel

Array = jax.Array

_method_jit = functools.partial(jax.jit, static_argnums=0)  # ``self`` (static config) is static


@runtime_checkable
class Strategy(Protocol):
    """What the experiment runner relies on (see the module docstring for shapes)."""

    name: str
    n_context: int

    def fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array): ...

    def predict(self, model, contexts: Array) -> Array: ...

    def select(
        self, key: Array, model, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]: ...

    def select_in_box(self, key: Array, model, bounds: Array) -> Array: ...


# ----------------------------------------------------------------------------------------------
# Shared helpers
# ----------------------------------------------------------------------------------------------


def _pick(scores: Array, exclude: Array) -> Array:
    """Argmax of ``scores`` over non-excluded candidates (NaN never wins); () int32."""
    return acquisition.argmax_grid(jnp.where(jnp.isnan(scores), -jnp.inf, scores), exclude).astype(
        jnp.int32
    )


def _concrete(*arrays) -> bool:
    """True when no argument is a tracer (values can be checked on the host)."""
    return not any(isinstance(a, jax.core.Tracer) for a in arrays)


def _float(a: Array) -> Array:
    a = jnp.asarray(a)
    return a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(float)


def uniform_in_box(key: Array, bounds: Array, n: int) -> Array:
    """``n`` contexts drawn uniformly in the box ``bounds`` (D_c, 2); (n, D_c)."""
    bounds = _float(bounds)
    lo, hi = bounds[:, 0], bounds[:, 1]
    u = jax.random.uniform(key, (n, bounds.shape[0]), dtype=bounds.dtype)
    return jnp.clip(lo + u * (hi - lo), lo, hi)


def _check_n_context(n_context: int) -> None:
    if not isinstance(n_context, int | np.integer) or n_context < 1:
        raise ValueError(f"n_context must be an int >= 1, got {n_context!r}")


def _check_positive(**values) -> None:
    for name, v in values.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")


def _check_count(**values) -> None:
    for name, v in values.items():
        if not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")


def _check_shapes(
    n_context: int,
    *,
    X: Array | None = None,
    covariance_prior: Array | None = None,
    contexts: Array | None = None,
    candidates: Array | None = None,
    exclude: Array | None = None,
    bounds: Array | None = None,
) -> None:
    """Static shape checks run at trace time (values are checked by :func:`check_inputs`)."""
    if X is not None:
        if X.ndim != 2 or X.shape[1] <= n_context:
            raise ValueError(
                f"X must have shape (N_max, D_c + D_w) with D_c = {n_context} and D_w >= 1, "
                f"got {X.shape}"
            )
        if covariance_prior is not None and covariance_prior.shape != (X.shape[1],) * 2:
            raise ValueError(
                f"covariance_prior must have shape {(X.shape[1],) * 2}, got "
                f"{covariance_prior.shape}"
            )
    for name, c in (("contexts", contexts), ("candidates", candidates)):
        if c is not None and (c.ndim != 2 or c.shape[1] != n_context or c.shape[0] < 1):
            raise ValueError(f"{name} must have shape (M, {n_context}) with M >= 1, got {c.shape}")
    if exclude is not None and candidates is not None and exclude.shape != candidates.shape[:1]:
        raise ValueError(f"exclude must have shape {candidates.shape[:1]}, got {exclude.shape}")
    if bounds is not None and bounds.shape != (n_context, 2):
        raise ValueError(f"bounds must have shape ({n_context}, 2), got {bounds.shape}")


class _Interface:
    """The public methods: validate, coerce, call the jitted ``_fit`` ... methods.

    Concrete (non-traced) inputs are validated with :func:`check_inputs`'s checks first, so
    eager calls fail early with a clear ValueError; traced inputs get the static shape checks
    only. Coercion (``n_demos`` to an int32 array, ``exclude`` to bool, floats elsewhere) keeps one
    compiled function per shape whatever Python or NumPy types the caller passes.
    """

    n_context: int

    def fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array):
        """The model of the first ``n_demos`` rows of ``X`` (N_max, D_c + D_w); a pytree.

        Args:
            key: PRNG key (used by Ours/Random's k-means and Conkey19's threshold samples).
            X: (N_max, D_c + D_w) joint rows [c, w]; rows past ``n_demos`` are padding.
            n_demos: () int in [2, N_max].
            covariance_prior: (d, d) the BGMM's covariance prior (docs/method.md, Sec. 2; also
                Conkey19's prior covariance; unused by GP).
        """
        if _concrete(X, n_demos, covariance_prior):
            validate_data(X, n_demos, self.n_context, covariance_prior)
        X = _float(X)
        prior = jnp.asarray(covariance_prior, X.dtype)
        _check_shapes(self.n_context, X=X, covariance_prior=prior)
        return self._fit(key, X, jnp.asarray(n_demos, jnp.int32), prior)

    def predict(self, model, contexts: Array) -> Array:
        """Mean weights E[w | c] at contexts (M, D_c); (M, D_w)."""
        if _concrete(contexts):
            validate_contexts(contexts, self.n_context)
        contexts = _float(contexts)
        _check_shapes(self.n_context, contexts=contexts)
        return self._predict(model, contexts)

    def select(self, key: Array, model, candidates: Array, exclude: Array) -> tuple[Array, Array]:
        """The next context among candidates (G, D_c), never an ``exclude``d (G,) one.

        Returns:
            index () int32 and the raw acquisition scores (G,).
        """
        if _concrete(candidates, exclude):
            validate_candidates(candidates, self.n_context, exclude)
        candidates = _float(candidates)
        exclude = jnp.asarray(exclude, bool)
        _check_shapes(self.n_context, candidates=candidates, exclude=exclude)
        return self._select(key, model, candidates, exclude)

    def select_in_box(self, key: Array, model, bounds: Array) -> Array:
        """The next context inside the box ``bounds`` (D_c, 2) [lower, upper]; (D_c,)."""
        if _concrete(bounds):
            validate_bounds(bounds, self.n_context)
        bounds = _float(bounds)
        _check_shapes(self.n_context, bounds=bounds)
        return self._select_in_box(key, model, bounds)


# ----------------------------------------------------------------------------------------------
# Ours and Random: the paper's BGMM
# ----------------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("config",))
def bgmm_fit(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    config: acquisition.AcquisitionConfig,
) -> ConditionalModel:
    """:func:`bpromp_jax.acquisition.fit_model`'s p(w | c) (BGMM, K = min(K_max, N - 1))."""
    model, _ = acquisition.fit_model(key, X, n_demos, covariance_prior, config)
    return model


@functools.partial(jax.jit, static_argnames=("dof_margin", "prediction"))
def bgmm_predict(
    model: ConditionalModel,
    contexts: Array,
    dof_margin: float = DOF_MARGIN,
    prediction: str = "mixture_mean",
) -> Array:
    """Point predictions of w at contexts (M, D_c); (M, D_w).

    ``prediction="mixture_mean"``: E[w | c] = sum_k pi_k(c) mu_k(c) (Eqs. 7, 9);
    ``"top_component"``: mu_k(c) of the component of largest pi_k(c). Both over the components
    kept by :func:`bpromp_jax.predictive.moment_log_weights`, as ``BayesianProMP`` predicts
    (the mean of :func:`bpromp_jax.predictive.weight_moments`).
    """
    cond = predictive.conditional(model, contexts)
    return jax.vmap(lambda c: predictive.weight_moments(model, c, dof_margin, prediction).mean)(
        cond
    )


@dataclasses.dataclass(frozen=True)
class _BGMMStrategy(_Interface):
    """Common part of :class:`Ours` and :class:`Random`: fit and predict with the BGMM.

    Attributes:
        n_context: D_c, the number of leading context dimensions of the joint rows.
        max_components: K_max; K = min(K_max, N - 1) (docs/method.md, Sec. 2).
        bgmm: the BGMM's static settings (scikit-learn's defaults; full covariances).
        dof_margin: the moment rule of :func:`bpromp_jax.predictive.moment_log_weights`.
        prediction: the point prediction ``predict`` makes, one of
            :data:`bpromp_jax.predictive.PREDICTIONS` (docs/method.md, Sec. 8).
        mean_precision_prior: the BGMM's beta_0 (None: scikit-learn's default, 1).
    """

    n_context: int
    max_components: int = 5
    bgmm: bgmm.BGMMConfig = dataclasses.field(default_factory=bgmm.BGMMConfig)
    dof_margin: float = DOF_MARGIN
    prediction: str = "mixture_mean"
    mean_precision_prior: float | None = None

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_count(max_components=self.max_components)
        predictive.check_prediction(self.prediction)
        self.acquisition_config  # noqa: B018  (validates the BGMM settings)

    @property
    def acquisition_config(self) -> acquisition.AcquisitionConfig:
        """The settings of :func:`bpromp_jax.acquisition.fit_model`."""
        return acquisition.AcquisitionConfig(
            n_context=self.n_context,
            max_components=self.max_components,
            bgmm=self.bgmm,
            dof_margin=self.dof_margin,
            mean_precision_prior=self.mean_precision_prior,
        )

    def _fit(self, key, X, n_demos, covariance_prior) -> ConditionalModel:
        # Module-level jit keyed on the BGMM settings: Ours and Random share compiled code.
        return bgmm_fit(key, X, n_demos, covariance_prior, config=self.acquisition_config)

    def _predict(self, model: ConditionalModel, contexts: Array) -> Array:
        return bgmm_predict(model, contexts, dof_margin=self.dof_margin, prediction=self.prediction)


@dataclasses.dataclass(frozen=True)
class Ours(_BGMMStrategy):
    """The paper's strategy: argmax of the epistemic entropy H_lower(c) (Algorithm 1).

    ``select_in_box`` (3-D contexts, where the paper used hyperopt's TPE) evaluates H at
    ``n_box_samples`` uniform contexts and polishes the best one with
    :func:`bpromp_jax.acquisition.continuous_search` (projected Adam, ``n_starts`` further random
    starts, ``n_steps`` steps, ``learning_rate`` in box-normalised units).

    Attributes (besides :class:`_BGMMStrategy`'s):
        alpha, bound: of the entropy bound (:func:`bpromp_jax.entropy.epistemic_entropy`).
        n_box_samples: 512. n_starts: 32. n_steps: 100. learning_rate: 0.02.
    """

    name: ClassVar[str] = "ours"
    alpha: float = 0.5
    bound: str = "lower"
    n_box_samples: int = 512
    n_starts: int = 32
    n_steps: int = 100
    learning_rate: float = 0.02

    def __post_init__(self):
        super().__post_init__()
        if self.bound not in entropy.BOUNDS:
            raise ValueError(f"bound must be one of {entropy.BOUNDS}, got {self.bound!r}")
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {self.alpha}")
        _check_count(n_box_samples=self.n_box_samples, n_starts=self.n_starts)
        if not isinstance(self.n_steps, int) or self.n_steps < 0:
            raise ValueError(f"n_steps must be an int >= 0, got {self.n_steps!r}")
        _check_positive(learning_rate=self.learning_rate)

    def score(self, model: ConditionalModel, contexts: Array) -> Array:
        """H_lower at each context (M, D_c); (M,)."""
        return entropy.epistemic_entropy(model, contexts, self.alpha, self.bound, self.dof_margin)

    @_method_jit
    def _select(
        self, key: Array, model: ConditionalModel, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]:
        """argmax_c H(c) over the non-excluded candidates; ``key`` is unused."""
        scores = self.score(model, candidates)
        return _pick(scores, exclude), scores

    @_method_jit
    def _select_in_box(self, key: Array, model: ConditionalModel, bounds: Array) -> Array:
        """Best of ``n_box_samples`` uniform contexts, polished by projected gradient ascent."""
        k_samples, k_search = jax.random.split(key)
        samples = uniform_in_box(k_samples, bounds, self.n_box_samples)
        best = samples[_pick(self.score(model, samples), jnp.zeros(len(samples), bool))]
        context, _ = acquisition.continuous_search(
            k_search,
            model,
            bounds,
            n_starts=self.n_starts,
            n_steps=self.n_steps,
            learning_rate=self.learning_rate,
            alpha=self.alpha,
            bound=self.bound,
            dof_margin=self.dof_margin,
            initial=best[None],
        )
        return jnp.clip(context, bounds[:, 0], bounds[:, 1])


@dataclasses.dataclass(frozen=True)
class Random(_BGMMStrategy):
    """The Random baseline: the same BGMM as :class:`Ours`, contexts chosen uniformly.

    ``select`` draws a uniform priority per candidate from ``key`` (the returned scores) and
    takes the largest non-excluded one, i.e. a uniform choice among the allowed candidates;
    ``select_in_box`` draws one context uniformly in the box.
    """

    name: ClassVar[str] = "random"

    @_method_jit
    def _select(
        self, key: Array, model: ConditionalModel, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]:
        """A uniformly random non-excluded candidate; scores are the random priorities."""
        dtype = _float(candidates).dtype
        scores = jax.random.uniform(key, candidates.shape[:1], dtype=dtype)
        return _pick(scores, exclude), scores

    @_method_jit
    def _select_in_box(self, key: Array, model: ConditionalModel, bounds: Array) -> Array:
        """One context drawn uniformly in the box (D_c, 2); (D_c,)."""
        return uniform_in_box(key, bounds, 1)[0]


# ----------------------------------------------------------------------------------------------
# GP (Maeda et al. 2017, adapted to external contexts)
# ----------------------------------------------------------------------------------------------


class _ScoreArgmax(_Interface):
    """Selection by the largest ``score`` (GP: predictive variance; Conkey19: distance to the
    library): over the non-excluded candidates, or over ``n_box_samples`` uniform contexts in
    the box. ``key`` draws the box samples only."""

    n_box_samples: int

    @_method_jit
    def _select(self, key: Array, model, candidates: Array, exclude: Array):
        scores = self.score(model, candidates)
        return _pick(scores, exclude), scores

    @_method_jit
    def _select_in_box(self, key: Array, model, bounds: Array) -> Array:
        samples = uniform_in_box(key, bounds, self.n_box_samples)
        return samples[_pick(self.score(model, samples), jnp.zeros(len(samples), bool))]


class GPModel(NamedTuple):
    """A GP from contexts to weights fitted on padded demonstrations.

    Padding rows are decoupled: their kernel rows/columns are zero except a unit diagonal, and
    their targets are zero, so they change nothing (see :func:`gp_fit`).

    Attributes:
        contexts: (N_max, D_c) demonstrated contexts (padding zeroed).
        mask: (N_max,) bool, valid rows.
        chol: (N_max, N_max) lower Cholesky factor of the masked K + noise I.
        alpha: (N_max, D_w) (K + noise I)^{-1} (W - m) (zero on padding).
        mean: (D_w,) the prior mean m (zeros, or the demonstrations' mean).
    """

    contexts: Array
    mask: Array
    chol: Array
    alpha: Array
    mean: Array


def se_kernel(a: Array, b: Array, length_scale: float, signal_variance: float) -> Array:
    """k(a, b) = s^2 exp(-|a - b|^2 / (2 l^2)) for (A, D) x (B, D); (A, B)."""
    sq = jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return signal_variance * jnp.exp(-0.5 * sq / length_scale**2)


def gp_fit(
    X: Array,
    n_demos: Array,
    n_context: int,
    length_scale: float,
    signal_variance: float,
    noise: float,
    prior_mean: str = "zero",
) -> GPModel:
    """GP regression of the weights on the contexts over the first ``n_demos`` rows of X.

    ``K_ij = k(c_i, c_j)`` on valid pairs, 0 on pairs involving padding, plus ``noise`` on the
    valid diagonal and 1 on the padded one: K is block-diagonal [[K_valid + noise I, 0], [0, I]],
    its Cholesky factor is [[chol(K_valid + noise I), 0], [0, I]] and the padded targets are 0, so
    the posterior equals the unpadded one. Solves are Cholesky solves.
    """
    n_max = X.shape[0]
    mask = jnp.arange(n_max) < n_demos
    X = jnp.where(mask[:, None], X, 0.0)
    c, w = X[:, :n_context], X[:, n_context:]
    if prior_mean == "data":
        mean = jnp.sum(w, axis=0) / jnp.sum(mask).astype(w.dtype)
    else:
        mean = jnp.zeros(w.shape[1], w.dtype)
    resid = jnp.where(mask[:, None], w - mean, 0.0)
    pair = mask[:, None] & mask[None, :]
    k = jnp.where(pair, se_kernel(c, c, length_scale, signal_variance), 0.0)
    k = k + jnp.diag(jnp.where(mask, jnp.asarray(noise, k.dtype), 1.0))
    chol = jnp.linalg.cholesky(k)
    alpha = cho_solve((chol, True), resid)
    return GPModel(c, mask, chol, alpha, mean)


def gp_predict(
    model: GPModel, contexts: Array, length_scale: float, signal_variance: float
) -> tuple[Array, Array]:
    """Posterior mean (M, D_w) and latent variance (M,) (shared by every output) at contexts.

    mean = m + k_*^T alpha; var = s^2 - k_*^T (K + noise I)^{-1} k_* (noise-free, like
    scikit-learn's ``alpha``), clipped at 0.
    """
    ks = se_kernel(contexts, model.contexts, length_scale, signal_variance)
    ks = jnp.where(model.mask[None, :], ks, 0.0)  # (M, N_max)
    mean = model.mean + ks @ model.alpha
    v = solve_triangular(model.chol, ks.T, lower=True)  # (N_max, M)
    var = jnp.maximum(signal_variance - jnp.sum(v**2, axis=0), 0.0)
    return mean, var


@dataclasses.dataclass(frozen=True)
class GP(_ScoreArgmax):
    """The GP baseline (Maeda et al., CoRL 2017, adapted to external contexts; paper Sec. V).

    A GP from contexts to the whole weight vector w, every output sharing the kernel
    k(c, c') = s^2 exp(-|c - c'|^2 / (2 l^2)) with l = ``length_scale`` = 1 and
    s^2 = ``signal_variance`` = 0.1^2 (the paper's values), observation noise variance
    ``noise`` = 1e-8 on the diagonal (a jitter: the demonstrations are interpolated), and prior
    mean ``prior_mean`` = "zero" (scikit-learn's GaussianProcessRegressor with
    ``normalize_y=False``) or "data" (the demonstrations' mean weight vector). The prior mean
    changes predictions only, never the variance nor the queries.

    The paper's GP maps contexts to trajectories; since reconstruction ``tau = Phi w`` is linear
    and every output shares one kernel, the GP on weights gives mean trajectories
    ``Phi E[w | c]`` identical to a GP on the reconstructed trajectories, and the trajectory
    variance is the same scalar function var(c) times a fixed matrix (Phi Phi^T here, I on raw
    trajectories): the argmax of the variance, the query, is the same.

    ``select`` picks the non-excluded candidate of largest predictive variance;
    ``select_in_box`` the best of ``n_box_samples`` = 2048 contexts drawn uniformly in the box.
    ``key`` is unused by ``fit`` and ``select``.
    """

    name: ClassVar[str] = "gp"
    n_context: int
    length_scale: float = 1.0
    signal_variance: float = 0.1**2
    noise: float = 1e-8
    prior_mean: str = "zero"
    n_box_samples: int = 2048

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_positive(
            length_scale=self.length_scale, signal_variance=self.signal_variance, noise=self.noise
        )
        if self.prior_mean not in ("zero", "data"):
            raise ValueError(f"prior_mean must be 'zero' or 'data', got {self.prior_mean!r}")
        _check_count(n_box_samples=self.n_box_samples)

    @_method_jit
    def _fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> GPModel:
        """GP on the first ``n_demos`` rows of ``X``; ``key`` and ``covariance_prior`` unused."""
        return gp_fit(
            X,
            n_demos,
            self.n_context,
            self.length_scale,
            self.signal_variance,
            self.noise,
            self.prior_mean,
        )

    def mean_and_variance(self, model: GPModel, contexts: Array) -> tuple[Array, Array]:
        """Posterior mean (M, D_w) and variance (M,) at contexts (M, D_c)."""
        return gp_predict(model, contexts, self.length_scale, self.signal_variance)

    def score(self, model: GPModel, contexts: Array) -> Array:
        """The predictive variance (M,) (the acquisition value)."""
        return self.mean_and_variance(model, contexts)[1]

    @_method_jit
    def _predict(self, model: GPModel, contexts: Array) -> Array:
        """The GP mean E[w | c]; (M, D_w)."""
        return self.mean_and_variance(model, contexts)[0]


# ----------------------------------------------------------------------------------------------
# Conkey19 (Conkey & Hermans 2019, adapted to external contexts)
# ----------------------------------------------------------------------------------------------


class Conkey19Model(NamedTuple):
    """A library of joint Gaussians over ``[c, w]`` (static size K_max, masked).

    Attributes:
        means: (K_max, d) component means (0 for inactive components).
        covariances: (K_max, d, d) covariances (the prior for inactive components).
        counts: (K_max,) int32, demonstrations per component.
        thresholds: (K_max,) tau_k, the joining thresholds (0 for inactive components).
        active: (K_max,) bool.
        labels: (N_max,) int32, the component of each demonstration (-1 on padding).
    """

    means: Array
    covariances: Array
    counts: Array
    thresholds: Array
    active: Array
    labels: Array


def context_mahalanobis(context_means: Array, context_chol: Array, contexts: Array) -> Array:
    """Mahalanobis distances (not squared) of contexts (M, D_c) to K Gaussians; (M, K).

    Args:
        context_means: (K, D_c). context_chol: (K, D_c, D_c) lower Cholesky factors.
    """
    diff = contexts[None, :, :] - context_means[:, None, :]  # (K, M, D_c)
    z = jax.vmap(lambda chol, dk: solve_triangular(chol, dk.T, lower=True))(context_chol, diff)
    return jnp.sqrt(jnp.sum(z**2, axis=1)).T  # z: (K, D_c, M)


def threshold_from_distances(distances: Array, beta: float) -> Array:
    """tau = max of the distances with |d - mean(d)| <= beta std(d) (outliers dropped); ()."""
    m, s = jnp.mean(distances), jnp.std(distances)
    kept = jnp.abs(distances - m) <= beta * s
    return jnp.max(jnp.where(kept, distances, -jnp.inf))


def mahalanobis_threshold(
    key: Array, mean: Array, cov: Array, n_samples: int, beta: float
) -> Array:
    """Conkey & Hermans' threshold for the Gaussian N(mean, cov) (D,); ().

    Draws ``n_samples`` points ``x = mean + L z`` (z ~ N(0, I) from ``key``, L = chol(cov)),
    takes their Mahalanobis distances to the Gaussian and returns
    :func:`threshold_from_distances`. (The distances equal |z|: tau does not depend on the
    Gaussian, only on the samples.)
    """
    chol = jnp.linalg.cholesky(cov)
    z = jax.random.normal(key, (n_samples, mean.shape[0]), dtype=mean.dtype)
    samples = mean + z @ chol.T
    y = solve_triangular(chol, (samples - mean).T, lower=True)
    return threshold_from_distances(jnp.sqrt(jnp.sum(y**2, axis=0)), beta)


def conkey_fit(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    n_context: int,
    max_components: int,
    n_samples: int,
    beta: float,
) -> Conkey19Model:
    """Grow the library over the valid rows of ``X`` in order (a ``lax.scan`` with the mask).

    Row i (a demonstration x = [c, w]) is compared with every active component j through the
    Mahalanobis distance of c to j's context marginal N(mu_j^c, Sigma_j^cc). If the smallest
    distance is below that component's tau_j, x joins it; otherwise x opens a new component
    (mean x, covariance the prior Sigma_0). When all ``max_components`` slots are in use it joins
    the nearest component. The changed component j is then re-estimated from its N_j members:
    mean = their average; covariance = Sigma_0 if N_j = 1, else
    delta Sigma_0 + (1 - delta) Sigma_MLE with delta = exp(-N_j) and Sigma_MLE the (1/N_j)
    sample covariance; and tau_j is redrawn (:func:`mahalanobis_threshold` on the context block,
    key ``fold_in(key, i)``).
    """
    n_max, d = X.shape
    dc, kmax = int(n_context), int(max_components)
    mask = jnp.arange(n_max) < n_demos
    X = jnp.where(mask[:, None], X, 0.0)
    prior = jnp.asarray(covariance_prior, X.dtype)
    init = Conkey19Model(
        means=jnp.zeros((kmax, d), X.dtype),
        covariances=jnp.broadcast_to(prior, (kmax, d, d)),
        counts=jnp.zeros(kmax, jnp.int32),
        thresholds=jnp.zeros(kmax, X.dtype),
        active=jnp.zeros(kmax, bool),
        labels=jnp.full(n_max, -1, jnp.int32),
    )

    def step(lib: Conkey19Model, i):
        x, valid = X[i], mask[i]
        chol = jnp.linalg.cholesky(lib.covariances[:, :dc, :dc])
        dist = context_mahalanobis(lib.means[:, :dc], chol, x[None, :dc])[0]
        dist = jnp.where(lib.active, dist, jnp.inf)
        best = jnp.argmin(dist)
        n_active = jnp.sum(lib.active)
        join = (dist[best] < lib.thresholds[best]) | (n_active >= kmax)
        k = jnp.where(join, best, n_active).astype(jnp.int32)
        labels = lib.labels.at[i].set(jnp.where(valid, k, -1))
        member = labels == k
        n_k = jnp.maximum(jnp.sum(member), 1)  # 0 only on padding rows, whose update is dropped
        wk = member.astype(X.dtype)
        mean = jnp.sum(X * wk[:, None], axis=0) / n_k
        centred = (X - mean) * wk[:, None]
        mle = centred.T @ centred / n_k
        delta = jnp.exp(-n_k.astype(X.dtype))
        cov = jnp.where(n_k == 1, prior, delta * prior + (1.0 - delta) * mle)
        cov = 0.5 * (cov + cov.T)
        tau = mahalanobis_threshold(
            jax.random.fold_in(key, i), mean[:dc], cov[:dc, :dc], n_samples, beta
        )
        new = Conkey19Model(
            means=lib.means.at[k].set(mean),
            covariances=lib.covariances.at[k].set(cov),
            counts=lib.counts.at[k].set(n_k.astype(jnp.int32)),
            thresholds=lib.thresholds.at[k].set(tau),
            active=lib.active.at[k].set(True),
            labels=labels,
        )
        return jax.tree.map(lambda a, b: jnp.where(valid, a, b), new, lib), None

    lib, _ = jax.lax.scan(step, init, jnp.arange(n_max))
    return lib


def conkey_distances(model: Conkey19Model, n_context: int, contexts: Array) -> Array:
    """Smallest Mahalanobis distance of each context (M, D_c) to an active component; (M,)."""
    dc = int(n_context)
    chol = jnp.linalg.cholesky(model.covariances[:, :dc, :dc])
    dist = context_mahalanobis(model.means[:, :dc], chol, contexts)
    return jnp.min(jnp.where(model.active[None, :], dist, jnp.inf), axis=1)


def conkey_predict(model: Conkey19Model, n_context: int, contexts: Array) -> Array:
    """Gaussian-mixture regression E[w | c] with uniform component weights; (M, D_w).

    r_k(c) ∝ N(c | mu_k^c, Sigma_k^cc) over active components (log space, logsumexp) and
    mu_k(c) = mu_k^w + Sigma_k^wc (Sigma_k^cc)^{-1} (c - mu_k^c) (Cholesky solves).
    """
    dc = int(n_context)
    cov = model.covariances
    s_cc, s_wc = cov[:, :dc, :dc], cov[:, dc:, :dc]
    chol = jnp.linalg.cholesky(s_cc)
    mu_c, mu_w = model.means[:, :dc], model.means[:, dc:]
    maha = context_mahalanobis(mu_c, chol, contexts) ** 2  # (M, K)
    logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    log_r = jnp.where(model.active[None, :], -0.5 * (maha + logdet[None, :]), -jnp.inf)
    r = jnp.exp(log_r - logsumexp(log_r, axis=1, keepdims=True))  # (M, K)
    diff = contexts[None, :, :] - mu_c[:, None, :]  # (K, M, D_c)
    sol = jax.vmap(lambda ch, dk: cho_solve((ch, True), dk.T))(chol, diff)  # (K, D_c, M)
    means = mu_w[None] + jnp.einsum("kwc,kcm->mkw", s_wc, sol)  # (M, K, D_w)
    return jnp.einsum("mk,mkw->mw", r, means)


@dataclasses.dataclass(frozen=True)
class Conkey19(_ScoreArgmax):
    """The Conkey19 baseline (Conkey & Hermans, Humanoids 2019; docs/method.md, Sec. 9).

    A library of at most ``max_components`` = 22 joint Gaussians over ``[c, w]`` (enough for one
    component per demonstration of the paper's 2 + 20), grown incrementally (:func:`conkey_fit`)
    with covariance prior the BGMM's, thresholds from ``n_threshold_samples`` = 200 samples (as
    in Conkey & Hermans' public code) with outliers beyond ``beta`` = 3 standard deviations
    dropped, and uniform component weights. ``select`` picks the non-excluded candidate whose
    smallest context-space Mahalanobis distance to an active component is largest;
    ``select_in_box`` the same over ``n_box_samples`` = 2048 uniform contexts. ``predict`` is
    Gaussian-mixture conditioning on the context (:func:`conkey_predict`).
    """

    name: ClassVar[str] = "conkey19"
    n_context: int
    max_components: int = 22
    n_threshold_samples: int = 200
    beta: float = 3.0
    n_box_samples: int = 2048

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_count(
            max_components=self.max_components,
            n_threshold_samples=self.n_threshold_samples,
            n_box_samples=self.n_box_samples,
        )
        _check_positive(beta=self.beta)

    @_method_jit
    def _fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> Conkey19Model:
        """The library over the first ``n_demos`` rows of ``X`` (key: threshold samples)."""
        return conkey_fit(
            key,
            X,
            n_demos,
            covariance_prior,
            self.n_context,
            self.max_components,
            self.n_threshold_samples,
            self.beta,
        )

    def score(self, model: Conkey19Model, contexts: Array) -> Array:
        """Smallest Mahalanobis distance to an active component (M,) (the acquisition value)."""
        return conkey_distances(model, self.n_context, contexts)

    @_method_jit
    def _predict(self, model: Conkey19Model, contexts: Array) -> Array:
        """Gaussian-mixture regression E[w | c]; (M, D_w)."""
        return conkey_predict(model, self.n_context, contexts)


# ----------------------------------------------------------------------------------------------
# Registry and input validation
# ----------------------------------------------------------------------------------------------

#: The strategies by name.
STRATEGIES: dict[str, type] = {"ours": Ours, "random": Random, "gp": GP, "conkey19": Conkey19}


def make_strategy(name: str, n_context: int, **options) -> Strategy:
    """Build the strategy ``name`` (one of :data:`STRATEGIES`) for D_c = ``n_context``.

    ``options`` are the strategy's dataclass fields (e.g. ``noise`` for "gp", ``beta`` for
    "conkey19"); unknown names or options raise ValueError.
    """
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; choose one of {sorted(STRATEGIES)}")
    cls = STRATEGIES[name]
    allowed = {f.name for f in dataclasses.fields(cls)} - {"n_context"}
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(
            f"unknown option(s) {sorted(unknown)} for strategy {name!r}; allowed: {sorted(allowed)}"
        )
    return cls(n_context=n_context, **options)


def _as_float_array(name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be a real array, got dtype {a.dtype}")
    return a


def _check_context_array(name: str, a, n_context: int, letter: str) -> np.ndarray:
    """``a`` as a finite float array (..., n >= 1, D_c); ``letter`` names n in the message."""
    c = _as_float_array(name, a)
    if c.ndim < 2 or c.shape[-1] != n_context:
        raise ValueError(f"{name} must have shape ({letter}, {n_context}), got {c.shape}")
    if c.shape[-2] == 0:
        raise ValueError(f"{name} is empty")
    _check_finite(name, c)
    return c


def validate_data(X, n_demos, n_context: int, covariance_prior=None) -> None:
    """Check demonstrations ``X`` (..., N_max, D_c + D_w) and ``n_demos`` (...).

    Leading (repetition) axes are allowed. Requires 2 <= n_demos <= N_max (integers) and finite
    values in the valid rows (padding rows are not checked); ``covariance_prior`` (d, d), if
    given, must be finite, symmetric and positive definite.
    """
    X = _as_float_array("X", X)
    if X.ndim < 2 or X.shape[-1] <= n_context:
        raise ValueError(
            f"X must have shape (N_max, D_c + D_w) with D_c = {n_context} and D_w >= 1, "
            f"got {X.shape}"
        )
    n_max = X.shape[-2]
    n = np.asarray(n_demos)
    if not np.issubdtype(n.dtype, np.integer):
        raise ValueError(f"n_demos must be integer, got dtype {n.dtype}")
    if n.shape != X.shape[:-2]:
        raise ValueError(f"n_demos must have shape {X.shape[:-2]} to match X, got {n.shape}")
    if np.any(n < 2) or np.any(n > n_max):
        raise ValueError(f"n_demos must lie in [2, N_max = {n_max}], got {n.tolist()}")
    valid = np.arange(n_max) < n[..., None]  # (..., N_max)
    _check_finite("X (valid rows)", np.where(valid[..., None], X, 0.0))
    if covariance_prior is not None:
        p = _as_float_array("covariance_prior", covariance_prior)
        d = X.shape[-1]
        if p.shape != (d, d):
            raise ValueError(f"covariance_prior must have shape {(d, d)}, got {p.shape}")
        _check_finite("covariance_prior", p)
        if not np.allclose(p, p.T) or np.any(np.linalg.eigvalsh(p) <= 0):
            raise ValueError("covariance_prior must be symmetric positive definite")


def validate_candidates(candidates, n_context: int, exclude=None) -> None:
    """Check candidates (..., G, D_c) (G >= 1, finite) and ``exclude`` (..., G) bool.

    At least one candidate per set must be allowed.
    """
    c = _check_context_array("candidates", candidates, n_context, "G")
    if exclude is not None:
        e = np.asarray(exclude)
        if e.dtype != bool:
            raise ValueError(f"exclude must be a bool array, got dtype {e.dtype}")
        if e.shape != c.shape[:-1]:
            raise ValueError(f"exclude must have shape {c.shape[:-1]}, got {e.shape}")
        if np.any(np.all(e, axis=-1)):
            raise ValueError("every candidate is excluded: nothing to select")


def validate_contexts(contexts, n_context: int) -> None:
    """Check query contexts (..., M, D_c): M >= 1 and finite."""
    _check_context_array("contexts", contexts, n_context, "M")


def validate_bounds(bounds, n_context: int) -> None:
    """Check a context box (D_c, 2): finite, lower < upper."""
    b = _as_float_array("bounds", bounds)
    if b.shape != (n_context, 2):
        raise ValueError(f"bounds must have shape ({n_context}, 2), got {b.shape}")
    _check_finite("bounds", b)
    if np.any(b[:, 0] >= b[:, 1]):
        raise ValueError(f"bounds need lower < upper in every dimension, got {b.tolist()}")


def check_inputs(
    strategy: Strategy,
    *,
    X=None,
    n_demos=None,
    covariance_prior=None,
    candidates=None,
    exclude=None,
    contexts=None,
    bounds=None,
) -> None:
    """Validate concrete inputs of ``strategy``'s methods (not jitted); raise ValueError.

    Pass whichever arguments a call will use: ``X`` with ``n_demos`` (and optionally
    ``covariance_prior``) for ``fit``; ``contexts`` for ``predict``; ``candidates`` (and
    ``exclude``) for ``select``; ``bounds`` for ``select_in_box``.
    """
    dc = strategy.n_context
    if (X is None) != (n_demos is None):
        raise ValueError("X and n_demos go together")
    if X is not None:
        validate_data(X, n_demos, dc, covariance_prior)
    if candidates is not None:
        validate_candidates(candidates, dc, exclude)
    elif exclude is not None:
        raise ValueError("exclude needs candidates")
    if contexts is not None:
        validate_contexts(contexts, dc)
    if bounds is not None:
        validate_bounds(bounds, dc)
