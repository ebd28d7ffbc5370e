"""Ours and Random: the paper's BGMM over [c, w] (Sec. V; docs/method.md Sec. 9)."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import ClassVar

import jax
import jax.numpy as jnp

from bpromp_jax import acquisition, bgmm, entropy, predictive
from bpromp_jax.bgmm import MEAN_PRECISION_GRID
from bpromp_jax.predictive import DOF_MARGIN, ConditionalModel
from bpromp_jax.strategies._base import (
    Array,
    _check_count,
    _check_n_context,
    _check_positive,
    _float,
    _Interface,
    _method_jit,
    _pick,
    uniform_in_box,
)
from bpromp_jax.validation import check_density_weight

# ----------------------------------------------------------------------------------------------
# Ours and Random: the paper's BGMM
# ----------------------------------------------------------------------------------------------


def bgmm_fit(
    key: Array,
    X: Array,
    n_demos: Array,
    covariance_prior: Array,
    config: acquisition.AcquisitionConfig,
) -> ConditionalModel:
    """:func:`bpromp_jax.acquisition.fit_model`'s p(w | c) (BGMM, K = min(K_max, N - 1))."""
    model, _ = acquisition.fit_model_compiled(key, X, n_demos, covariance_prior, config=config)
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
        mean_precision_prior: the BGMM's beta_0: a number > 0, None (scikit-learn's default,
            1) or ``"auto"`` (each fit chooses it from ``mean_precision_grid`` by the full
            lower bound; docs/method.md, Sec. 13).
        mean_precision_grid: the values ``"auto"`` chooses from.
    """

    n_context: int
    max_components: int = 5
    bgmm: bgmm.BGMMConfig = dataclasses.field(default_factory=bgmm.BGMMConfig)
    dof_margin: float = DOF_MARGIN
    prediction: str = "mixture_mean"
    mean_precision_prior: float | str | None = None
    mean_precision_grid: tuple[float, ...] = MEAN_PRECISION_GRID

    #: ``predict`` follows ``prediction``.
    predicts_by_rule: ClassVar[bool] = True
    #: ``fit`` is :func:`bpromp_jax.acquisition.fit_model`'s model with ``acquisition_config``.
    fits_conditional_model: ClassVar[bool] = True

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_count(max_components=self.max_components)
        predictive.check_prediction(self.prediction)
        # a tuple of floats, so that the strategy stays hashable (a static jit argument)
        grid = bgmm.check_mean_precision_grid(self.mean_precision_grid)
        object.__setattr__(self, "mean_precision_grid", grid)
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
            mean_precision_grid=self.mean_precision_grid,
        )

    def with_prediction(self, rule: str) -> _BGMMStrategy:
        """This strategy predicting by ``rule`` (its fit and selection unchanged)."""
        return dataclasses.replace(self, prediction=rule)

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

    def _density_weight(self) -> float:
        return 0.0

    def _log_density(self) -> Callable[[Array], Array] | None:
        return None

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
            density_weight=self._density_weight(),
            log_density=self._log_density(),
        )
        return jnp.clip(context, bounds[:, 0], bounds[:, 1])


@dataclasses.dataclass(frozen=True)
class OursDensity(Ours):
    """Beyond the paper: information density, argmax of H_lower(c) + lambda log p(c).

    p(c) is the BGMM's posterior predictive density of the demonstrated contexts
    (:func:`bpromp_jax.predictive.context_log_density`), so requests stay near the
    demonstrations instead of at the border of the box (the remedy the paper names in Sec. V-B;
    docs/method.md, Sec. 11). Grid and box search as :class:`Ours`, whose score it is at
    ``density_weight`` = 0.

    Attributes (besides :class:`Ours`'s):
        density_weight: lambda >= 0, in nats of entropy per nat of log density (default 1:
            equal weight, fixed before any experiment).
        log_density: None for the BGMM's density of the demonstrated contexts, or a density of
            the contexts of interest given by the user: a JAX function of one context (D_c,)
            -> () log rho(c), differentiable for the box search; it is part of the static
            configuration (compare and hash it by identity: define it once).
    """

    name: ClassVar[str] = "ours_density"
    density_weight: float = 1.0
    log_density: Callable[[Array], Array] | None = None

    def __post_init__(self):
        super().__post_init__()
        check_density_weight(self.density_weight)
        if self.log_density is not None and not callable(self.log_density):
            raise ValueError(f"log_density must be None or a function, got {self.log_density!r}")

    def score(self, model: ConditionalModel, contexts: Array) -> Array:
        """H_lower(c) + lambda log rho(c) at each context (M, D_c); (M,)."""
        return acquisition.information_density(
            model,
            contexts,
            float(self.density_weight),
            self.alpha,
            self.bound,
            self.dof_margin,
            self.log_density,
        )

    def _density_weight(self) -> float:
        return float(self.density_weight)

    def _log_density(self) -> Callable[[Array], Array] | None:
        return self.log_density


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
