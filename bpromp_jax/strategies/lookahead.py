"""Lookahead: the request that most lowers the epistemic variance after a refit (beyond the
paper; docs/method.md, Sec. 14).

For a candidate context c the strategy believes the current model's point prediction there,
appends the pseudo-demonstration ``[c, predict(c)]`` to the demonstrations, refits the BGMM
(same fit key, same settings) and measures over a target set of contexts {t_j} with weights
rho_j (sum 1) the integrated epistemic trajectory variance

    V = sum_j rho_j tr(Phi Sigma_epi(t_j) Phi^T) / T,
    Sigma_epi(t) = sum_k pi_k(t) dof'_k / (dof'_k - 2) * delta_k^2(t) / dof'_k * S_k   (Eq. 13)

(``basis=None``: tr(Sigma_epi(t)) in weight space) or, with ``objective="entropy"``, the mean
H_lower (Eq. 15). The request is the candidate of smallest objective; only a subset of the
candidates (the largest H_lower plus uniform draws) is refitted.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bpromp_jax import acquisition, entropy, predictive, promp
from bpromp_jax.predictive import ConditionalModel
from bpromp_jax.strategies._base import (
    Array,
    _check_count,
    _float,
    _method_jit,
    _pick,
    uniform_in_box,
)
from bpromp_jax.strategies.bayesian import _BGMMStrategy, bgmm_fit, bgmm_predict

#: The objectives a lookahead refit is scored by (docs/method.md, Sec. 14).
OBJECTIVES = ("variance", "entropy")

_N_CONDITIONAL = len(ConditionalModel._fields)


class LookaheadModel(NamedTuple):
    """The current fit's p(w | c) and the data a refit needs (leading axes when vmapped).

    The first fields are :class:`bpromp_jax.predictive.ConditionalModel`'s, in its order, so
    the model reads as one wherever a ConditionalModel is read by field (entropy, marginals);
    :attr:`conditional` gives the ConditionalModel itself.

    Attributes (besides ConditionalModel's):
        data: (N_max + 1, D_c + D_w) the demonstrations, padded by one more row (room for the
            believed one; padding may hold anything).
        n_demos: () int32, the rows in use.
        covariance_prior: (d, d) the BGMM's covariance prior of the fit.
        fit_key: the PRNG key of the fit (every refit reuses it).
    """

    log_weights: Array
    context_means: Array
    context_chol: Array
    context_logdet: Array
    weight_means: Array
    regression: Array
    schur: Array
    schur_chol: Array
    schur_logdet: Array
    dofs: Array
    data: Array
    n_demos: Array
    covariance_prior: Array
    fit_key: Array

    @property
    def conditional(self) -> ConditionalModel:
        """The current fit's :class:`ConditionalModel`."""
        return ConditionalModel(*self[:_N_CONDITIONAL])

    @property
    def n_context(self) -> int:
        """D_c (static)."""
        return self.context_means.shape[-1]

    @property
    def n_weights(self) -> int:
        """D_w (static)."""
        return self.weight_means.shape[-1]


def _as_conditional(model: ConditionalModel | LookaheadModel) -> ConditionalModel:
    return model.conditional if isinstance(model, LookaheadModel) else model


@functools.cache
def trajectory_gram(basis: tuple[int, int, int]) -> np.ndarray:
    """Phi^T Phi / T for ``rbf_basis(n_steps, n_basis, control_dim)`` (block basis, Eq. 1),
    so that tr(Phi Sigma Phi^T) / T = sum(G * Sigma); (M D, M D) float64 NumPy."""
    n_steps, n_basis, control_dim = basis
    with jax.ensure_compile_time_eval():  # a constant, also when first called under jit
        phi = np.asarray(promp.rbf_basis(n_steps, n_basis, control_dim).phi_1d, np.float64)
    return np.kron(phi.T @ phi, np.eye(control_dim)) / n_steps


@functools.partial(jax.jit, static_argnames=("basis", "dof_margin", "prediction"))
def epistemic_variance(
    model: ConditionalModel,
    contexts: Array,
    basis: tuple[int, int, int] | None = None,
    dof_margin: float = predictive.DOF_MARGIN,
    prediction: str = "mixture_mean",
) -> Array:
    """The epistemic variance at contexts (M, D_c); (M,).

    tr(Phi Sigma_epi(c) Phi^T) / T with ``basis`` = (n_steps, n_basis, control_dim) of
    :func:`bpromp_jax.promp.rbf_basis`, or tr(Sigma_epi(c)) for ``basis=None``; Sigma_epi is
    :func:`bpromp_jax.predictive.weight_moments`' ``epistemic`` under ``prediction``. As
    Sigma_epi(c) = sum_k a_k(c) S_k (Eq. 13), the trace is sum_k a_k(c) tr(G S_k): no
    D_w x D_w product per context.
    """
    model = _as_conditional(model)
    dtype = model.schur.dtype
    if basis is None:
        traces = jnp.trace(model.schur, axis1=-2, axis2=-1)  # (K,)
    else:
        gram = trajectory_gram(tuple(basis))
        if gram.shape[0] != model.n_weights:
            raise ValueError(
                f"basis {basis} has {gram.shape[0]} weights, the model {model.n_weights}"
            )
        traces = jnp.einsum("ij,kij->k", jnp.asarray(gram, dtype), model.schur)
    cond = predictive.conditional(model, contexts)
    w = jnp.exp(predictive.prediction_log_weights(cond, dof_margin, prediction))  # (M, K)
    safe = jnp.where(w > 0, cond.dofs, 3.0)
    var_factor = jnp.where(w > 0, safe / (safe - 2.0), 0.0)  # Student-t covariance factor
    return jnp.sum(w * var_factor * cond.epistemic_factor * traces, axis=-1)


def _radical_inverse(i: np.ndarray, base: int) -> np.ndarray:
    out, f = np.zeros(len(i)), 1.0 / base
    i = i.copy()
    while np.any(i > 0):
        out += f * (i % base)
        i //= base
        f /= base
    return out


@functools.cache
def halton(n: int, d: int) -> np.ndarray:
    """The first ``n`` points (from index 1) of the d-dimensional Halton sequence; (n, d)."""
    primes = [p for p in range(2, 200) if all(p % q for q in range(2, int(p**0.5) + 1))][:d]
    if len(primes) < d:
        raise ValueError(f"Halton points are built for up to {len(primes)} dimensions, got {d}")
    i = np.arange(1, n + 1)
    return np.stack([_radical_inverse(i, p) for p in primes], axis=-1)


def _top_k_indices(values: Array, k: int) -> tuple[Array, Array]:
    """Indices (k,) of the k largest values and whether each is > -inf (usable)."""
    if k == 0:
        return jnp.zeros(0, jnp.int32), jnp.zeros(0, bool)
    top, idx = jax.lax.top_k(values, k)
    return idx.astype(jnp.int32), top > -jnp.inf


@dataclasses.dataclass(frozen=True)
class Lookahead(_BGMMStrategy):
    """Beyond the paper: the candidate whose believed demonstration most lowers the
    integrated epistemic variance over the target contexts after a refit (Sec. 14).

    Fit and predictions are :class:`Ours`' (the same BGMM, ``self.acquisition_config``); the
    model also keeps the data, the prior and the fit key (:class:`LookaheadModel`) so that
    ``select`` can refit. ``select``'s scores are -objective for the refitted candidates and
    -inf for the others (every excluded one among them).

    Attributes (besides :class:`_BGMMStrategy`'s):
        objective: "variance" (default; the integrated epistemic trajectory variance) or
            "entropy" (the mean H_lower over the targets).
        basis: (n_steps, n_basis, control_dim) of :func:`bpromp_jax.promp.rbf_basis` for the
            trajectory-space variance, or None (default) for the weights' variance.
        log_density: None (uniform target weights) or a JAX function of one context (D_c,) ->
            () log rho(c): the targets are weighted by softmax(log rho) over the target points.
            Static; compared and hashed by identity (define it once).
        margin: 0.1; the targets lie in the box shrunk by ``margin`` of each axis' range on
            both sides (the complement of the border).
        n_target: 64 Halton points (a random shift drawn from the key) in the box.
        n_top: 16 candidates of largest H_lower refitted. n_uniform: 16 further uniform ones.
        n_box_samples: 512 uniform draws in the box, ranked by H_lower.
        chunk: 8 refits vmapped at a time (``jax.lax.map(..., batch_size=chunk)``).
        alpha, bound: of H_lower (:func:`bpromp_jax.entropy.epistemic_entropy`).
    """

    name: ClassVar[str] = "lookahead"
    #: its model adds the data and key the refits need (``conditional_model`` takes the BGMM)
    fits_conditional_model: ClassVar[bool] = False
    objective: str = "variance"
    basis: tuple[int, int, int] | None = None
    log_density: Callable[[Array], Array] | None = None
    margin: float = acquisition.BORDER_FRACTION
    n_target: int = 64
    n_top: int = 16
    n_uniform: int = 16
    n_box_samples: int = 512
    chunk: int = 8
    alpha: float = 0.5
    bound: str = "lower"

    def __post_init__(self):
        super().__post_init__()
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.basis is not None:
            if not (
                isinstance(self.basis, tuple)
                and len(self.basis) == 3
                and all(isinstance(b, int) and b >= 1 for b in self.basis)
            ):
                raise ValueError(
                    "basis must be None or a tuple (n_steps, n_basis, control_dim) of ints >= 1, "
                    f"got {self.basis!r}"
                )
            trajectory_gram(self.basis)  # validates it (n_steps >= 2) and caches the matrix
        if self.log_density is not None and not callable(self.log_density):
            raise ValueError(f"log_density must be None or a function, got {self.log_density!r}")
        if not (isinstance(self.margin, int | float) and 0.0 <= self.margin < 0.5):
            raise ValueError(f"margin must lie in [0, 0.5), got {self.margin!r}")
        for name in ("n_top", "n_uniform"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be an int >= 0, got {v!r}")
        if self.n_top + self.n_uniform < 1:
            raise ValueError("n_top + n_uniform must be >= 1")
        _check_count(n_target=self.n_target, n_box_samples=self.n_box_samples, chunk=self.chunk)
        if self.bound not in entropy.BOUNDS:
            raise ValueError(f"bound must be one of {entropy.BOUNDS}, got {self.bound!r}")
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {self.alpha}")
        halton(self.n_target, self.n_context)  # validates D_c for the box targets

    # -- fit and predict --------------------------------------------------------------------

    @_method_jit
    def _fit(self, key, X, n_demos, covariance_prior) -> LookaheadModel:
        model = bgmm_fit(key, X, n_demos, covariance_prior, config=self.acquisition_config)
        data = jnp.concatenate([X, jnp.full((1, X.shape[1]), jnp.nan, X.dtype)])
        return LookaheadModel(*model, data, n_demos, covariance_prior, key)

    def conditional_model(self, model: ConditionalModel | LookaheadModel) -> ConditionalModel:
        """The current fit's p(w | c)."""
        return _as_conditional(model)

    def _predict(self, model: ConditionalModel | LookaheadModel, contexts: Array) -> Array:
        return bgmm_predict(
            _as_conditional(model), contexts, dof_margin=self.dof_margin, prediction=self.prediction
        )

    # -- the objective ----------------------------------------------------------------------

    def score(self, model: ConditionalModel | LookaheadModel, contexts: Array) -> Array:
        """H_lower at contexts (M, D_c) under the current fit, which ranks the candidates for
        the refits; (M,)."""
        return entropy.epistemic_entropy(
            _as_conditional(model), contexts, self.alpha, self.bound, self.dof_margin
        )

    def objective_of(
        self, model: ConditionalModel | LookaheadModel, targets: Array, weights: Array
    ) -> Array:
        """The objective of one fitted model over targets (M, D_c) with weights (M,) (sum 1,
        zero for targets left out); ().

        "variance": sum_j rho_j tr(Phi Sigma_epi(t_j) Phi^T) / T (:func:`epistemic_variance`);
        "entropy": sum_j rho_j H_lower(t_j).
        """
        model = _as_conditional(model)
        if self.objective == "variance":
            values = epistemic_variance(
                model, targets, self.basis, self.dof_margin, self.prediction
            )
        else:
            values = entropy.epistemic_entropy(
                model, targets, self.alpha, self.bound, self.dof_margin
            )
        return jnp.sum(jnp.where(weights > 0, weights * values, 0.0))

    def target_weights(self, targets: Array, inside: Array) -> Array:
        """rho over targets (M, D_c): softmax of log rho over those ``inside`` (M,) bool
        (uniform without ``log_density``, or where every log rho is -inf / NaN), 0 elsewhere."""
        dtype = _float(targets).dtype
        if self.log_density is None:
            log_rho = jnp.zeros(targets.shape[:1], dtype)
        else:
            log_rho = jax.vmap(lambda c: jnp.asarray(self.log_density(c), dtype).reshape(()))(
                targets.astype(dtype)
            )
            log_rho = jnp.where(jnp.isnan(log_rho), -jnp.inf, log_rho)
        log_rho = jnp.where(inside, log_rho, -jnp.inf)
        usable = jnp.any(log_rho > -jnp.inf)
        log_rho = jnp.where(usable, log_rho, jnp.where(inside, 0.0, -jnp.inf))
        return jax.nn.softmax(log_rho)

    def grid_targets(self, candidates: Array) -> Array:
        """Target weights (G,) on a candidate set (G, D_c): the candidates inside the
        candidates' bounding box shrunk by ``margin`` of each axis' range (all of them when
        none is), weighted by :meth:`target_weights`."""
        lo, hi = jnp.min(candidates, axis=0), jnp.max(candidates, axis=0)
        pad = self.margin * (hi - lo)
        inside = jnp.all((candidates >= lo + pad) & (candidates <= hi - pad), axis=-1)
        inside = jnp.where(jnp.any(inside), inside, True)
        return self.target_weights(candidates, inside)

    def box_targets(self, key: Array, bounds: Array) -> tuple[Array, Array]:
        """``n_target`` Halton points shifted by a uniform draw from ``key`` (mod 1) in the box
        shrunk by ``margin``: targets (n_target, D_c) and their weights (n_target,)."""
        dtype = bounds.dtype
        shift = jax.random.uniform(key, (self.n_context,), dtype=dtype)
        u = jnp.mod(jnp.asarray(halton(self.n_target, self.n_context), dtype) + shift, 1.0)
        lo, hi = bounds[:, 0], bounds[:, 1]
        pad = self.margin * (hi - lo)
        targets = lo + pad + u * (hi - lo - 2.0 * pad)
        return targets, self.target_weights(targets, jnp.ones(self.n_target, bool))

    def lookahead_objectives(
        self, model: LookaheadModel, contexts: Array, targets: Array, weights: Array
    ) -> Array:
        """The objective after believing a demonstration at each context (S, D_c); (S,).

        Per context c: the row [c, predict(c)] goes to row ``n_demos`` of ``model.data``, the
        BGMM is refitted on the first ``n_demos + 1`` rows with ``model.fit_key`` and
        ``self.acquisition_config``, and :meth:`objective_of` is taken over the targets.
        ``chunk`` refits are vmapped at a time.
        """
        data, n = model.data, model.n_demos
        config = self.acquisition_config

        def one(c):
            row = jnp.concatenate([c, self._predict(model, c[None])[0]]).astype(data.dtype)
            X = jax.lax.dynamic_update_slice(data, row[None], (n, jnp.zeros((), n.dtype)))
            refit, _ = acquisition.fit_model(
                model.fit_key, X, n + 1, model.covariance_prior, config
            )
            return self.objective_of(refit, targets, weights)

        return jax.lax.map(one, contexts.astype(data.dtype), batch_size=self.chunk)

    def refit_subset(
        self,
        key: Array,
        model: ConditionalModel | LookaheadModel,
        candidates: Array,
        exclude: Array,
    ) -> tuple[Array, Array]:
        """The candidates to refit: indices (S,) into ``candidates`` and whether each is used
        (S,) bool, S = min(n_top, G) + min(n_uniform, G).

        The ``n_top`` allowed candidates of largest H_lower, then ``n_uniform`` uniform draws
        (random priorities from ``key``) among the other allowed ones; unused entries appear
        only where fewer candidates are allowed.
        """
        g = candidates.shape[0]
        h = self.score(model, candidates)
        low = -jnp.finfo(h.dtype).max  # NaN / -inf H: allowed, ranked last
        ranked = jnp.where(exclude, -jnp.inf, jnp.nan_to_num(h, nan=low, neginf=low))
        top, top_ok = _top_k_indices(ranked, min(self.n_top, g))
        in_top = jnp.zeros(g, bool).at[top].set(top_ok)
        u = jax.random.uniform(key, (g,), dtype=h.dtype)
        rest, rest_ok = _top_k_indices(
            jnp.where(exclude | in_top, -jnp.inf, u), min(self.n_uniform, g)
        )
        return jnp.concatenate([top, rest]), jnp.concatenate([top_ok, rest_ok])

    # -- selection --------------------------------------------------------------------------

    @_method_jit
    def _select(
        self, key: Array, model: LookaheadModel, candidates: Array, exclude: Array
    ) -> tuple[Array, Array]:
        """The refitted candidate of smallest objective over :meth:`grid_targets`."""
        index, used = self.refit_subset(key, model, candidates, exclude)
        weights = self.grid_targets(candidates)
        objectives = self.lookahead_objectives(model, candidates[index], candidates, weights)
        g = candidates.shape[0]
        scores = jnp.full(g, -jnp.inf, objectives.dtype)
        scores = scores.at[jnp.where(used, index, g)].set(-objectives, mode="drop")
        return _pick(scores, exclude), scores

    @_method_jit
    def _select_in_box(self, key: Array, model: LookaheadModel, bounds: Array) -> Array:
        """The context of smallest objective among the ``n_top`` of ``n_box_samples`` uniform
        draws of largest H_lower and ``n_uniform`` further uniform draws."""
        k_samples, k_uniform, k_target = jax.random.split(key, 3)
        samples = uniform_in_box(k_samples, bounds, self.n_box_samples)
        top, _ = _top_k_indices(
            jnp.nan_to_num(self.score(model, samples), nan=-jnp.inf),
            min(self.n_top, self.n_box_samples),
        )
        contexts = jnp.concatenate(
            [samples[top], uniform_in_box(k_uniform, bounds, self.n_uniform)]
        )
        targets, weights = self.box_targets(k_target, bounds)
        objectives = self.lookahead_objectives(model, contexts, targets, weights)
        best = _pick(-objectives, jnp.zeros(len(contexts), bool))
        return jnp.clip(contexts[best], bounds[:, 0], bounds[:, 1])
