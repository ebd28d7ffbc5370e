"""The acquisition step: grid vs loop, exclusion, continuous search, one compiled step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bpromp_jax import BayesianGaussianMixture, acquisition, entropy, predictive
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data


@pytest.fixture(scope="module")
def models():
    out = {}
    with jax.enable_x64(True):
        for dc in (1, 2):
            X = paper_like_data(9, dc, 10, seed=dc)
            est = BayesianGaussianMixture(
                n_components=5, covariance_prior=paper_covariance_prior(dc, 10), random_state=0
            ).fit(X)
            out[dc] = predictive.conditional_model(est.state_, est.config_, n_context=dc)
    return out


def _grid(dc, n=21):
    axes = [np.linspace(0.05, 1.0, n)] * dc
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dc)


def test_vmapped_grid_equals_a_plain_loop(x64, models):
    model = models[2]
    grid = jnp.asarray(_grid(2, 9))
    values = acquisition.grid_entropy(model, grid)
    geom = entropy.pair_geometry(model)
    at = jax.jit(entropy.entropy_at)  # one point per call: a loop, not a vmap
    loop = [float(at(model, geom, grid[i])) for i in range(len(grid))]
    np.testing.assert_allclose(values, loop, rtol=1e-12)


def test_exclusion_skips_demonstrated_contexts(x64, models):
    model = models[1]
    grid = jnp.asarray(_grid(1, 50))
    index, context, values = acquisition.select_from_grid(model, grid)
    assert int(index) == int(np.argmax(values))
    np.testing.assert_array_equal(context, grid[index])
    exclude = jnp.zeros(len(grid), bool).at[index].set(True)
    second, _, _ = acquisition.select_from_grid(model, grid, exclude)
    assert int(second) == int(np.argsort(np.asarray(values))[-2])


@pytest.mark.parametrize(
    ("values", "exclude", "expected"),
    [
        ([1.0, 3.0, 2.0, 3.0], [False, False, False, False], 1),  # first on ties
        ([1.0, 3.0, 2.0, 3.0], [False, True, False, False], 3),
        ([5.0, -np.inf, -np.inf, -np.inf], [True, False, False, False], 1),  # never excluded 0
        ([np.nan] * 4, [True, True, False, False], 2),  # NaN scores: the first allowed
        ([-np.inf, 2.0, np.nan, 1.0], [True, True, True, False], 3),
    ],
)
def test_argmax_never_returns_an_excluded_candidate_while_one_is_allowed(values, exclude, expected):
    from bpromp_jax.strategies._base import _pick

    v, e = jnp.asarray(values), jnp.asarray(exclude)
    assert int(_pick(v, e)) == expected
    if not np.isnan(values).any():
        assert int(acquisition.argmax_grid(v, e)) == expected


@pytest.mark.parametrize("dc", [1, 2])
def test_continuous_search_finds_at_least_the_grid_maximum(x64, models, dc):
    model = models[dc]
    grid = jnp.asarray(_grid(dc, 41 if dc == 1 else 21))
    _, _, values = acquisition.select_from_grid(model, grid)
    bounds = jnp.asarray([[0.05, 1.0]] * dc)
    context, value = acquisition.continuous_search(
        jax.random.key(0), model, bounds, n_starts=16, n_steps=150
    )
    assert np.all(np.asarray(context) >= 0.05 - 1e-12) and np.all(
        np.asarray(context) <= 1.0 + 1e-12
    )
    assert float(value) >= float(jnp.max(values)) - 1e-9
    np.testing.assert_allclose(
        float(entropy.epistemic_entropy(model, context[None])[0]), float(value), rtol=1e-10
    )


def test_acquisition_step_is_one_compiled_function_for_every_size_and_vmaps(x64):
    dc, dw, n_max = 1, 10, 12
    config = acquisition.AcquisitionConfig(n_context=dc)
    prior = jnp.asarray(paper_covariance_prior(dc, dw))
    grid = jnp.asarray(_grid(1, 30))
    exclude = jnp.zeros(len(grid), bool)
    data = np.full((3, n_max, dc + dw), np.nan)
    sizes = [2, 7, 12]
    for r, n in enumerate(sizes):
        data[r, :n] = paper_like_data(n, dc, dw, seed=10 + r)
    keys = jax.random.split(jax.random.key(1), 3)
    step = acquisition.acquisition_step
    before = step._cache_size()  # other tests of this process may have compiled it already
    singles = [
        step(keys[r], jnp.asarray(data[r]), jnp.asarray(n), grid, exclude, prior, config=config)
        for r, n in enumerate(sizes)
    ]
    assert step._cache_size() - before <= 1  # one compiled function served N = 2, 7 and 12
    batched = jax.vmap(lambda k, x, n: step(k, x, n, grid, exclude, prior, config=config))(
        keys, jnp.asarray(data), jnp.asarray(sizes)
    )
    for r in range(3):
        assert int(batched.index[r]) == int(singles[r].index)
        np.testing.assert_allclose(batched.entropies[r], singles[r].entropies, rtol=1e-9)
    # The step equals the composition of the public pieces on the unpadded data.
    n = sizes[1]
    fit_model = jax.jit(acquisition.fit_model, static_argnames="config")  # eager: ~6 s more
    model, result = fit_model(keys[1], jnp.asarray(data[1]), jnp.asarray(n), prior, config=config)
    np.testing.assert_allclose(
        singles[1].entropies, entropy.epistemic_entropy(model, grid), rtol=1e-10
    )
    assert int(result.n_iter) == int(singles[1].n_iter)


def test_config_rejects_non_full_covariances():
    from bpromp_jax import bgmm

    with pytest.raises(ValueError, match="full"):
        acquisition.AcquisitionConfig(n_context=1, bgmm=bgmm.BGMMConfig(covariance_type="diag"))
