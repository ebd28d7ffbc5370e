"""The four acquisition strategies (Ours, Random, GP, Conkey19) behind one interface."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from bpromp_jax import acquisition, entropy, strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from tests.helpers import paper_like_data

DC, DW, N_MAX = 2, 3, 10
SIZES = (2, 4, 7)
BOUNDS = np.array([[0.05, 1.0], [0.05, 1.0]])
# Small search budgets keep the CPU test fast; the defaults are tested for validity only.
SMALL = {
    "ours": {"n_box_samples": 64, "n_starts": 4, "n_steps": 10},
    "random": {},
    "gp": {"n_box_samples": 256},
    "conkey19": {"n_box_samples": 256},
    "ours_density": {"n_box_samples": 64, "n_starts": 4, "n_steps": 10},
    "lookahead": {"n_box_samples": 64, "n_target": 16},
}


def _grid(n=5, dc=DC):
    axes = [np.linspace(0.05, 1.0, n)] * dc
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dc)


def _padded_data():
    """(3, N_MAX, DC + DW) with SIZES valid rows; padding NaN (rep 0) or large garbage."""
    data = np.empty((3, N_MAX, DC + DW))
    garbage = np.random.default_rng(99).normal(scale=1e3, size=data.shape)
    for r, n in enumerate(SIZES):
        data[r] = np.nan if r == 0 else garbage[r]
        data[r, :n] = paper_like_data(n, DC, DW, seed=20 + r)
    return data


def _strategy(name):
    return strategies.make_strategy(name, DC, **SMALL[name])


def _one(strategy, key, x, n, prior, candidates, exclude, bounds):
    k_fit, k_sel, k_box = jax.random.split(key, 3)
    model = strategy.fit(k_fit, x, n, prior)
    pred = strategy.predict(model, candidates)
    index, scores = strategy.select(k_sel, model, candidates, exclude)
    box = strategy.select_in_box(k_box, model, bounds)
    return pred, index, scores, box


@functools.partial(jax.jit, static_argnums=0)
def _batched(strategy, keys, X, n, prior, candidates, exclude, bounds):
    one = functools.partial(_one, strategy)
    return jax.vmap(one, in_axes=(0, 0, 0, None, None, 0, None))(
        keys, X, n, prior, candidates, exclude, bounds
    )


# ----------------------------------------------------------------------------------------------
# All four: one interface, jit + vmap over repetitions, boxes respected
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(strategies.STRATEGIES))
def test_jit_vmap_over_repetitions_equals_one_by_one(x64, name):
    strategy = _strategy(name)
    assert isinstance(strategy, strategies.Strategy) and strategy.name == name
    hash(strategy)  # a static jit argument
    X = jnp.asarray(_padded_data())
    prior = jnp.asarray(paper_covariance_prior(DC, DW))
    grid = jnp.asarray(_grid())
    rng = np.random.default_rng(3)
    exclude = jnp.asarray(rng.random((3, len(grid))) < 0.3)
    bounds = jnp.asarray(BOUNDS)
    keys = jax.random.split(jax.random.key(5), 3)
    sizes = jnp.asarray(SIZES, jnp.int32)

    # The compiled fit: shared by the BGMM strategies (keyed on its settings), else per class.
    bgmm_based = name in ("ours", "random", "ours_density")
    fit = acquisition._fit_model_traced_prior if bgmm_based else type(strategy)._fit
    before = fit._cache_size()
    singles = [
        _one(strategy, keys[r], X[r], sizes[r], prior, grid, exclude[r], bounds) for r in range(3)
    ]
    assert fit._cache_size() - before <= 1  # one compiled fit for n_demos = 2, 4 and 7
    pred, index, scores, box = _batched(strategy, keys, X, sizes, prior, grid, exclude, bounds)
    for r in range(3):
        s_pred, s_index, s_scores, s_box = singles[r]
        # lookahead scores only the candidates it refits (-inf elsewhere, excluded ones too)
        allowed = ~np.asarray(exclude[r])
        assert np.all(np.isfinite(s_pred)) and np.all(np.isfinite(s_scores[allowed]))
        assert int(index[r]) == int(s_index)
        assert not bool(exclude[r, int(index[r])])
        np.testing.assert_allclose(pred[r], s_pred, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(scores[r], s_scores, rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(box[r], s_box, rtol=1e-7, atol=1e-10)
    assert index.dtype == jnp.int32 and index.shape == (3,)
    assert scores.shape == (3, len(grid)) and pred.shape == (3, len(grid), DW)
    box = np.asarray(box)
    assert box.shape == (3, DC)
    assert np.all(box >= BOUNDS[:, 0]) and np.all(box <= BOUNDS[:, 1])


# ----------------------------------------------------------------------------------------------
# Ours
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ours_model():
    with jax.enable_x64(True):
        strategy = _strategy("ours")
        X = _padded_data()[2]
        prior = jnp.asarray(paper_covariance_prior(DC, DW))
        model = strategy.fit(jax.random.key(0), jnp.asarray(X), SIZES[2], prior)
        return strategy, model, X, prior


def test_ours_selects_the_argmax_of_the_epistemic_entropy(x64, ours_model):
    strategy, model, _, _ = ours_model
    grid = jnp.asarray(_grid())
    values = np.asarray(entropy.epistemic_entropy(model, grid))
    index, scores = strategy.select(jax.random.key(1), model, grid, jnp.zeros(len(grid), bool))
    np.testing.assert_allclose(scores, values, rtol=1e-10)
    assert int(index) == int(np.argmax(values))
    exclude = np.zeros(len(grid), bool)
    exclude[np.argsort(values)[-3:]] = True  # the three best are taken
    index, _ = strategy.select(jax.random.key(1), model, grid, jnp.asarray(exclude))
    assert int(index) == int(np.argsort(values)[-4])


def _student_t_logpdf(x, loc, scale, dof):
    return stats.multivariate_t(loc=loc, shape=scale, df=dof).logpdf(x)


def test_ours_predicts_the_conditional_mean(x64, ours_model):
    """E[w | c] = sum_k pi_k(c) mu_k(c) recomputed with SciPy's Student-t (D_c = 2: no dof rule)."""
    strategy, model, _, _ = ours_model
    contexts = _grid(4)
    pred = np.asarray(strategy.predict(model, jnp.asarray(contexts)))
    m = jax.tree.map(np.asarray, model)
    used = np.isfinite(m.log_weights)
    expected = []
    for c in contexts:
        log_p = np.full(len(used), -np.inf)
        means = np.zeros((len(used), DW))
        for k in np.flatnonzero(used):
            scale = m.context_chol[k] @ m.context_chol[k].T
            log_p[k] = m.log_weights[k] + _student_t_logpdf(c, m.context_means[k], scale, m.dofs[k])
            means[k] = m.weight_means[k] + m.regression[k] @ (c - m.context_means[k])
        w = np.exp(log_p - np.logaddexp.reduce(log_p))
        expected.append(w @ means)
    np.testing.assert_allclose(pred, np.array(expected), rtol=1e-9, atol=1e-12)


def test_random_uses_the_same_bgmm_as_ours(x64, ours_model):
    ours, model, X, prior = ours_model
    random = _strategy("random")
    other = random.fit(jax.random.key(0), jnp.asarray(X), SIZES[2], prior)
    for a, b in zip(jax.tree.leaves(model), jax.tree.leaves(other), strict=True):
        np.testing.assert_array_equal(a, b)
    grid = jnp.asarray(_grid(3))
    np.testing.assert_array_equal(random.predict(other, grid), ours.predict(model, grid))


# ----------------------------------------------------------------------------------------------
# Random
# ----------------------------------------------------------------------------------------------


def test_random_is_reproducible_never_excluded_and_uniform(x64):
    strategy = _strategy("random")
    candidates = jnp.asarray(np.linspace(0.05, 1.0, 10)[:, None].repeat(DC, 1))
    exclude = jnp.zeros(10, bool).at[jnp.asarray([2, 7])].set(True)
    key = jax.random.key(11)
    i1, s1 = strategy.select(key, None, candidates, exclude)
    i2, s2 = strategy.select(key, None, candidates, exclude)
    assert int(i1) == int(i2)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(
        strategy.select_in_box(key, None, BOUNDS), strategy.select_in_box(key, None, BOUNDS)
    )

    n_draws = 4000
    keys = jax.random.split(jax.random.key(12), n_draws)
    picks, _ = jax.vmap(lambda k: strategy.select(k, None, candidates, exclude))(keys)
    counts = np.bincount(np.asarray(picks), minlength=10)
    assert counts[2] == 0 and counts[7] == 0
    allowed = np.delete(counts, [2, 7])
    assert stats.chisquare(allowed).pvalue > 1e-3  # uniform over the 8 allowed candidates
    assert len(np.unique(np.asarray(picks))) == 8  # different keys give different picks

    boxes = np.asarray(jax.vmap(lambda k: strategy.select_in_box(k, None, BOUNDS))(keys))
    assert np.all(boxes >= BOUNDS[:, 0]) and np.all(boxes <= BOUNDS[:, 1])
    for j in range(DC):  # uniform in the box (Kolmogorov-Smirnov)
        lo, hi = BOUNDS[j]
        assert stats.kstest(boxes[:, j], stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3


# ----------------------------------------------------------------------------------------------
# GP
# ----------------------------------------------------------------------------------------------


def _gp_data(n=6, seed=4):
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=(n, DC))
    w = np.sin(3 * c @ rng.normal(size=(DC, DW))) + 0.1 * rng.normal(size=(n, DW))
    return c, w


@pytest.mark.parametrize("noise", [1e-8, 1e-3])
def test_gp_equals_scikit_learn(x64, noise):
    c, w = _gp_data()
    queries = np.concatenate([np.random.default_rng(5).uniform(-0.5, 1.5, (30, DC)), c])
    strategy = strategies.make_strategy("gp", DC, noise=noise)
    model = strategy.fit(jax.random.key(0), jnp.asarray(np.hstack([c, w])), 6, jnp.eye(DC + DW))
    mean, var = strategy.mean_and_variance(model, jnp.asarray(queries))
    kernel = ConstantKernel(0.1**2, "fixed") * RBF(1.0, "fixed")
    ref = GaussianProcessRegressor(kernel, alpha=noise, optimizer=None, normalize_y=False)
    ref_mean, ref_std = ref.fit(c, w).predict(queries, return_std=True)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(var, ref_std[:, 0] ** 2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(strategy.predict(model, jnp.asarray(queries)), mean)

    # prior_mean="data": scikit-learn on the centred weights, plus their mean.
    data_gp = strategies.make_strategy("gp", DC, noise=noise, prior_mean="data")
    model = data_gp.fit(jax.random.key(0), jnp.asarray(np.hstack([c, w])), 6, jnp.eye(DC + DW))
    centred = ref.fit(c, w - w.mean(0)).predict(queries) + w.mean(0)
    np.testing.assert_allclose(data_gp.predict(model, jnp.asarray(queries)), centred, atol=1e-8)


def test_gp_padding_is_inert_and_variance_vanishes_at_demonstrations(x64):
    c, w = _gp_data()
    exact = np.hstack([c, w])
    padded = np.random.default_rng(6).normal(scale=100.0, size=(N_MAX, DC + DW))
    padded[:6] = exact
    strategy = strategies.make_strategy("gp", DC)
    prior = jnp.eye(DC + DW)
    far = np.array([[10.0, 10.0]])
    queries = jnp.asarray(np.concatenate([_grid(), c, far]))
    m_exact = strategy.fit(jax.random.key(0), jnp.asarray(exact), 6, prior)
    m_padded = strategy.fit(jax.random.key(0), jnp.asarray(padded), 6, prior)
    for a, b in zip(
        strategy.mean_and_variance(m_exact, queries),
        strategy.mean_and_variance(m_padded, queries),
        strict=True,
    ):  # equal up to rounding amplified by cond(K) ~ 1e7 (K is nearly singular for l = 1)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-13)
    _, var = strategy.mean_and_variance(m_padded, queries)
    var = np.asarray(var)
    assert np.all(var[-7:-1] < 1e-7)  # ~0 at the demonstrated contexts
    np.testing.assert_allclose(var[-1], 0.1**2, rtol=1e-6)  # the prior variance far away
    index, scores = strategy.select(None, m_padded, queries, jnp.zeros(len(queries), bool))
    assert int(index) == len(queries) - 1
    np.testing.assert_allclose(scores, var, rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------------------------
# Conkey19
# ----------------------------------------------------------------------------------------------


def _threshold_numpy(z, mean, cov, beta):
    x = mean + z @ np.linalg.cholesky(cov).T
    diff = x - mean
    d = np.sqrt(np.einsum("ni,ij,nj->n", diff, np.linalg.inv(cov), diff))
    kept = np.abs(d - d.mean()) <= beta * d.std()
    return d[kept].max()


def test_conkey_threshold_matches_numpy(x64):
    key = jax.random.key(21)
    mean = np.array([0.3, -1.0])
    cov = np.array([[0.04, 0.01], [0.01, 0.09]])
    tau = strategies.mahalanobis_threshold(key, jnp.asarray(mean), jnp.asarray(cov), 1000, 3.0)
    z = np.asarray(jax.random.normal(key, (1000, 2), jnp.float64))
    np.testing.assert_allclose(float(tau), _threshold_numpy(z, mean, cov, 3.0), rtol=1e-10)
    # Outliers beyond beta standard deviations are dropped.
    d = np.concatenate([np.random.default_rng(0).uniform(1.0, 2.0, 500), [40.0]])
    tau = float(strategies.threshold_from_distances(jnp.asarray(d), 3.0))
    assert tau == d[:-1].max()


def test_conkey_close_demo_joins_far_demo_opens_a_component(x64):
    strategy = strategies.make_strategy("conkey19", 1)
    rows = np.array([[0.5, 1.0, 2.0], [0.52, 1.2, 1.8], [0.95, -1.0, 0.5]])
    X = np.full((N_MAX, 3), 7.0)  # garbage padding
    X[:3] = rows
    prior = paper_covariance_prior(1, 2)
    key = jax.random.key(3)
    model = jax.tree.map(np.asarray, strategy.fit(key, jnp.asarray(X), 3, jnp.asarray(prior)))
    np.testing.assert_array_equal(model.labels[:4], [0, 0, 1, -1])
    np.testing.assert_array_equal(model.counts[:3], [2, 1, 0])
    assert model.active.sum() == 2 and model.active[:2].all()
    # Component 0: mean and exp(-N) shrinkage of the MLE covariance towards the prior.
    members = rows[:2]
    mle = np.cov(members.T, bias=True)
    delta = np.exp(-2.0)
    np.testing.assert_allclose(model.means[0], members.mean(0), rtol=1e-12)
    np.testing.assert_allclose(model.covariances[0], delta * prior + (1 - delta) * mle, rtol=1e-12)
    # Component 1: a single demonstration with the prior covariance, threshold from the rule.
    np.testing.assert_allclose(model.means[1], rows[2])
    np.testing.assert_allclose(model.covariances[1], prior)
    z = np.asarray(jax.random.normal(jax.random.fold_in(key, 2), (200, 1), jnp.float64))
    np.testing.assert_allclose(
        model.thresholds[1], _threshold_numpy(z, rows[2, :1], prior[:1, :1], 3.0), rtol=1e-10
    )
    # The far demonstration really was beyond component 0's threshold, the close one within.
    assert abs(0.95 - model.means[0, 0]) / np.sqrt(model.covariances[0, 0, 0]) > 5.0
    assert 0.02 / 0.1 < 1.0 < model.thresholds[1]


def _hand_made_library():
    """Two active components (one elongated along c_2) and an inactive one; D_c = 2, D_w = 2."""
    means = np.array([[0.5, 0.5, 1.0, -1.0], [0.1, 0.9, 0.0, 2.0], [0.9, 0.5, 5.0, 5.0]])
    covs = np.stack([np.eye(4) * 0.01] * 3)
    covs[0, 1, 1] = 1.0  # long along c_2
    covs[0, 0, 2] = covs[0, 2, 0] = 0.005  # c_1 - w_1 correlation
    covs[1, 1, 3] = covs[1, 3, 1] = -0.004
    return strategies.Conkey19Model(
        means=jnp.asarray(means),
        covariances=jnp.asarray(covs),
        counts=jnp.asarray([3, 2, 0], jnp.int32),
        thresholds=jnp.asarray([2.5, 2.5, 0.0]),
        active=jnp.asarray([True, True, False]),
        labels=jnp.full(5, -1, jnp.int32),
    )


def test_conkey_queries_the_farthest_context_in_mahalanobis_distance(x64):
    strategy = strategies.make_strategy("conkey19", 2)
    model = _hand_made_library()
    # (0.9, 0.5) sits on the inactive component; (0.5, 1.0) is far in Euclidean distance only.
    candidates = np.array([[0.9, 0.5], [0.5, 1.0], [0.5, 0.5], [0.3, 0.6], [0.2, 0.1]])
    m = jax.tree.map(np.asarray, model)
    dist = np.full((len(candidates), 2), np.inf)
    for k in range(2):
        inv = np.linalg.inv(m.covariances[k, :2, :2])
        diff = candidates - m.means[k, :2]
        dist[:, k] = np.sqrt(np.einsum("ni,ij,nj->n", diff, inv, diff))
    expected = dist.min(1)
    index, scores = strategy.select(None, model, jnp.asarray(candidates), jnp.zeros(5, bool))
    np.testing.assert_allclose(scores, expected, rtol=1e-12)
    assert int(index) == int(np.argmax(expected)) == 0
    index, _ = strategy.select(
        None, model, jnp.asarray(candidates), jnp.asarray([1, 0, 0, 0, 0]) > 0
    )
    assert int(index) == int(np.argsort(expected)[-2])


def test_conkey_prediction_is_gaussian_conditioning(x64):
    strategy = strategies.make_strategy("conkey19", 1)
    rows = np.array([[0.5, 1.0, 2.0], [0.53, 1.3, 1.7]])  # close: one component
    prior = paper_covariance_prior(1, 2)
    model = strategy.fit(jax.random.key(0), jnp.asarray(rows), 2, jnp.asarray(prior))
    assert int(np.sum(model.active)) == 1
    mean = rows.mean(0)
    cov = np.exp(-2.0) * prior + (1 - np.exp(-2.0)) * np.cov(rows.T, bias=True)
    contexts = np.array([[0.2], [0.5], [0.9]])
    expected = mean[1:] + (contexts - mean[0]) @ (cov[1:, :1] / cov[0, 0]).T
    np.testing.assert_allclose(strategy.predict(model, jnp.asarray(contexts)), expected, rtol=1e-10)

    # Two components: responsibilities from the context marginals, uniform weights.
    library = _hand_made_library()
    m = jax.tree.map(np.asarray, library)
    c = np.array([0.3, 0.7])
    log_r, cond = [], []
    for k in range(2):
        s = m.covariances[k]
        log_r.append(stats.multivariate_normal(m.means[k, :2], s[:2, :2]).logpdf(c))
        cond.append(m.means[k, 2:] + s[2:, :2] @ np.linalg.solve(s[:2, :2], c - m.means[k, :2]))
    r = np.exp(np.array(log_r) - np.logaddexp.reduce(log_r))
    pred = strategies.make_strategy("conkey19", 2).predict(library, jnp.asarray(c[None]))
    np.testing.assert_allclose(pred[0], r @ np.array(cond), rtol=1e-10)


# ----------------------------------------------------------------------------------------------
# Input validation
# ----------------------------------------------------------------------------------------------


def _valid_inputs():
    X = _padded_data()[0]  # NaN padding past the 2 valid rows: allowed
    return {
        "X": X,
        "n_demos": 2,
        "covariance_prior": paper_covariance_prior(DC, DW),
        "candidates": _grid(3),
        "exclude": np.zeros(9, bool),
        "contexts": _grid(2),
        "bounds": BOUNDS,
    }


def _with(**changes):
    inputs = _valid_inputs()
    inputs.update(changes)
    return inputs


def _nan_at(a, index):
    a = np.array(a, dtype=float)
    a[index] = np.nan
    return a


BAD_INPUTS = {
    "empty candidates": (_with(candidates=np.zeros((0, DC)), exclude=None), "empty"),
    "candidate dimension": (_with(candidates=np.zeros((9, DC + 1))), r"shape \(G, 2\)"),
    "NaN candidate": (_with(candidates=_nan_at(_grid(3), (4, 1))), "candidates contains NaN"),
    "all excluded": (_with(exclude=np.ones(9, bool)), "every candidate is excluded"),
    "exclude shape": (_with(exclude=np.zeros(8, bool)), "exclude must have shape"),
    "context dimension": (_with(contexts=np.zeros((4, 1))), r"contexts must have shape"),
    "NaN context": (_with(contexts=_nan_at(_grid(2), (0, 0))), "contexts contains NaN"),
    "empty contexts": (_with(contexts=np.zeros((0, DC))), "contexts is empty"),
    "NaN in X": (_with(X=_nan_at(_padded_data()[0], (1, 3))), r"X \(valid rows\) contains NaN"),
    "n_demos < 2": (_with(n_demos=1), r"n_demos must lie in \[2, N_max = 10\]"),
    "n_demos > N_max": (_with(n_demos=11), r"n_demos must lie in \[2, N_max = 10\]"),
    "float n_demos": (_with(n_demos=2.0), "n_demos must be integer"),
    "X without weights": (_with(X=np.zeros((N_MAX, DC))), "D_w >= 1"),
    "prior shape": (_with(covariance_prior=np.eye(3)), "covariance_prior must have shape"),
    "prior not PD": (_with(covariance_prior=-np.eye(DC + DW)), "positive definite"),
    "empty box": (_with(bounds=np.array([[0.5, 0.5], [0.0, 1.0]])), "lower < upper"),
    "box shape": (_with(bounds=np.zeros((3, 2))), r"bounds must have shape \(2, 2\)"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_check_inputs_rejects_bad_input(case):
    inputs, message = BAD_INPUTS[case]
    strategy = _strategy("gp")
    with pytest.raises(ValueError, match=message):
        strategies.check_inputs(strategy, **inputs)


def test_check_inputs_accepts_valid_and_batched_input():
    strategy = _strategy("conkey19")
    strategies.check_inputs(strategy, **_valid_inputs())  # NaN padding is fine
    strategies.check_inputs(strategy, X=_padded_data(), n_demos=np.asarray(SIZES))
    with pytest.raises(ValueError, match=r"n_demos must have shape \(3,\)"):
        strategies.check_inputs(strategy, X=_padded_data(), n_demos=2)


def test_factory_and_methods_reject_bad_configuration(x64):
    with pytest.raises(ValueError, match=r"unknown strategy 'tpe'.*conkey19"):
        strategies.make_strategy("tpe", 1)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['beta'\] for strategy 'gp'"):
        strategies.make_strategy("gp", 1, beta=3.0)
    with pytest.raises(ValueError, match="noise"):
        strategies.make_strategy("gp", 1, noise=0.0)
    with pytest.raises(ValueError, match="n_context"):
        strategies.make_strategy("ours", 0)
    with pytest.raises(ValueError, match="full"):
        from bpromp_jax import bgmm

        strategies.make_strategy("random", 1, bgmm=bgmm.BGMMConfig(covariance_type="diag"))
    # Shapes are checked at trace time by the methods themselves.
    gp = _strategy("gp")
    model = gp.fit(jax.random.key(0), jnp.asarray(_padded_data()[1]), 4, jnp.eye(DC + DW))
    with pytest.raises(ValueError, match="candidates must have shape"):
        gp.select(None, model, jnp.zeros((4, DC + 1)), jnp.zeros(4, bool))
    with pytest.raises(ValueError, match="covariance_prior must have shape"):
        gp.fit(jax.random.key(0), jnp.asarray(_padded_data()[1]), 4, jnp.eye(DC))
    with pytest.raises(ValueError, match="n_demos must lie"):  # eager calls validate values
        gp.fit(jax.random.key(0), jnp.asarray(_padded_data()[1]), 1, jnp.eye(DC + DW))
    with pytest.raises(ValueError, match=r"candidates must have shape \(M, 2\)"):  # traced
        jax.jit(lambda c: gp.select(None, model, c, jnp.zeros(4, bool)))(jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"bounds must have shape \(2, 2\)"):
        jax.jit(lambda b: gp.select_in_box(jax.random.key(0), model, b))(jnp.zeros((3, 2)))
