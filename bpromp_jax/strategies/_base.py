"""The strategy interface: shape checks, exclusion-aware argmax, uniform box sampling."""

from __future__ import annotations

import functools
from typing import Any, ClassVar, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from bpromp_jax import acquisition
from bpromp_jax.predictive import ConditionalModel
from bpromp_jax.strategies.validation import (
    validate_bounds,
    validate_candidates,
    validate_contexts,
    validate_data,
)
from bpromp_jax.validation import check_int, check_positive

Array = jax.Array

_method_jit = functools.partial(jax.jit, static_argnums=0)  # ``self`` (static config) is static


@runtime_checkable
class Strategy(Protocol):
    """Everything the experiment runner, :class:`bpromp_jax.BayesianProMP` and a teaching
    session call on a strategy (shapes in the package docstring).

    Write one by subclassing :class:`StrategyBase` (it supplies the box search, the batch
    requests and the defaults of the attributes below) and implementing ``fit``, ``predict``
    and ``select``; docs/api.md shows one. A strategy must be hashable (a frozen dataclass): it
    is a static argument of the runner's compiled step.

    Attributes:
        name: the strategy's name in results and figures.
        n_context: D_c.
        acquisition_config: None, or the settings of :func:`bpromp_jax.acquisition.fit_model`
            when ``fit``'s model holds that function's model (the BGMM's p(w | c), returned by
            ``conditional_model``): the runner and the estimator then reuse it instead of
            fitting the BGMM a second time.
        fits_conditional_model: whether ``fit``'s model *is* that function's model (with
            ``acquisition_config`` and the same key), so that a caller holding it (the
            estimator) uses it as the strategy's model instead of calling ``fit``.
        predicts_by_rule: whether ``with_prediction(rule).predict`` depends on ``rule`` (one of
            :data:`bpromp_jax.predictive.PREDICTIONS`); False: one prediction.
    """

    name: str
    n_context: int
    acquisition_config: acquisition.AcquisitionConfig | None
    fits_conditional_model: bool
    predicts_by_rule: bool

    def conditional_model(self, model: Any) -> ConditionalModel:
        """The BGMM's p(w | c) that ``model`` holds (called when ``acquisition_config`` is
        set)."""
        ...

    def fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> Any:
        """The strategy's model (a pytree) fitted to the first ``n_demos`` rows of the padded
        data ``X`` (N_max, D_c + D_w) under the prior (D_c + D_w, D_c + D_w)."""
        ...

    def predict(self, model: Any, contexts: Array) -> Array:
        """Predicted weights (B, D_w) at contexts (B, D_c)."""
        ...

    def with_prediction(self, rule: str) -> Strategy:
        """This strategy predicting by ``rule`` (itself when ``predicts_by_rule`` is False)."""
        ...

    def select(
        self, key: Array, model: Any, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]:
        """The next context among candidates (G, D_c) not excluded (G,) bool: its index ()
        and the candidates' scores (G,)."""
        ...

    def select_in_box(self, key: Array, model: Any, bounds: Array) -> Array:
        """The next context (D_c,) inside the box ``bounds`` (D_c, 2)."""
        ...

    def select_batch(
        self,
        key: Array,
        X: Array,
        n_demos: Array,
        covariance_prior: Array,
        candidates: Array,
        exclude: Array,
        q: int,
    ) -> Array:
        """``q`` distinct candidate indices (q,) for one round of demonstrations."""
        ...

    def select_batch_in_box(
        self, key: Array, X: Array, n_demos: Array, covariance_prior: Array, bounds: Array, q: int
    ) -> Array:
        """``q`` contexts (q, D_c) in the box for one round of demonstrations."""
        ...


# ----------------------------------------------------------------------------------------------
# Shared helpers
# ----------------------------------------------------------------------------------------------


def argmax_allowed(scores: Array, exclude: Array) -> Array:
    """Argmax of ``scores`` (G,) over the candidates not in ``exclude`` (G,) bool (NaN never
    wins); () int32."""
    return acquisition.argmax_grid(jnp.where(jnp.isnan(scores), -jnp.inf, scores), exclude).astype(
        jnp.int32
    )


_pick = argmax_allowed


def _all_concrete(*arrays) -> bool:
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
        check_positive(name, v)


def _check_count(**values) -> None:
    for name, v in values.items():
        check_int(name, v, 1)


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


class StrategyBase:
    """The base of every strategy: defaults, the box search and the batch requests.

    A subclass implements ``fit``, ``predict`` and ``select`` (:class:`Strategy`); it gets
    ``select_in_box`` (the best of ``n_box_samples`` uniform contexts by ``select``),
    ``select_batch`` and ``select_batch_in_box`` (the kriging believer, docs/method.md Sec. 12)
    and the attributes ``acquisition_config = None``, ``fits_conditional_model = False`` and
    ``predicts_by_rule = False``. Make it
    a frozen dataclass with a ``name`` (ClassVar) and an ``n_context`` field.
    """

    n_context: int
    #: No BGMM model to share (see :class:`Strategy`).
    acquisition_config: ClassVar[acquisition.AcquisitionConfig | None] = None
    #: ``fit`` returns a model of its own (see :class:`Strategy`).
    fits_conditional_model: ClassVar[bool] = False
    #: One prediction, whatever the rule.
    predicts_by_rule: ClassVar[bool] = False
    #: Uniform contexts the default ``select_in_box`` scores with ``select``.
    n_box_samples: int = 512

    def with_prediction(self, rule: str) -> StrategyBase:
        """Itself: the prediction does not depend on a rule."""
        return self

    def conditional_model(self, model: Any) -> ConditionalModel:
        """``model`` itself (a strategy with an ``acquisition_config`` fits the BGMM's
        :class:`~bpromp_jax.predictive.ConditionalModel`)."""
        return model

    def select_in_box(self, key: Array, model: Any, bounds: Array) -> Array:
        """The best of ``n_box_samples`` uniform contexts in ``bounds`` (D_c, 2) by ``select``;
        (D_c,)."""
        k_samples, k_select = jax.random.split(key)
        samples = uniform_in_box(k_samples, bounds, self.n_box_samples)
        index, _ = self.select(k_select, model, samples, jnp.zeros(len(samples), bool))
        return samples[index]

    def select_batch(
        self,
        key: Array,
        X: Array,
        n_demos: Array,
        covariance_prior: Array,
        candidates: Array,
        exclude: Array,
        q: int,
    ) -> Array:
        """``q`` distinct candidates for one round of demonstrations (beyond the paper).

        The greedy "kriging believer" rule (docs/method.md, Sec. 12): fit the model, pick the
        next candidate as :meth:`select` does, believe its prediction -- add the row
        ``[c, predict(c)]`` as a pseudo-demonstration -- and repeat ``q`` times, never picking a
        candidate twice or an excluded one. Round j uses ``jax.random.split(key, q)[j]``, split
        again into the fit's and the selection's key, so ``q = 1`` is ``select`` on ``fit``
        with those keys. One jitted call; vmaps over repetitions like the other methods.

        Args:
            X, n_demos, covariance_prior: as for :meth:`fit`.
            candidates, exclude: (G, D_c), (G,) bool, as for :meth:`select`.
            q: static int >= 1, at most the number of allowed candidates.
        Returns:
            (q,) int32 indices into ``candidates``, in the order they were picked.
        """
        check_int("q", q, 1)
        if _all_concrete(X, n_demos, covariance_prior):
            validate_data(X, n_demos, self.n_context, covariance_prior)
        if _all_concrete(candidates, exclude):
            validate_candidates(candidates, self.n_context, exclude)
            allowed = int(np.sum(~np.asarray(exclude, bool)))
            if q > allowed:
                raise ValueError(f"q = {q} exceeds the {allowed} candidates not excluded")
        X = _float(X)
        prior = jnp.asarray(covariance_prior, X.dtype)
        candidates = _float(candidates)
        exclude = jnp.asarray(exclude, bool)
        _check_shapes(
            self.n_context, X=X, covariance_prior=prior, candidates=candidates, exclude=exclude
        )
        return _believer(
            self, key, X, jnp.asarray(n_demos, jnp.int32), prior, candidates, exclude, int(q)
        )

    def select_batch_in_box(
        self,
        key: Array,
        X: Array,
        n_demos: Array,
        covariance_prior: Array,
        bounds: Array,
        q: int,
    ) -> Array:
        """``q`` contexts in the box ``bounds`` (D_c, 2) for one round of demonstrations
        (beyond the paper): :meth:`select_batch`'s kriging-believer rounds with
        :meth:`select_in_box` as the pick, the same keys per round (``q = 1`` is
        ``select_in_box`` on ``fit``). A believed pick lowers the epistemic entropy around
        itself, which moves the next one away; the rule does not force distinct contexts.

        Returns:
            (q, D_c) contexts, in the order they were picked.
        """
        check_int("q", q, 1)
        if _all_concrete(X, n_demos, covariance_prior):
            validate_data(X, n_demos, self.n_context, covariance_prior)
        if _all_concrete(bounds):
            validate_bounds(bounds, self.n_context)
        X = _float(X)
        prior = jnp.asarray(covariance_prior, X.dtype)
        bounds = _float(bounds)  # as select_in_box takes them (its draws follow their dtype)
        _check_shapes(self.n_context, X=X, covariance_prior=prior, bounds=bounds)
        return _believer_in_box(
            self, key, X, jnp.asarray(n_demos, jnp.int32), prior, bounds, int(q)
        )


class _Interface(StrategyBase):
    """The public methods: validate, coerce, call the jitted ``_fit`` ... methods.

    Concrete (non-traced) inputs are validated with :func:`check_inputs`'s checks first, so
    eager calls fail early with a clear ValueError; traced inputs get the static shape checks
    only. Coercion (``n_demos`` to an int32 array, ``exclude`` to bool, floats elsewhere) keeps one
    compiled function per shape whatever Python or NumPy types the caller passes.
    """

    n_context: int

    def fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> Any:
        """The model of the first ``n_demos`` rows of ``X`` (N_max, D_c + D_w); a pytree.

        Args:
            key: PRNG key (used by Ours/Random's k-means and Conkey19's threshold samples).
            X: (N_max, D_c + D_w) joint rows [c, w]; rows past ``n_demos`` are padding.
            n_demos: () int in [2, N_max].
            covariance_prior: (d, d) the BGMM's covariance prior (docs/method.md, Sec. 2; also
                Conkey19's prior covariance; unused by GP).
        """
        if _all_concrete(X, n_demos, covariance_prior):
            validate_data(X, n_demos, self.n_context, covariance_prior)
        X = _float(X)
        prior = jnp.asarray(covariance_prior, X.dtype)
        _check_shapes(self.n_context, X=X, covariance_prior=prior)
        return self._fit(key, X, jnp.asarray(n_demos, jnp.int32), prior)

    def predict(self, model: Any, contexts: Array) -> Array:
        """Mean weights E[w | c] at contexts (M, D_c); (M, D_w)."""
        if _all_concrete(contexts):
            validate_contexts(contexts, self.n_context)
        contexts = _float(contexts)
        _check_shapes(self.n_context, contexts=contexts)
        return self._predict(model, contexts)

    def select(
        self, key: Array, model: Any, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]:
        """The next context among candidates (G, D_c), never an ``exclude``d (G,) one.

        Returns:
            index () int32 and the raw acquisition scores (G,).
        """
        if _all_concrete(candidates, exclude):
            validate_candidates(candidates, self.n_context, exclude)
        candidates = _float(candidates)
        exclude = jnp.asarray(exclude, bool)
        _check_shapes(self.n_context, candidates=candidates, exclude=exclude)
        return self._select(key, model, candidates, exclude)

    def select_in_box(self, key: Array, model: Any, bounds: Array) -> Array:
        """The next context inside the box ``bounds`` (D_c, 2) [lower, upper]; (D_c,)."""
        if _all_concrete(bounds):
            validate_bounds(bounds, self.n_context)
        bounds = _float(bounds)
        _check_shapes(self.n_context, bounds=bounds)
        return self._select_in_box(key, model, bounds)


def _believe(strategy, key, X, n_demos, prior, q, pick, picked0):
    """``q`` kriging-believer rounds: fit, ``pick(k_select, model, picked) -> (context (D_c,),
    output, picked)``, add ``[context, predict(context)]`` as a pseudo-demonstration; returns
    the stacked outputs (q, ...)."""
    if q > 1:  # room for the q - 1 pseudo-demonstrations (padding rows are masked)
        X = jnp.concatenate([X, jnp.full((q - 1, X.shape[1]), jnp.nan, X.dtype)])

    def round_(carry, k):
        X, n, picked = carry
        k_fit, k_select = jax.random.split(k)
        model = strategy.fit(k_fit, X, n, prior)
        c, out, picked = pick(k_select, model, picked)
        row = jnp.concatenate([c, strategy.predict(model, c[None])[0]]).astype(X.dtype)
        X = jax.lax.dynamic_update_slice(X, row[None], (n, jnp.zeros((), n.dtype)))
        return (X, n + 1, picked), out

    _, outs = jax.lax.scan(round_, (X, n_demos, picked0), jax.random.split(key, q))
    return outs


@functools.partial(jax.jit, static_argnums=(0, 7))
def _believer(strategy, key, X, n_demos, prior, candidates, exclude, q):
    """The kriging-believer rounds of :meth:`StrategyBase.select_batch`; (q,) int32."""

    def pick(k, model, excluded):
        index, _ = strategy.select(k, model, candidates, excluded)
        return candidates[index], index, excluded.at[index].set(True)

    return _believe(strategy, key, X, n_demos, prior, q, pick, exclude).astype(jnp.int32)


@functools.partial(jax.jit, static_argnums=(0, 6))
def _believer_in_box(strategy, key, X, n_demos, prior, bounds, q):
    """The kriging-believer rounds of :meth:`StrategyBase.select_batch_in_box`; (q, D_c)."""

    def pick(k, model, picked):
        c = strategy.select_in_box(k, model, bounds).astype(X.dtype)
        return c, c, picked

    return _believe(strategy, key, X, n_demos, prior, q, pick, jnp.zeros(()))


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
