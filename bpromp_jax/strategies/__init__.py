"""The paper's acquisition strategies (Sec. V) behind one interface.

Six ways of choosing the next demonstration's context, each a frozen, hashable dataclass of
static settings (usable as a ``jax.jit`` static argument) with the same four pure methods:

* :class:`Ours` -- the paper's method: a BGMM over ``[c, w]`` (K = min(5, N - 1)) and the argmax
  of the epistemic entropy H_lower(c) (Eqs. 14-16, Algorithm 1).
* :class:`Random` -- the same BGMM (it predicts exactly as :class:`Ours`), contexts drawn
  uniformly.
* :class:`GP` -- an adaptation of Maeda et al. (CoRL 2017): a Gaussian process from contexts to
  the whole weight vector (squared-exponential kernel, length scale 1, output variance 0.1^2),
  querying the context of largest predictive variance.
* :class:`OursDensity` -- beyond the paper: Ours' entropy plus lambda times the log density
  of the demonstrated contexts (information density; docs/method.md, Sec. 11).
* :class:`Lookahead` -- beyond the paper: the same BGMM; the candidate whose believed
  demonstration, after a refit, most lowers the integrated epistemic (trajectory) variance over
  the interior of the box or a density of interest (docs/method.md, Sec. 14).
* :class:`Conkey19` -- an adaptation of Conkey & Hermans (Humanoids 2019): an incrementally
  grown library of joint Gaussians over ``[c, w]``, querying the context farthest (in
  Mahalanobis distance on the context block) from every component.

Interface (:class:`Strategy`)::

    fit(key, X, n_demos, covariance_prior) -> model      X (N_max, D_c + D_w), rows [c, w]
    predict(model, contexts (M, D_c)) -> (M, D_w)        mean weights E[w | c]
    select(key, model, candidates (G, D_c), exclude (G,)) -> (index () int32, scores (G,))
    select_in_box(key, model, bounds (D_c, 2)) -> context (D_c,)
    select_batch(key, X, n_demos, covariance_prior, candidates, exclude, q) -> (q,) indices
    select_batch_in_box(key, X, n_demos, covariance_prior, bounds, q) -> (q, D_c) contexts
    with_prediction(rule) -> the strategy predicting by ``rule``   (predicts_by_rule: bool)
    acquisition_config, conditional_model(model)               (the BGMM a model holds)
    fits_conditional_model: bool                               (the model is that BGMM)

Only the first ``n_demos`` rows of ``X`` are demonstrations; the rest is padding and may hold
anything (NaN included): every strategy masks it, so one compiled function serves every
``n_demos`` of a run, and all four methods ``vmap`` over repetitions (key, X, n_demos). The
returned ``scores`` are the raw acquisition values (exclusion not applied; NaN scores never
win), except Lookahead's: -objective where it refitted, -inf elsewhere. ``select`` never
returns an excluded candidate provided at least one is allowed. The methods check shapes (at
trace time) but not values: call :func:`check_inputs` on concrete inputs first for clear errors
(empty candidate sets, wrong context dimension, NaN, n_demos out of range).

Build strategies with :func:`make_strategy` (names in :data:`STRATEGIES`; ``"entropy"`` names the
paper's ``"ours"``) or :func:`resolve_strategy` (a name, an import path
``package.module:Class``, a class or an object). Write one of your own by subclassing
:class:`StrategyBase` (docs/api.md, "A strategy of your own").

One module per family: ``_base`` (the interface), ``bayesian`` (Ours, OursDensity, Random),
``lookahead``, ``gp``, ``conkey19``, ``registry`` (names) and ``validation`` (checks of
concrete inputs).
"""

from bpromp_jax.strategies._base import Strategy, StrategyBase, argmax_allowed, uniform_in_box
from bpromp_jax.strategies.bayesian import Ours, OursDensity, Random, bgmm_fit, bgmm_predict
from bpromp_jax.strategies.conkey19 import (
    Conkey19,
    Conkey19Model,
    conkey_distances,
    conkey_fit,
    conkey_predict,
    context_mahalanobis,
    mahalanobis_threshold,
    threshold_from_distances,
)
from bpromp_jax.strategies.gp import GP, GPModel, gp_fit, gp_predict, se_kernel
from bpromp_jax.strategies.lookahead import Lookahead, LookaheadModel, epistemic_variance
from bpromp_jax.strategies.registry import (
    ALIASES,
    STRATEGIES,
    canonical_name,
    is_import_path,
    make_strategy,
    resolve_strategy,
    strategy_label,
    strategy_options,
)
from bpromp_jax.strategies.validation import (
    check_inputs,
    validate_bounds,
    validate_candidates,
    validate_contexts,
    validate_data,
)

__all__ = [
    "ALIASES",
    "GP",
    "STRATEGIES",
    "Conkey19",
    "Conkey19Model",
    "GPModel",
    "Lookahead",
    "LookaheadModel",
    "Ours",
    "OursDensity",
    "Random",
    "Strategy",
    "StrategyBase",
    "argmax_allowed",
    "bgmm_fit",
    "bgmm_predict",
    "canonical_name",
    "check_inputs",
    "conkey_distances",
    "conkey_fit",
    "conkey_predict",
    "context_mahalanobis",
    "epistemic_variance",
    "gp_fit",
    "gp_predict",
    "is_import_path",
    "mahalanobis_threshold",
    "make_strategy",
    "resolve_strategy",
    "se_kernel",
    "strategy_label",
    "strategy_options",
    "threshold_from_distances",
    "uniform_in_box",
    "validate_bounds",
    "validate_candidates",
    "validate_contexts",
    "validate_data",
]
