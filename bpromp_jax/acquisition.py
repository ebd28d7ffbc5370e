"""Choosing the next demonstration's context (paper Algorithm 1), jitted and vmappable.

* :func:`box_grid` -- the tensor grid of candidate contexts over a box.
* :func:`grid_entropy` / :func:`select_from_grid` -- H_lower(c) over a whole grid of contexts in
  one vmapped call and its argmax, optionally excluding contexts already demonstrated (a
  database holds one demonstration per context).
* :func:`continuous_search` -- for higher-dimensional contexts, where the paper used a
  tree-structured Parzen estimator: multi-start projected gradient ascent on H_lower inside
  the context box with optax (Adam), vmapped over starts.
* :func:`acquisition_step` -- the whole step: fit the BGMM on the current demonstrations
  (padded rows, K = min(max_components, N - 1) by masks), build p(w | c), evaluate the grid and
  pick the next context. One compiled function serves every N of a run and vmaps over
  independent repetitions.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpy.typing import ArrayLike

from bpromp_jax import bgmm, entropy, predictive
from bpromp_jax.bgmm import MEAN_PRECISION_GRID
from bpromp_jax.predictive import DOF_MARGIN, ConditionalModel
from bpromp_jax.validation import check_mean_precision_prior

Array = jax.Array


def box_grid(bounds: ArrayLike, grid_size: int) -> np.ndarray:
    """A tensor grid of candidate contexts over the box ``bounds`` (D_c, 2), ``grid_size``
    evenly spaced values per axis, corners included; (grid_size ** D_c, D_c), last axis
    fastest (NumPy: grids are built once, on the host)."""
    axes = [np.linspace(lo, hi, grid_size) for lo, hi in np.asarray(bounds, dtype=float)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))


#: "at the border": a coordinate in the outer tenth of its axis (docs/method.md, Sec. 10); the
#: held-out test contexts and the lookahead's targets lie in the complement, the interior
BORDER_FRACTION = 0.1


def at_border(contexts: ArrayLike, bounds: ArrayLike, fraction: float = BORDER_FRACTION):
    """Whether each context (..., D_c) has a coordinate in the outer ``fraction`` of its axis
    of the box ``bounds`` (D_c, 2): the project's one definition of "at the border"; (...,)."""
    b = np.asarray(bounds, float)
    u = (np.asarray(contexts, float) - b[:, 0]) / (b[:, 1] - b[:, 0])
    return np.any((u < fraction) | (u > 1.0 - fraction), axis=-1)


@dataclasses.dataclass(frozen=True)
class AcquisitionConfig:
    """Static settings of :func:`acquisition_step` (hashable).

    Attributes:
        n_context: D_c, the number of leading context dimensions of the joint vectors.
        max_components: K_max; K = min(K_max, N - 1) (docs/method.md, Sec. 2).
        bgmm: the BGMM's static settings (full covariances are required for conditioning).
        alpha, bound, dof_margin: of the entropy (see :mod:`bpromp_jax.entropy`).
        mean_precision_prior: beta_0 of the BGMM: a number > 0, None (scikit-learn's
            default, 1), or ``"auto"``: each fit chooses it from ``mean_precision_grid`` by the
            full evidence lower bound (:func:`bpromp_jax.bgmm.fit_select_mean_precision`;
            docs/method.md, Sec. 13).
        mean_precision_grid: the beta_0 values ``"auto"`` chooses from (a tuple; default
            :data:`bpromp_jax.bgmm.MEAN_PRECISION_GRID`).
    """

    n_context: int
    max_components: int = 5
    bgmm: bgmm.BGMMConfig = dataclasses.field(default_factory=bgmm.BGMMConfig)
    alpha: float = 0.5
    bound: str = "lower"
    dof_margin: float = DOF_MARGIN
    mean_precision_prior: float | str | None = None
    mean_precision_grid: tuple[float, ...] = MEAN_PRECISION_GRID

    def __post_init__(self):
        if self.bgmm.covariance_type != "full":
            raise ValueError("conditioning on contexts needs covariance_type='full'")
        if self.n_context < 1 or self.max_components < 1:
            raise ValueError("n_context and max_components must be >= 1")
        check_mean_precision_prior(self.mean_precision_prior)
        # a tuple of floats, so that the configuration stays hashable
        object.__setattr__(
            self, "mean_precision_grid", bgmm.check_mean_precision_grid(self.mean_precision_grid)
        )

    @property
    def auto_mean_precision(self) -> bool:
        """Whether each fit chooses beta_0 (``mean_precision_prior="auto"``)."""
        return isinstance(self.mean_precision_prior, str)


class ModelFit(NamedTuple):
    """The BGMM fit of :func:`fit_model` (leading axes when vmapped).

    Attributes:
        state, lower_bound, n_iter, converged, lower_bounds: the (chosen) fit, as
            :class:`bpromp_jax.bgmm.FitResult`.
        mean_precision_prior: () the beta_0 it was fitted with (the chosen one under "auto").
        full_lower_bounds: (G,) under "auto", the full lower bound of each grid value's fit
            (:func:`bpromp_jax.bgmm.fit_full_lower_bound`); (1,) that of the one fit otherwise.
        priors: the fit's :class:`bpromp_jax.bgmm.BGMMPriors` (beta_0 the one fitted with).
    """

    state: bgmm.BGMMState
    lower_bound: Array
    n_iter: Array
    converged: Array
    lower_bounds: Array
    mean_precision_prior: Array
    full_lower_bounds: Array
    priors: bgmm.BGMMPriors


class AcquisitionResult(NamedTuple):
    """Outcome of :func:`acquisition_step` (leading axes when vmapped).

    Attributes:
        index: () int, the chosen grid index.
        context: (D_c,) the chosen context.
        entropies: (G,) H over the grid (raw values: the exclusion is not applied).
        mean_entropy: () mean of H over the grid (the paper's Fig. 4a/5a/6a curve).
        lower_bound: () the BGMM fit's evidence lower bound.
        n_iter: () its VB iterations.
        mean_precision_prior: () the fit's beta_0 (the chosen one under "auto").
    """

    index: Array
    context: Array
    entropies: Array
    mean_entropy: Array
    lower_bound: Array
    n_iter: Array
    mean_precision_prior: Array


#: H over a grid of contexts (G, D_c) -> (G,) in one jitted, vmapped call.
grid_entropy = entropy.epistemic_entropy


def argmax_grid(values: Array, exclude: Array | None = None) -> Array:
    """Index of the largest value (G,), skipping ``exclude`` (G,) bool; first on ties. When
    every allowed value is -inf, the first allowed index (never an excluded one while any
    candidate is allowed)."""
    if exclude is None:
        return jnp.argmax(values)
    masked = jnp.where(exclude, -jnp.inf, values)
    best = jnp.argmax(masked)
    return jnp.where(masked[best] == -jnp.inf, jnp.argmax(~exclude), best)


@functools.partial(jax.jit, static_argnames=("alpha", "bound", "dof_margin"))
def select_from_grid(
    model: ConditionalModel,
    grid: Array,
    exclude: Array | None = None,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = DOF_MARGIN,
) -> tuple[Array, Array, Array]:
    """Argmax of H over a grid: (index, context (D_c,), values (G,))."""
    values = entropy.epistemic_entropy(model, grid, alpha, bound, dof_margin)
    index = argmax_grid(values, exclude)
    return index, grid[index], values


def _log_density_at(
    model: ConditionalModel, c: Array, log_density: Callable[[Array], Array] | None
) -> Array:
    """log rho(c) at one context (D_c,): the user's ``log_density`` or, for None, the BGMM's
    context marginal (Eq. 6); ()."""
    if log_density is None:
        return predictive.context_log_density(model, c)
    c = c.astype(jnp.result_type(c, model.context_means))  # in the model's precision
    return jnp.asarray(log_density(c), c.dtype).reshape(())


@functools.partial(
    jax.jit, static_argnames=("density_weight", "alpha", "bound", "dof_margin", "log_density")
)
def information_density(
    model: ConditionalModel,
    contexts: Array,
    density_weight: float = 1.0,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = DOF_MARGIN,
    log_density: Callable[[Array], Array] | None = None,
) -> Array:
    """H(c) + lambda log rho(c) at contexts (M, D_c); (M,) (docs/method.md, Sec. 11).

    The paper's remedy for requests at the border (Sec. V-B), after Settles & Craven's
    information density: the epistemic entropy bound weighted by a density rho of the contexts
    of interest, in nats both. rho is the density of the demonstrated contexts
    (:func:`bpromp_jax.predictive.context_log_density`, Eq. 6) unless ``log_density``, a JAX
    function of one context (D_c,) -> () (e.g. where the robot will be asked to act), is given;
    lambda = ``density_weight`` = 0 is the paper's acquisition.
    """
    h = entropy.epistemic_entropy(model, contexts, alpha, bound, dof_margin)
    if density_weight:
        log_p = jax.vmap(_log_density_at, in_axes=(None, 0, None))(model, contexts, log_density)
        h = h + density_weight * log_p
    return h


@functools.partial(
    jax.jit,
    static_argnames=(
        "n_starts",
        "n_steps",
        "learning_rate",
        "alpha",
        "bound",
        "dof_margin",
        "density_weight",
        "log_density",
    ),
)
def continuous_search(
    key: Array,
    model: ConditionalModel,
    bounds: Array,
    n_starts: int = 32,
    n_steps: int = 100,
    learning_rate: float = 0.02,
    alpha: float = 0.5,
    bound: str = "lower",
    dof_margin: float = DOF_MARGIN,
    initial: Array | None = None,
    density_weight: float = 0.0,
    log_density: Callable[[Array], Array] | None = None,
) -> tuple[Array, Array]:
    """Maximise H(c) in the box ``bounds`` (D_c, 2) by projected gradient ascent; with
    ``density_weight`` lambda > 0, the information-density score H(c) + lambda log rho(c)
    (:func:`information_density`; ``log_density`` as there).

    ``n_starts`` uniform random starts (plus optional ``initial`` (S, D_c) starts, e.g. the best
    grid point) run Adam on -H in a box-normalised coordinate, each step followed by a
    projection (clip) onto the box; the best point over starts and steps is returned.

    Returns:
        context (D_c,) and its value H ().
    """
    geom = entropy.pair_geometry(model)
    lo, hi = bounds[:, 0], bounds[:, 1]
    width = hi - lo

    def value(u):  # u in [0, 1]^D_c
        c = lo + u * width
        h = entropy.entropy_at(model, geom, c, alpha, bound, dof_margin)
        if density_weight:  # static: lambda = 0 is the paper's objective, term and all
            h = h + density_weight * _log_density_at(model, c, log_density)
        return h

    starts = jax.random.uniform(key, (n_starts, bounds.shape[0]), dtype=bounds.dtype)
    if initial is not None:
        starts = jnp.concatenate([starts, (initial - lo) / width], axis=0)
    opt = optax.adam(learning_rate)
    grad = jax.grad(lambda u: -value(u))

    def run(u0):
        def step(carry, _):
            u, state, best_u, best_v = carry
            g = grad(u)
            g = jnp.where(jnp.isfinite(g), g, 0.0)
            updates, state = opt.update(g, state, u)
            u = jnp.clip(optax.apply_updates(u, updates), 0.0, 1.0)  # projection onto the box
            v = value(u)
            better = v > best_v
            return (u, state, jnp.where(better, u, best_u), jnp.where(better, v, best_v)), None

        v0 = value(u0)
        (_, _, best_u, best_v), _ = jax.lax.scan(
            step, (u0, opt.init(u0), u0, v0), None, length=n_steps
        )
        return best_u, best_v

    us, vs = jax.vmap(run)(starts)
    vs = jnp.where(jnp.isnan(vs), -jnp.inf, vs)
    best = jnp.argmax(vs)
    return lo + us[best] * width, vs[best]


def fit_model(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    config: AcquisitionConfig,
) -> tuple[ConditionalModel, ModelFit]:
    """BGMM on the first ``n_demos`` rows of ``X`` (N_max, d) and its conditional p(w | c).

    K = min(max_components, n_demos - 1) through the component mask; rows past ``n_demos`` are
    padding (may hold anything). Under ``mean_precision_prior="auto"`` one fit per value of
    ``config.mean_precision_grid`` runs (vmapped) and the fit of the largest full lower bound
    is kept (:func:`bpromp_jax.bgmm.fit_select_mean_precision`).
    """
    numeric = None if config.auto_mean_precision else config.mean_precision_prior
    return _fit_model(key, X, n_demos, covariance_prior, numeric, config)


def _fit_model(key, X, n_demos, covariance_prior, mean_precision_prior, config):
    """:func:`fit_model` with a numeric beta_0 (a float, a traced () array or None for 1)
    passed apart from ``config`` (its own beta_0 is read only for ``"auto"``)."""
    n_max = X.shape[0]
    sample_mask = jnp.arange(n_max) < n_demos
    n_comp = jnp.clip(n_demos - 1, 1, config.max_components)
    component_mask = jnp.arange(config.max_components) < n_comp
    priors = bgmm.default_priors(
        X,
        sample_mask,
        component_mask,
        "full",
        covariance_prior=covariance_prior,
        mean_precision_prior=mean_precision_prior,
    )
    if config.auto_mean_precision:
        chosen = bgmm.fit_select_mean_precision(
            key, X, priors, sample_mask, component_mask, config.bgmm, config.mean_precision_grid
        )
        result, beta0, bounds = chosen.fit, chosen.mean_precision_prior, chosen.full_lower_bounds
    else:
        result = bgmm.fit(key, X, priors, sample_mask, component_mask, config.bgmm)
        beta0 = priors.mean_precision
        bounds = bgmm.fit_full_lower_bound(X, result.state, priors, sample_mask, config.bgmm)[None]
    model = predictive.conditional_model(result.state, config.bgmm, config.n_context)
    fitted = ModelFit(
        *result,
        mean_precision_prior=beta0,
        full_lower_bounds=bounds,
        priors=priors._replace(mean_precision=jnp.asarray(beta0, priors.mean_precision.dtype)),
    )
    return model, fitted


_fit_model_traced_prior = jax.jit(_fit_model, static_argnames=("config",))


def fit_model_compiled(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    config: AcquisitionConfig,
) -> tuple[ConditionalModel, ModelFit]:
    """:func:`fit_model`, compiled: the one compiled fit the BGMM strategies and
    :class:`bpromp_jax.BayesianProMP` call. A numeric beta_0 enters the program as data, so
    fits that differ only in it (a sweep over priors) share one compiled program; under
    ``"auto"`` the grid is part of the program."""
    if config.auto_mean_precision:
        return _fit_model_traced_prior(key, X, n_demos, covariance_prior, None, config=config)
    beta0 = 1.0 if config.mean_precision_prior is None else config.mean_precision_prior
    dtype = jnp.result_type(X)
    shared = dataclasses.replace(config, mean_precision_prior=None)  # one cache entry
    return _fit_model_traced_prior(
        key, X, n_demos, covariance_prior, jnp.asarray(beta0, dtype), config=shared
    )


@functools.partial(jax.jit, static_argnames=("config",))
def acquisition_step(
    key: Array,
    X: Array,
    n_demos: Array,
    grid: Array,
    exclude: Array,
    covariance_prior: Array,
    config: AcquisitionConfig,
) -> AcquisitionResult:
    """Algorithm 1 in one compiled call: fit, condition, evaluate the grid, pick.

    Args:
        key: PRNG key for the BGMM initialisation.
        X: (N_max, D_c + D_w) joint vectors [c, w]; the first ``n_demos`` rows are used.
        n_demos: () int, the number of demonstrations so far (>= 2).
        grid: (G, D_c) candidate contexts. exclude: (G,) bool, candidates not to pick.
        covariance_prior: (d, d) the BGMM's covariance prior.
    vmap over (key, X, n_demos, exclude) to run independent repetitions at once.
    """
    model, result = fit_model(key, X, n_demos, covariance_prior, config)
    values = entropy.epistemic_entropy(model, grid, config.alpha, config.bound, config.dof_margin)
    index = argmax_grid(values, exclude)
    return AcquisitionResult(
        index=index,
        context=grid[index],
        entropies=values,
        mean_entropy=jnp.mean(values),
        lower_bound=result.lower_bound,
        n_iter=result.n_iter,
        mean_precision_prior=result.mean_precision_prior,
    )
