"""Information-density acquisition (beyond the paper; docs/method.md, Sec. 11)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from bpromp_jax import PAPER_SETTINGS, BayesianProMP, acquisition, predictive, strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data


def _demonstrations(n=8, seed=0):
    """1-D contexts in [0.3, 0.5] of the box [0.05, 1], trajectories (n, 30, 1)."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.3, 0.5, (n, 1))
    t = np.linspace(0, 1, 30)
    tr = (c[:, :, None] * np.sin(np.pi * t)[None, :, None]) + 0.01 * rng.normal(size=(n, 30, 1))
    return c, tr


def _scipy_log_density(mix, grid: np.ndarray) -> np.ndarray:
    """log sum_k pi_k St(c | m_k^c, scale_k^cc, nu_k + 1 - d) at 1-D contexts (G, 1), built
    with SciPy from a fitted mixture's attributes (Bishop Eq. 10.81-10.82, covariance form)."""
    d = mix.means_.shape[1]
    dof = mix.degrees_of_freedom_ + 1 - d
    scale = ((1 + mix.mean_precision_) * mix.degrees_of_freedom_ / (dof * mix.mean_precision_))[
        :, None, None
    ] * mix.covariances_
    return np.log(
        sum(
            w * stats.multivariate_t(m[:1], s[:1, :1], df=v).pdf(grid)
            for w, m, s, v in zip(mix.weights_, mix.means_, scale, dof, strict=True)
        )
    )


def test_context_density_is_the_predictive_mixtures_context_marginal(x64):
    """log p(c) equals sum_k pi_k St(c | m_k^c, scale_k^cc, nu_k + 1 - d) built with SciPy from
    the fitted mixture's attributes (Bishop Eq. 10.81-10.82 in covariance form)."""
    c, tr = _demonstrations()
    model = BayesianProMP(random_state=0).fit(c, tr)
    grid = np.linspace(0.0, 1.2, 13)[:, None]
    ref = _scipy_log_density(model.mixture_, grid)
    got = jax.vmap(predictive.context_log_density, in_axes=(None, 0))(model.model_, grid)
    np.testing.assert_allclose(got, ref, rtol=1e-9)


def _fitted(name, **options):
    X = paper_like_data(9, 1, 4, seed=4)
    X[:, 0] = np.linspace(0.3, 0.5, 9)  # demonstrated contexts in the middle of the box
    strategy = strategies.make_strategy(name, 1, **options)
    prior = jnp.asarray(paper_covariance_prior(1, 4))
    model = strategy.fit(jax.random.key(0), jnp.asarray(X), jnp.asarray(9), prior)
    return strategy, model


GRID = jnp.linspace(0.05, 1.0, 96)[:, None]
BOX = jnp.array([[0.05, 1.0]])


def test_density_weight_zero_is_ours_exactly(x64):
    ours, model = _fitted("ours", n_box_samples=64, n_starts=4, n_steps=10)
    dens, model_d = _fitted(
        "ours_density", density_weight=0.0, n_box_samples=64, n_starts=4, n_steps=10
    )
    exclude = jnp.zeros(len(GRID), bool).at[3].set(True)
    key = jax.random.key(5)
    i, s = ours.select(key, model, GRID, exclude)
    j, t = dens.select(key, model_d, GRID, exclude)
    assert int(i) == int(j)
    np.testing.assert_array_equal(s, t)
    np.testing.assert_array_equal(
        ours.select_in_box(key, model, BOX), dens.select_in_box(key, model_d, BOX)
    )


def test_a_larger_density_weight_asks_nearer_the_demonstrations(x64):
    """Ours asks at the border, far from the demonstrations in [0.3, 0.5]; the log density at
    the chosen context never falls as lambda grows (argmax of H + lambda log p), and a large
    lambda asks inside the demonstrated range. The box search agrees with the grid."""
    _, model = _fitted("ours")
    log_p = np.asarray(jax.vmap(predictive.context_log_density, in_axes=(None, 0))(model, GRID))
    chosen = []
    for lam in (0.0, 0.1, 0.3, 1.0, 3.0, 10.0):
        strategy, _ = _fitted("ours_density", density_weight=lam)
        index, scores = strategy.select(jax.random.key(0), model, GRID, jnp.zeros(len(GRID), bool))
        chosen.append(int(index))
        h = np.asarray(strategies.make_strategy("ours", 1).score(model, GRID))
        np.testing.assert_allclose(scores, h + lam * log_p, rtol=1e-10, atol=1e-10)
    densities = log_p[chosen]
    assert np.all(np.diff(densities) >= -1e-12), densities
    first, last = float(GRID[chosen[0], 0]), float(GRID[chosen[-1], 0])
    assert first < 0.2 or first > 0.7, first  # the paper's acquisition: the border
    assert 0.25 <= last <= 0.55, last
    strategy, _ = _fitted("ours_density", density_weight=10.0, n_starts=8, n_steps=50)
    box = float(strategy.select_in_box(jax.random.key(1), model, BOX)[0])
    assert 0.25 <= box <= 0.55, box
    value = acquisition.information_density(model, jnp.array([[box]]), 10.0)[0]
    assert value >= np.asarray(scores).max() - 1e-3 * abs(float(value))  # the grid's best


def test_the_estimator_and_the_session_ask_by_the_information_density(x64, tmp_path):
    """``BayesianProMP.next_context(..., density_weight=lambda)``: lambda = 0 is the paper's
    request; lambda = 10 asks the argmax of H_lower + 10 log p with p from SciPy (the mixture's
    attributes), by the demonstrated [0.3, 0.5], on the grid and in the box; the session's
    ``next`` and the CLI pass it on and record it."""
    c, tr = _demonstrations()
    model = BayesianProMP(context_bounds=[[0.05, 1.0]], random_state=0, **PAPER_SETTINGS)
    model.fit(c, tr)
    grid = np.linspace(0.05, 1.0, 96)[:, None]
    paper = model.next_context(grid=grid)
    np.testing.assert_array_equal(model.next_context(grid=grid, density_weight=0.0), paper)
    assert paper[0] < 0.2 or paper[0] > 0.7
    log_p = _scipy_log_density(model.mixture_, grid)
    expected = grid[np.argmax(model.epistemic_entropy(grid) + 10.0 * log_p)]
    np.testing.assert_array_equal(model.next_context(grid=grid, density_weight=10.0), expected)
    assert 0.2 < expected[0] < 0.6  # by the demonstrations in [0.3, 0.5]
    box = model.next_context(n_starts=8, search_steps=50, random_state=0, density_weight=10.0)
    assert 0.2 < box[0] < 0.6, box
    rounds = model.next_contexts(3, grid=grid, density_weight=10.0)[:, 0]  # distinct, nearby
    assert len(set(rounds.tolist())) == 3 and np.all((rounds > 0.2) & (rounds < 0.6)), rounds
    with pytest.raises(ValueError, match="density_weight"):
        model.next_context(grid=grid, density_weight=-1.0)

    from bpromp_jax.cli import main as cli
    from bpromp_jax.session import TeachingSession

    s = TeachingSession.create(
        tmp_path / "s", ["fill"], [[0.05, 1.0]], ["x"], n_steps=30, **PAPER_SETTINGS
    )
    for ci, ti in zip(c, tr, strict=True):
        s.add(ci, ti)
    asked = s.next(density_weight=10.0)
    assert 0.2 < asked[0] < 0.6 and s.history()[-1]["density_weight"] == 10.0
    assert cli(["next", str(s.path), "--density-weight", "10", "--no-plot", "-q"]) == 0
    assert cli(["next", str(s.path), "--density-weight", "-1", "--no-plot"]) == 1


def _near_0_8(c):
    """A user's density of the contexts of interest: N(0.8, 0.05^2) over the 1-D box."""
    return jax.scipy.stats.norm.logpdf(c[0], 0.8, 0.05)


def test_a_user_given_density_pulls_the_requests_towards_it(x64):
    """With ``log_density``, rho is the user's density instead of the demonstrations': the
    grid scores are H + lambda log rho with rho from SciPy, and a heavy lambda asks near the
    user's 0.8 on the grid and in the box, away from the demonstrations in [0.3, 0.5]."""
    _, model = _fitted("ours")
    strategy, _ = _fitted(
        "ours_density", density_weight=10.0, log_density=_near_0_8, n_starts=8, n_steps=50
    )
    index, scores = strategy.select(jax.random.key(0), model, GRID, jnp.zeros(len(GRID), bool))
    h = np.asarray(strategies.make_strategy("ours", 1).score(model, GRID))
    ref = h + 10.0 * stats.norm(0.8, 0.05).logpdf(np.asarray(GRID[:, 0]))
    np.testing.assert_allclose(scores, ref, rtol=1e-10, atol=1e-8)
    assert abs(float(GRID[index, 0]) - 0.8) < 0.1
    box = float(strategy.select_in_box(jax.random.key(1), model, BOX)[0])
    assert abs(box - 0.8) < 0.1, box
    # jit and vmap over repetitions take it as static configuration
    keys = jax.random.split(jax.random.key(2), 2)
    picks = jax.jit(jax.vmap(lambda k: strategy.select_in_box(k, model, BOX)))(keys)
    assert np.all(np.abs(np.asarray(picks) - 0.8) < 0.1), picks
    with pytest.raises(ValueError, match="log_density"):
        strategies.make_strategy("ours_density", 1, log_density=0.8)


@pytest.mark.parametrize("bad", [-0.5, float("nan"), float("inf"), True, "1"])
def test_a_bad_density_weight_is_refused(bad):
    with pytest.raises(ValueError, match="density_weight"):
        strategies.make_strategy("ours_density", 1, density_weight=bad)
