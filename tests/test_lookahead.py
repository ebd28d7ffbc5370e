"""Lookahead (docs/method.md, Sec. 14): believed demonstrations, refits, the integrated
epistemic variance over the targets."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bpromp_jax import acquisition, entropy, predictive, promp, strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from bpromp_jax.strategies.lookahead import Lookahead
from tests.helpers import paper_like_data

DC, DW, N_MAX, N = 1, 4, 8, 5
GRID = np.linspace(0.05, 1.0, 24)[:, None]
BOUNDS = np.array([[0.05, 1.0]])
SMALL = {"n_box_samples": 64, "n_target": 16}  # the box budgets; the grid uses the defaults


def _data(n=N, seed=1, padding=np.nan):
    X = np.full((N_MAX, DC + DW), padding)
    X[:n] = paper_like_data(n, DC, DW, seed=seed)
    return X


def _prior():
    return paper_covariance_prior(DC, DW)


def _interior(contexts, lo=0.05, hi=1.0):
    pad = 0.1 * (hi - lo)
    return np.all((contexts >= lo + pad) & (contexts <= hi - pad), axis=-1)


_fit_model = jax.jit(acquisition.fit_model, static_argnames="config")


def _epistemic(model, c, prediction="mixture_mean"):
    """Sigma_epi(c) (D_w, D_w) of weight_moments, as NumPy."""
    cond = predictive.condition(model, jnp.asarray(c))
    return np.asarray(predictive.weight_moments(model, cond, prediction=prediction).epistemic)


# ----------------------------------------------------------------------------------------------
# (1) the refits equal separate fits on the augmented data
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("objective", ["variance", "entropy"])
def test_refits_equal_separate_fits_on_the_augmented_data(x64, objective):
    s = strategies.make_strategy("lookahead", DC, objective=objective)
    assert isinstance(s, Lookahead) and isinstance(s, strategies.Strategy)
    X, prior, key = _data(), _prior(), jax.random.key(4)
    model = s.fit(key, jnp.asarray(X), N, jnp.asarray(prior))
    grid = jnp.asarray(GRID)
    # the model reads as its ConditionalModel wherever one is read by field
    np.testing.assert_array_equal(
        entropy.epistemic_entropy(model, grid), entropy.epistemic_entropy(model.conditional, grid)
    )
    inside = _interior(GRID)
    weights = np.asarray(s.grid_targets(grid))
    np.testing.assert_allclose(weights, inside / inside.sum(), rtol=1e-12)

    picks = np.array([0, 7, 15, 23])
    got = np.asarray(
        jax.jit(s.lookahead_objectives)(model, grid[picks], grid, s.grid_targets(grid))
    )

    expected = []
    for c in GRID[picks]:
        current = model.conditional
        mean = predictive.weight_moments(current, predictive.condition(current, c)).mean
        augmented = np.full((N_MAX + 1, DC + DW), np.nan)
        augmented[:N] = X[:N]
        augmented[N] = np.concatenate([c, np.asarray(mean)])
        refit, _ = _fit_model(key, augmented, N + 1, prior, s.acquisition_config)
        if objective == "variance":
            values = [np.trace(_epistemic(refit, t)) for t in GRID[inside]]
        else:
            values = np.asarray(entropy.epistemic_entropy(refit, GRID[inside]))
        expected.append(np.mean(values))
    expected = np.asarray(expected)
    assert np.all(np.isfinite(expected)) and np.ptp(expected) > 1e-3 * np.abs(expected).max()
    np.testing.assert_allclose(got, expected, rtol=1e-7)

    if objective == "variance":  # select scores what it refitted: all 24 <= 16 + 16
        index, scores = s.select(jax.random.key(0), model, grid, np.zeros(24, bool))
        np.testing.assert_allclose(np.asarray(scores)[picks], -expected, rtol=1e-7)
        assert int(index) == int(np.argmax(np.asarray(scores)))


# ----------------------------------------------------------------------------------------------
# (2) the trajectory-space objective
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("prediction", ["mixture_mean", "top_component"])
def test_trajectory_variance_is_the_trace_of_phi_sigma_phi_t_over_t(x64, prediction):
    basis = (50, 2, 2)  # D_w = 2 basis functions x 2 control dims = 4
    s = strategies.make_strategy("lookahead", DC, basis=basis, prediction=prediction)
    model = s.fit(jax.random.key(2), jnp.asarray(_data()), N, jnp.asarray(_prior()))
    phi = np.asarray(promp.block_basis(promp.rbf_basis(*basis)))  # (T D, M D)
    targets = GRID[::3]
    reference = np.array(
        [np.trace(phi @ _epistemic(model.conditional, t, prediction) @ phi.T) / 50 for t in targets]
    )
    weight_space = np.array(
        [np.trace(_epistemic(model.conditional, t, prediction)) for t in targets]
    )
    got = strategies.epistemic_variance(model, jnp.asarray(targets), basis, prediction=prediction)
    np.testing.assert_allclose(got, reference, rtol=1e-9)
    assert not np.allclose(reference, weight_space, rtol=1e-3)  # the basis matters
    rho = np.linspace(1.0, 2.0, len(targets))
    rho /= rho.sum()
    np.testing.assert_allclose(
        s.objective_of(model, jnp.asarray(targets), jnp.asarray(rho)), rho @ reference, rtol=1e-9
    )
    np.testing.assert_allclose(
        strategies.epistemic_variance(model, jnp.asarray(targets), None, prediction=prediction),
        weight_space,
        rtol=1e-9,
    )
    with pytest.raises(ValueError, match="basis"):
        strategies.epistemic_variance(model, jnp.asarray(targets), (50, 3, 2))


# ----------------------------------------------------------------------------------------------
# (3) jit + vmap over repetitions, grid and box, exclusion
# ----------------------------------------------------------------------------------------------


def _one(s, key, x, n, prior, candidates, exclude, bounds):
    k_fit, k_sel, k_box = jax.random.split(key, 3)
    model = s.fit(k_fit, x, n, prior)
    index, scores = s.select(k_sel, model, candidates, exclude)
    return index, scores, s.select_in_box(k_box, model, bounds)


@functools.partial(jax.jit, static_argnums=0)
def _batched(s, keys, X, n, prior, candidates, exclude, bounds):
    return jax.vmap(functools.partial(_one, s), in_axes=(0, 0, 0, None, None, 0, None))(
        keys, X, n, prior, candidates, exclude, bounds
    )


def test_select_under_jit_and_vmap_never_returns_an_excluded_candidate():
    s = strategies.make_strategy("lookahead", DC, **SMALL)
    sizes = np.array([3, 5, 8])
    garbage = np.random.default_rng(0).normal(scale=1e3, size=(3, N_MAX, DC + DW))
    X = np.stack([_data(n, seed=10 + r, padding=np.nan) for r, n in enumerate(sizes)])
    X[1, sizes[1] :] = garbage[1, sizes[1] :]  # padding may hold anything
    rng = np.random.default_rng(3)
    exclude = rng.random((3, len(GRID))) < 0.4
    exclude[0, :20] = True  # rep 0: only 4 allowed
    index, scores, box = _batched(
        s,
        jax.random.split(jax.random.key(5), 3),
        jnp.asarray(X, jnp.float32),
        jnp.asarray(sizes, jnp.int32),
        jnp.asarray(_prior(), jnp.float32),
        jnp.asarray(GRID, jnp.float32),
        jnp.asarray(exclude),
        jnp.asarray(BOUNDS, jnp.float32),
    )
    index, scores, box = np.asarray(index), np.asarray(scores), np.asarray(box)
    assert index.shape == (3,) and index.dtype == np.int32 and scores.shape == (3, len(GRID))
    assert scores.dtype == np.float32 and box.shape == (3, DC)
    for r in range(3):
        assert not exclude[r, index[r]]
        assert np.all(np.isfinite(scores[r, ~exclude[r]]))  # all allowed refitted
        assert np.all(scores[r, exclude[r]] == -np.inf)
        assert index[r] == np.argmax(np.where(exclude[r], -np.inf, scores[r]))
    assert np.all(np.isfinite(box)) and np.all((box >= 0.05) & (box <= 1.0))


# ----------------------------------------------------------------------------------------------
# (4) a density of interest moves the requests
# ----------------------------------------------------------------------------------------------


def _smooth_data(seed):
    """N demonstrations in [0.5, 0.95], weights affine in the context plus noise."""
    rng = np.random.default_rng(seed)
    c = np.linspace(0.5, 0.95, N) + rng.uniform(-0.03, 0.03, N)
    w = c[:, None] * rng.normal(size=DW) + rng.normal(size=DW) + 0.05 * rng.normal(size=(N, DW))
    X = np.full((N_MAX, DC + DW), np.nan)
    X[:N, 0], X[:N, 1:] = c, w
    return X


def _near_08(c):
    return -0.5 * jnp.sum((c - 0.8) ** 2) / 0.05**2


def test_a_density_of_interest_draws_the_requests_to_it():
    default = strategies.make_strategy("lookahead", DC, **SMALL)
    focused = strategies.make_strategy("lookahead", DC, log_density=_near_08, **SMALL)
    assert hash(focused) != hash(default)
    grid = jnp.asarray(GRID, jnp.float32)
    weights = np.asarray(focused.grid_targets(grid))
    assert GRID[np.argmax(weights), 0] == pytest.approx(0.8, abs=0.03)
    assert weights[~_interior(GRID)].max() == 0.0
    prior = jnp.asarray(_prior(), jnp.float32)

    @functools.partial(jax.jit, static_argnums=0)
    def requests(s, keys, X):
        def one(key, x):
            model = s.fit(key, x, N, prior)
            index, _ = s.select(key, model, grid, jnp.zeros(len(GRID), bool))
            return grid[index, 0], s.select_in_box(key, model, jnp.asarray(BOUNDS, jnp.float32))[0]

        return jax.vmap(one)(keys, X)

    X = np.stack([_smooth_data(seed) for seed in range(4)])  # demonstrations in [0.5, 0.95]
    keys = jax.random.split(jax.random.key(0), 4)
    default_c = np.concatenate(requests(default, keys, jnp.asarray(X, jnp.float32)))
    focused_c = np.concatenate(requests(focused, keys, jnp.asarray(X, jnp.float32)))
    near, far = np.abs(focused_c - 0.8), np.abs(default_c - 0.8)
    assert np.all(near <= 0.25), near
    assert near.mean() + 0.3 < far.mean(), (focused_c, default_c)


# ----------------------------------------------------------------------------------------------
# (5) batches
# ----------------------------------------------------------------------------------------------


def test_batches_are_distinct_on_the_grid_and_have_the_shape_in_the_box():
    s = strategies.make_strategy("lookahead", DC, **SMALL)
    X, prior = jnp.asarray(_data(), jnp.float32), jnp.asarray(_prior(), jnp.float32)
    exclude = np.zeros(len(GRID), bool)
    exclude[[4, 11, 12]] = True
    picks = np.asarray(
        s.select_batch(jax.random.key(1), X, N, prior, jnp.asarray(GRID), exclude, 3)
    )
    assert picks.shape == (3,) and len(set(picks.tolist())) == 3 and not exclude[picks].any()
    box = np.asarray(s.select_batch_in_box(jax.random.key(1), X, N, prior, BOUNDS, 3))
    assert box.shape == (3, DC) and np.all(np.isfinite(box))
    assert np.all((box >= 0.05) & (box <= 1.0))


# ----------------------------------------------------------------------------------------------
# (6) the subset rule
# ----------------------------------------------------------------------------------------------


def test_the_refitted_subset_is_the_top_entropy_plus_uniform_draws(x64):
    s = strategies.make_strategy("lookahead", DC, n_top=3, n_uniform=4)
    model = s.fit(jax.random.key(0), jnp.asarray(_data()), N, jnp.asarray(_prior()))
    grid = jnp.asarray(GRID)
    exclude = np.zeros(len(GRID), bool)
    exclude[::2] = True  # 12 allowed > 3 + 4
    h = np.asarray(s.score(model, grid))
    chosen = set()
    for seed in range(5):
        index, used = s.refit_subset(jax.random.key(seed), model, grid, jnp.asarray(exclude))
        index, used = np.asarray(index), np.asarray(used)
        assert index.shape == (7,) and used.all() and len(set(index.tolist())) == 7
        assert not exclude[index].any()
        top = np.argsort(-np.where(exclude, -np.inf, h))[:3]
        assert set(index[:3].tolist()) == set(top.tolist())
        chosen |= set(index[3:].tolist())
    assert len(chosen) > 4  # the uniform part varies with the key

    # n_top + n_uniform >= the allowed count: every allowed one, nothing else
    few = np.ones(len(GRID), bool)
    few[[1, 6, 9, 17, 20]] = False
    index, used = s.refit_subset(jax.random.key(0), model, grid, jnp.asarray(few))
    assert set(np.asarray(index)[np.asarray(used)].tolist()) == {1, 6, 9, 17, 20}
    everyone = strategies.make_strategy("lookahead", DC)  # 16 + 16 >= 24
    index, used = everyone.refit_subset(jax.random.key(0), model, grid, jnp.zeros(24, bool))
    assert set(np.asarray(index)[np.asarray(used)].tolist()) == set(range(24))


def test_options_are_checked():
    for bad, match in (
        ({"objective": "mean"}, "objective"),
        ({"basis": (300, 20)}, "basis"),
        ({"n_top": 0, "n_uniform": 0}, "n_top"),
        ({"margin": 0.5}, "margin"),
        ({"chunk": 0}, "chunk"),
        ({"log_density": 1.0}, "log_density"),
    ):
        with pytest.raises(ValueError, match=match):
            strategies.make_strategy("lookahead", DC, **bad)
