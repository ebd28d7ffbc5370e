"""One method from the user's call to the benchmark.

* ``BayesianProMP``'s requests are the runner's: for the same demonstrations and key, the
  estimator's ``next_context`` / ``next_contexts`` equal :func:`bpromp_jax.experiment.model_step`'s
  request, on a grid and in the 3-D box, for every registered strategy.
* A strategy of a user's own (``tests/user_strategy.py``, the code docs/api.md shows) runs in
  ``experiment.run``, in the estimator and in a teaching session (by import path), and requests
  what an independent NumPy computation of its rule requests.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bpromp_jax import BayesianProMP, acquisition, experiment, promp, strategies
from bpromp_jax import results as run_results
from bpromp_jax.bayesian_promp import paper_covariance_prior
from bpromp_jax.session import TeachingSession
from tests.test_experiment import synthetic_task
from tests.user_strategy import FarthestContext

ROOT = Path(__file__).resolve().parents[1]
N_BASIS, T = 4, 30
# small searches keep the compiled programs small; they change nothing of the comparison
SMALL = {
    "ours": {"n_box_samples": 64, "n_starts": 2, "n_steps": 5},
    "ours_density": {"n_box_samples": 64, "n_starts": 2, "n_steps": 5},
    "lookahead": {"n_top": 2, "n_uniform": 2, "n_target": 16, "n_box_samples": 32},
    "gp": {"n_box_samples": 64},
    "conkey19": {"n_box_samples": 64},
}


def _demonstrations(n: int, dc: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.0, 1.0, (n, dc))
    t = np.linspace(0.0, 1.0, T)
    tr = np.sin(2 * np.pi * t[None, :] * (1.0 + c.sum(axis=1, keepdims=True)))[..., None]
    return c, tr + 0.01 * rng.standard_normal(tr.shape)


def _runner(strategy, root, c, w, n_max, candidates, bounds, q=1):
    """(the estimator's round key, model_step's request) for one repetition."""
    n, dc = c.shape
    X = np.full((1, 1, n_max, dc + w.shape[1]), np.nan)
    X[0, 0, :n] = np.concatenate([c, w], axis=1)
    box = candidates is None
    grid = np.zeros((1, dc)) if box else candidates
    exclude = np.zeros((1, 1, 0 if box else len(grid)), bool)
    prior = paper_covariance_prior(dc, w.shape[1])
    out = experiment.model_step(
        root,
        jnp.asarray(0),
        jnp.arange(1),
        jnp.asarray(X),
        jnp.asarray(n),
        jnp.asarray(exclude),
        jnp.asarray(grid),
        jnp.asarray(bounds),
        jnp.asarray(grid[None, :1]),
        jnp.asarray(grid[:2]),
        jnp.asarray(prior),
        strategies=(strategy,),
        acq=acquisition.AcquisitionConfig(n_context=dc),
        batch=q,
    )
    # the runner's per-repetition key: fold in evaluation 0, strategy 0, repetition 0
    key_round = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(root, 0), 0), 0)
    return key_round, out


def _strategy(name, dc):
    return strategies.make_strategy(name, dc, **SMALL.get(name, {}))


def _weights(tr):
    basis = promp.rbf_basis(T, N_BASIS, 1, dtype=np.float64)
    return np.asarray(promp.fit_weights(basis, jnp.asarray(tr), 0.0))


@pytest.mark.parametrize("name", sorted(strategies.STRATEGIES))
def test_the_estimator_requests_what_the_runner_requests_on_a_grid(x64, name):
    c, tr = _demonstrations(6, 1)
    w = _weights(tr)
    grid = np.linspace(0.0, 1.0, 41)[:, None]
    strategy = _strategy(name, 1)
    key, out = _runner(strategy, jax.random.key(7), c, w, 8, grid, np.array([[0.0, 1.0]]))
    est = BayesianProMP(n_basis=N_BASIS, random_state=key, strategy=strategy).fit(c, tr)
    np.testing.assert_array_equal(est.next_context(grid=grid), np.asarray(out.next_context[0, 0]))
    if name not in ("ours", "gp"):  # the believer is StrategyBase's for every strategy
        return
    # and its two-request round (kriging believer), from the same key: a BGMM strategy's and
    # one with a model of its own
    _, out2 = _runner(strategy, jax.random.key(7), c, w, 8, grid, np.array([[0.0, 1.0]]), q=2)
    np.testing.assert_array_equal(
        est.next_contexts(2, grid=grid), np.asarray(out2.batch_contexts[0, 0])
    )


@pytest.mark.parametrize("name", sorted(strategies.STRATEGIES))
def test_the_estimator_requests_what_the_runner_requests_in_the_3d_box(x64, name):
    c, tr = _demonstrations(5, 3, seed=1)
    w = _weights(tr)
    bounds = np.array([[0.0, 1.0], [0.2, 0.8], [0.0, 0.5]])
    strategy = _strategy(name, 3)
    key, out = _runner(strategy, jax.random.key(11), c, w, 8, None, bounds)
    est = BayesianProMP(n_basis=N_BASIS, random_state=key, strategy=strategy).fit(c, tr)
    found = est.next_context(bounds=bounds)
    np.testing.assert_allclose(found, np.asarray(out.next_context[0, 0]), rtol=1e-9, atol=1e-9)
    assert np.all((found >= bounds[:, 0]) & (found <= bounds[:, 1]))


def test_a_named_strategy_takes_the_estimators_settings():
    est = BayesianProMP(
        n_basis=N_BASIS, alpha=0.3, prediction="top_component", mean_precision_prior=0.01,
        n_components=3, strategy="entropy", random_state=0,
    )  # fmt: skip
    est.fit(*_demonstrations(6, 1))
    s = est.strategy_
    assert isinstance(s, strategies.Ours)
    assert (s.alpha, s.prediction, s.mean_precision_prior, s.max_components) == (
        0.3, "top_component", 0.01, 3,
    )  # fmt: skip
    assert est.mean_precision_prior_ == 0.01 and est.mixture_.mean_precision_prior_ == 0.01
    # a class and an import path are built with them too (the defaults: beta_0 = 0.01, the
    # most likely component); an object keeps its own
    data = _demonstrations(6, 1)
    for spec in (strategies.Ours, "bpromp_jax.strategies:Ours"):
        est = BayesianProMP(n_basis=N_BASIS, strategy=spec, random_state=0).fit(*data)
        s = est.strategy_
        assert (s.prediction, s.mean_precision_prior) == ("top_component", 0.01), spec
        assert est.mean_precision_prior_ == 0.01, spec
    own = strategies.Ours(1)
    est = BayesianProMP(n_basis=N_BASIS, strategy=own, random_state=0).fit(*data)
    assert est.strategy_ is own and est.mean_precision_prior_ == 1.0  # its own fit (beta_0 1)
    assert strategies.strategy_options(FarthestContext) == frozenset()
    assert "mean_precision_prior" in strategies.strategy_options("bpromp_jax.strategies:Ours")


def test_user_docs_show_the_tested_strategy():
    """docs/api.md's "A strategy of your own" is tests/user_strategy.py's class, verbatim."""
    docs = (ROOT / "docs" / "api.md").read_text()
    source = (ROOT / "tests" / "user_strategy.py").read_text()
    blocks = re.findall(r"```python\n(.*?)```", docs, re.S)
    cls = source[source.index("@dataclasses.dataclass") :]
    assert any(cls.strip() in block for block in blocks)


def _distances(candidates, demonstrated):
    """Each candidate's distance to its nearest demonstrated context (NumPy)."""
    return np.linalg.norm(candidates[:, None] - demonstrated[None], axis=-1).min(axis=1)


@dataclasses.dataclass(frozen=True)
class FarthestByRule(FarthestContext):
    """The same requests; its predictions follow the run's rules (here: all the same)."""

    name: ClassVar[str] = "farthest_by_rule"
    predicts_by_rule: ClassVar[bool] = True

    def with_prediction(self, rule):
        return self


def test_a_users_strategy_runs_in_the_experiment_runner(tmp_path, x64):
    config = experiment.ExperimentConfig(
        strategies=(FarthestContext(1), "random", FarthestByRule(1)),
        n_repetitions=2,
        n_iterations=3,
        seed=5,
        predictions=("mixture_mean", "top_component"),
    )
    task = synthetic_task()
    state = experiment.run(config, task, tmp_path / "run", progress=False)
    results = experiment.load_results(tmp_path / "run" / "results.npz")
    assert list(results["strategies"]) == ["farthest", "random", "farthest_by_rule"]
    # read back, a strategy of one's own has the arms it was poured with
    assert [a.label for a in run_results.run_arms(results)] == [
        "farthest", "random/mixture_mean", "random/top_component",
        "farthest_by_rule/mixture_mean", "farthest_by_rule/top_component",
    ]  # fmt: skip
    for r in range(2):  # each request is a farthest candidate from those demonstrated
        for i in range(config.n_iterations):
            shown = state.X[0, r, : config.n_initial + i, :1]
            d = _distances(task.candidates, shown)
            asked = _distances(state.next_context[0, r, i][None], shown)[0]
            assert asked == pytest.approx(d.max(), abs=1e-12)
            assert state.next_context[0, r, i] in task.candidates
    assert np.isfinite(results["cost"][0]).any() and np.isfinite(results["cost"][1]).any()


def test_a_users_strategy_serves_the_estimator_and_a_session(tmp_path):
    c, tr = _demonstrations(4, 1, seed=3)
    grid = np.linspace(0.0, 1.0, 21)[:, None]
    est = BayesianProMP(n_basis=N_BASIS, strategy=FarthestContext, random_state=0).fit(c, tr)
    expected = grid[np.argmax(_distances(grid, c))]
    np.testing.assert_allclose(est.next_context(grid=grid), expected)
    session = TeachingSession.create(
        tmp_path / "s", ["fill"], [[0.0, 1.0]], ["x"], n_basis=N_BASIS, grid_size=21,
        strategy="tests.user_strategy:FarthestContext",
    )  # fmt: skip
    for ci, t in zip(c, tr, strict=True):
        session.add(ci, t)
    np.testing.assert_allclose(session.next(), expected)
    with pytest.raises(ValueError, match="import"):
        TeachingSession.create(
            tmp_path / "t", ["fill"], [[0.0, 1.0]], ["x"], strategy="tests.nowhere:Nothing"
        )


def test_bad_strategies_are_refused_before_any_work():
    with pytest.raises(ValueError, match="unknown strategy"):
        experiment.ExperimentConfig(strategies=("entropyy",))
    with pytest.raises(ValueError, match="not a strategy"):
        strategies.resolve_strategy(object(), 1)

    class NoBatch:  # every member of the protocol but select_batch
        name, n_context, acquisition_config, predicts_by_rule = "x", 1, None, False
        fits_conditional_model = False
        fit = predict = select = select_in_box = select_batch_in_box = staticmethod(print)
        with_prediction = conditional_model = staticmethod(print)

    with pytest.raises(ValueError, match=r"it lacks select_batch \("):
        strategies.resolve_strategy(NoBatch(), 1)
    with pytest.raises(ValueError, match="n_context"):
        strategies.resolve_strategy(FarthestContext(2), 1)
    with pytest.raises(ValueError, match="share a name"):
        experiment.ExperimentConfig(strategies=(FarthestContext(1), FarthestContext(2)))
    with pytest.raises(ValueError, match="settings of its own"):
        BayesianProMP(n_basis=N_BASIS, strategy="gp", random_state=0).fit(
            *_demonstrations(4, 1)
        ).next_context(grid=np.linspace(0, 1, 5)[:, None], density_weight=1.0)


def test_a_key_as_random_state_seeds_sampling_too():
    c, tr = _demonstrations(4, 1, seed=2)
    est = BayesianProMP(n_basis=N_BASIS, random_state=jax.random.key(3)).fit(c, tr)
    a, b = est.sample(c[0], 4), est.sample(c[0], 4)
    np.testing.assert_array_equal(a, b)
    other = est.sample(c[0], 4, random_state=jax.random.key(4))
    assert a.shape == (4, T, 1) and not np.allclose(a, other)


_FIT_CALLS: list[str] = []


@dataclasses.dataclass(frozen=True)
class CountingRandom(strategies.Random):
    """Random, counting the calls of its ``fit``; its model is the BGMM's (the flag says so)."""

    name: ClassVar[str] = "counting_random"

    def fit(self, key, X, n_demos, covariance_prior):
        _FIT_CALLS.append(self.name)
        return super().fit(key, X, n_demos, covariance_prior)


@dataclasses.dataclass(frozen=True)
class CountingRandomOwnModel(CountingRandom):
    """The same strategy, not declaring that its model is the BGMM's."""

    name: ClassVar[str] = "counting_random_own"
    fits_conditional_model: ClassVar[bool] = False


def test_the_estimator_reuses_its_bgmm_fit_exactly_when_a_strategy_declares_it(x64):
    """``fits_conditional_model``: a strategy declaring that its model is the BGMM's gets the
    estimator's fit (its ``fit`` is never called); one that does not is fitted; both request
    the same context and predict the same weights. The flag is true of a registered strategy
    exactly where its ``fit`` is ``acquisition.fit_model``'s conditional model (a jit of its
    own, beta_0 static) on the same key."""
    c, tr = _demonstrations(5, 1, seed=4)
    grid = np.linspace(0.0, 1.0, 11)[:, None]
    requests, predictions = [], []
    for cls in (CountingRandom, CountingRandomOwnModel):
        _FIT_CALLS.clear()
        est = BayesianProMP(n_basis=N_BASIS, strategy=cls, random_state=2).fit(c, tr)
        assert _FIT_CALLS == ([] if cls.fits_conditional_model else [cls.name])
        requests.append(est.next_context(grid=grid))
        predictions.append(est.predict(grid))
    np.testing.assert_array_equal(requests[0], requests[1])
    w = _weights(tr)
    X = np.full((8, 1 + w.shape[1]), np.nan)
    X[:5] = np.concatenate([c, w], axis=1)
    X, prior, key = (
        jnp.asarray(X),
        jnp.asarray(paper_covariance_prior(1, w.shape[1])),
        jax.random.key(3),
    )
    reference = jax.jit(acquisition.fit_model, static_argnames="config")
    for name in sorted(strategies.STRATEGIES):
        strategy = _strategy(name, 1)
        model = strategy.fit(key, X, jnp.asarray(5), prior)
        config = strategy.acquisition_config
        is_bgmm = config is not None and jax.tree.structure(model) == jax.tree.structure(
            reference(key, X, 5, prior, config=config)[0]
        )
        assert strategy.fits_conditional_model == is_bgmm, name
        if is_bgmm:
            want, _ = reference(key, X, 5, prior, config=config)
            for got_leaf, want_leaf in zip(
                jax.tree.leaves(model), jax.tree.leaves(want), strict=True
            ):
                np.testing.assert_allclose(got_leaf, want_leaf, rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(predictions[0], predictions[1], rtol=1e-6, atol=1e-6)
