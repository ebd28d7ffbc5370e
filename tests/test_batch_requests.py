"""Batch requests: q distinct contexts per round by the kriging-believer rule (docs/method.md,
Sec. 12), for every strategy."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bpromp_jax import strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data

DC, DW, N_MAX = 1, 3, 8
GRID = jnp.linspace(0.05, 1.0, 24)[:, None]
SMALL = {"n_box_samples": 16, "n_starts": 2, "n_steps": 5}


def _make(name):
    opts = SMALL if name in ("ours", "ours_density") else {}
    if name in ("gp", "conkey19"):
        opts = {"n_box_samples": 16}
    return strategies.make_strategy(name, DC, **opts)


def _data(n=4, seed=0):
    X = np.full((N_MAX, DC + DW), np.nan)
    X[:n] = paper_like_data(n, DC, DW, seed=seed)
    X[:n, 0] = np.linspace(0.3, 0.6, n)
    return jnp.asarray(X), jnp.asarray(n), jnp.asarray(paper_covariance_prior(DC, DW))


@pytest.mark.parametrize("name", ["ours", "ours_density", "random", "gp"])
def test_one_request_is_select_on_fit_with_the_documented_keys(x64, name):
    strategy = _make(name)
    X, n, prior = _data()
    exclude = jnp.zeros(len(GRID), bool).at[5].set(True)
    key = jax.random.key(3)
    (batch,) = np.asarray(strategy.select_batch(key, X, n, prior, GRID, exclude, 1))
    k_fit, k_select = jax.random.split(jax.random.split(key, 1)[0])
    single, _ = strategy.select(k_select, strategy.fit(k_fit, X, n, prior), GRID, exclude)
    assert batch == int(single)


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    name=st.sampled_from(list(strategies.STRATEGIES)),
    seed=st.integers(0, 1000),
    n_excluded=st.integers(0, 12),
)
def test_a_batch_never_repeats_a_context_or_returns_an_excluded_one(x64, name, seed, n_excluded):
    q = 3  # the rounds' size in the file's other tests: one compiled round per strategy
    strategy = _make(name)
    X, n, prior = _data(seed=seed % 7)
    rng = np.random.default_rng(seed)
    exclude = np.zeros(len(GRID), bool)
    exclude[rng.choice(len(GRID), n_excluded, replace=False)] = True
    picks = np.asarray(
        strategy.select_batch(jax.random.key(seed), X, n, prior, GRID, jnp.asarray(exclude), q)
    )
    assert picks.shape == (q,) and len(set(picks.tolist())) == q
    assert not exclude[picks].any()


def test_believing_a_request_lowers_the_entropy_there(x64):
    """The pseudo-demonstration at the first pick lowers the epistemic entropy around it, so
    Ours' second pick is not the first pick's neighbour, which the q top scores of one fit would
    give: the batch spreads over the box."""
    strategy = _make("ours")
    X, n, prior = _data()
    none = jnp.zeros(len(GRID), bool)
    picks = np.asarray(strategy.select_batch(jax.random.key(0), X, n, prior, GRID, none, 3))
    k_fit = jax.random.split(jax.random.split(jax.random.key(0), 3)[0])[0]
    scores = np.asarray(strategy.score(strategy.fit(k_fit, X, n, prior), GRID))
    top = np.argsort(-scores)[:2]
    assert picks[0] == top[0]
    assert abs(float(GRID[top[1], 0] - GRID[top[0], 0])) < 0.05  # one fit: neighbours
    assert abs(float(GRID[picks[1], 0] - GRID[picks[0], 0])) > 0.3, (picks, top)


def test_jit_vmap_over_repetitions_equals_one_by_one(x64):
    strategy = _make("ours_density")
    data = [_data(n=n, seed=s) for n, s in ((3, 0), (4, 1), (6, 2))]
    X = jnp.stack([d[0] for d in data])
    n = jnp.stack([d[1] for d in data])
    prior = data[0][2]
    exclude = jnp.zeros((3, len(GRID)), bool).at[1, 0].set(True)
    keys = jax.random.split(jax.random.key(1), 3)
    batched = jax.jit(
        jax.vmap(functools.partial(strategy.select_batch, q=3), in_axes=(0, 0, 0, None, None, 0))
    )(keys, X, n, prior, GRID, exclude)
    for r in range(3):
        one = strategy.select_batch(keys[r], X[r], n[r], prior, GRID, exclude[r], 3)
        np.testing.assert_array_equal(batched[r], one)


def test_bad_batch_sizes_are_refused():
    strategy = _make("random")
    X, n, prior = _data()
    for q, match in (
        (0, "q must be an integer >= 1"),
        (2.0, "q must be an integer"),
        (25, "exceeds the 24 candidates"),
    ):
        with pytest.raises(ValueError, match=match):
            strategy.select_batch(jax.random.key(0), X, n, prior, GRID, jnp.zeros(24, bool), q)


BOUNDS = np.array([[0.05, 1.0]])


@pytest.mark.parametrize("name", ["ours", "ours_density", "random"])
def test_a_round_in_the_box_starts_with_the_single_request(x64, name):
    """``select_batch_in_box``: q = 1 is ``select_in_box`` on ``fit`` with the documented keys;
    every pick lies in the box; vmapped over repetitions it gives each one's own round."""
    strategy = _make(name)
    X, n, prior = _data()
    key = jax.random.key(4)
    (batch,) = np.asarray(strategy.select_batch_in_box(key, X, n, prior, BOUNDS, 1))
    k_fit, k_select = jax.random.split(jax.random.split(key, 1)[0])
    single = strategy.select_in_box(k_select, strategy.fit(k_fit, X, n, prior), BOUNDS)
    np.testing.assert_allclose(batch, single, rtol=1e-12)
    keys = jax.random.split(jax.random.key(5), 2)
    data = [_data(n=m, seed=s) for m, s in ((3, 1), (5, 2))]
    Xs, ns = jnp.stack([d[0] for d in data]), jnp.stack([d[1] for d in data])
    rounds = jax.jit(
        jax.vmap(lambda k, x, m: strategy.select_batch_in_box(k, x, m, prior, BOUNDS, 3))
    )(keys, Xs, ns)
    assert rounds.shape == (2, 3, DC)
    assert np.all((rounds >= 0.05) & (rounds <= 1.0))
    for r in range(2):
        one = strategy.select_batch_in_box(keys[r], Xs[r], ns[r], prior, BOUNDS, 3)
        np.testing.assert_allclose(rounds[r], one, rtol=1e-9, atol=1e-12)


def test_believing_a_request_in_the_box_moves_the_next_one_away(x64):
    """Ours in the box: after believing its first pick, the second lies far from it (the
    pseudo-demonstration lowered the entropy there), as on a grid."""
    strategy = _make("ours")
    X, n, prior = _data()
    picks = np.asarray(strategy.select_batch_in_box(jax.random.key(0), X, n, prior, BOUNDS, 3))
    assert abs(picks[1, 0] - picks[0, 0]) > 0.3, picks
    with pytest.raises(ValueError, match="q must be an integer >= 1"):
        strategy.select_batch_in_box(jax.random.key(0), X, n, prior, BOUNDS, 0)
    with pytest.raises(ValueError, match="bounds"):
        strategy.select_batch_in_box(jax.random.key(0), X, n, prior, np.array([[1.0, 0.0]]), 2)


def test_a_dense_round_in_the_box_stays_among_the_demonstrations(x64):
    """Ours-density with a heavy density term (lambda = 10) in the box: every pick of a round of
    3 lies among the demonstrations (contexts 0.3-0.6), where Ours asks at the border."""
    X, n, prior = _data()
    key = jax.random.key(6)
    dense = strategies.make_strategy("ours_density", DC, density_weight=10.0, n_starts=4)
    picks = np.asarray(dense.select_batch_in_box(key, X, n, prior, BOUNDS, 3))[:, 0]
    assert np.all((picks > 0.2) & (picks < 0.7)), picks
    border = np.asarray(_make("ours").select_batch_in_box(key, X, n, prior, BOUNDS, 1))[0, 0]
    assert border < 0.2 or border > 0.9, border
