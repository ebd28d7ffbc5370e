"""The two prediction rules (docs/method.md, Sec. 8) against a hand computation from the fitted
mixture's scikit-learn-style attributes (SciPy's multivariate t), for D_c = 1 and 2."""

import jax
import numpy as np
import pytest
from scipy.stats import multivariate_t

from bpromp_jax import PAPER_SETTINGS, BayesianProMP, predictive, promp
from bpromp_jax.strategies import make_strategy


def _demos(n, n_context, n_steps=40, seed=0):
    """Two ways of doing the task: the sign of the bump flips with the first context."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=(n, n_context))
    t = np.linspace(0, 1, n_steps)
    amp = np.where(c[:, 0] > 0.5, 1.0, -1.0) * (1.0 + c.sum(1))
    tr = amp[:, None] * np.sin(np.pi * t)[None] + 0.02 * rng.normal(size=(n, n_steps))
    return c, tr[:, :, None]


def _by_hand(mix, n_context: int, context: np.ndarray, dof_margin=predictive.DOF_MARGIN):
    """Eq. 7 weights and Eq. 9 means from weights_, means_, covariances_, degrees_of_freedom_,
    mean_precision_ (covariance-form Student-t, docs/method.md Sec. 3); returns the mixture
    mean and the top component's mean (D_w,) under the dof rule of Sec. 5."""
    dc = n_context
    d = mix.means_.shape[1]
    log_w, means, dof_cond = [], [], []
    for k in range(len(mix.weights_)):
        nu, beta = mix.degrees_of_freedom_[k], mix.mean_precision_[k]
        dof = nu + 1 - d
        sigma = (1 + beta) * nu / (beta * dof) * mix.covariances_[k]
        m_c, m_w = mix.means_[k, :dc], mix.means_[k, dc:]
        s_cc, s_wc = sigma[:dc, :dc], sigma[dc:, :dc]
        log_t = multivariate_t(loc=m_c, shape=s_cc, df=dof).logpdf(context)
        log_w.append(np.log(mix.weights_[k]) + log_t)
        means.append(m_w + s_wc @ np.linalg.solve(s_cc, context - m_c))
        dof_cond.append(dof + dc)
    log_w, means, dof_cond = np.array(log_w), np.array(means), np.array(dof_cond)
    keep = dof_cond - 2 > dof_margin
    w = np.where(keep, np.exp(log_w - log_w[keep].max()), 0.0)
    w /= w.sum()
    return w @ means, means[np.argmax(np.where(keep, log_w, -np.inf))]


@pytest.mark.parametrize("n_context", [1, 2])
def test_top_component_is_the_eq9_mean_of_the_most_likely_component(x64, n_context):
    c, tr = _demos(30, n_context)
    bounds = [[0.05, 1.0]] * n_context
    model = BayesianProMP(context_bounds=bounds, random_state=0, prediction="mixture_mean")
    model.fit(c, tr)
    top = BayesianProMP(context_bounds=bounds, random_state=0, prediction="top_component")
    top.fit(c, tr)
    queries = np.random.default_rng(1).uniform(0.05, 1.0, size=(7, n_context))
    got_mix, got_top = model.predict(queries), top.predict(queries)
    n_differ = 0
    for i, q in enumerate(queries):
        mix_w, top_w = _by_hand(model.mixture_, n_context, q)
        np.testing.assert_allclose(
            got_mix[i], promp.reconstruct(model.basis_, mix_w), rtol=1e-7, atol=1e-9
        )
        np.testing.assert_allclose(
            got_top[i], promp.reconstruct(model.basis_, top_w), rtol=1e-7, atol=1e-9
        )
        n_differ += not np.allclose(got_mix[i], got_top[i], atol=1e-3)
    assert n_differ > 0  # the data have two modes: the rules must part somewhere


def test_top_component_distribution_is_one_component(x64):
    c, tr = _demos(30, 1)
    top = BayesianProMP(random_state=0, prediction="top_component").fit(c, tr)
    dist = top.predict_distribution([[0.3], [0.8]])
    # one component's spread: no between-component variance, so far below the mixture's
    mix = BayesianProMP(random_state=0, prediction="mixture_mean").fit(c, tr)
    mix = mix.predict_distribution([[0.3], [0.8]])
    assert np.all(dist.aleatoric_std.max(axis=(1, 2)) < mix.aleatoric_std.max(axis=(1, 2)))


def test_mixture_mean_is_unchanged(x64):
    """The mixture mean (the paper's rule, ``PAPER_SETTINGS``) is the mean of
    predictive.weight_moments, bit for bit, in the estimator and in the strategies (both sides
    op by op: programs compiled apart may round apart)."""
    c, tr = _demos(12, 2)
    model = BayesianProMP(random_state=0, **PAPER_SETTINGS).fit(c, tr)
    q = np.array([[0.2, 0.3], [0.7, 0.9]])
    ours = make_strategy("ours", 2)
    X = np.concatenate([c, model.weights_], axis=1)
    fitted = ours.fit(jax.random.key(0), X, 12, np.diag([0.01] * 2 + [1.0] * 20))
    with jax.disable_jit():
        cond = predictive.conditional(model.model_, jax.numpy.asarray(q))
        w = jax.vmap(lambda x: predictive.weight_moments(model.model_, x).mean)(cond)
        np.testing.assert_array_equal(
            model.predict(q), np.asarray(promp.reconstruct(model.basis_, w), dtype=float)
        )
        cond = predictive.conditional(fitted, jax.numpy.asarray(q))
        w = jax.vmap(lambda x: predictive.weight_moments(fitted, x).mean)(cond)
        np.testing.assert_array_equal(ours.predict(fitted, q), w)


def test_strategy_top_component_picks_one_component_mean(x64):
    c, tr = _demos(16, 1)
    model = BayesianProMP(random_state=0).fit(c, tr)
    X = np.concatenate([c, model.weights_], axis=1)
    prior = np.diag([0.01] + [1.0] * 20)
    ours = make_strategy("ours", 1, prediction="top_component")
    fitted = ours.fit(jax.random.key(0), X, 16, prior)
    q = np.linspace(0.1, 0.9, 9)[:, None]
    got = np.asarray(ours.predict(fitted, q))
    cond = predictive.conditional(fitted, jax.numpy.asarray(q))
    lw = np.asarray(predictive.moment_log_weights(cond))
    means = np.asarray(cond.means)
    np.testing.assert_array_equal(got, means[np.arange(len(q)), np.argmax(lw, axis=1)])


def test_unknown_prediction_is_refused():
    with pytest.raises(ValueError, match="unknown prediction 'median'"):
        make_strategy("ours", 1, prediction="median")
    c, tr = _demos(6, 1)
    with pytest.raises(ValueError, match=r"'prediction' parameter .* among"):
        BayesianProMP(prediction="median").fit(c, tr)


@pytest.mark.parametrize("rule", ["top_component", "mixture_mean"])
def test_samples_and_via_points_follow_the_rule(x64, rule):
    """``sample`` draws from the distribution ``predict_distribution`` summarises under each
    rule (Monte Carlo mean and std, two-mode data, several components); under the most likely
    component, conditioning on its own mean at some times leaves the mean unchanged (Gaussian
    conditioning) and keeps that one component with weight 1."""
    c, tr = _demos(30, 1)
    model = BayesianProMP(random_state=0, prediction=rule).fit(c, tr)
    assert model.mixture_.n_components > 1
    for context in (0.45, 0.55):  # beside the switch of modes: both components weigh in
        dist = model.predict_distribution([[context]])
        draws = model.sample([context], n_samples=20_000, random_state=1)
        err = 5 * dist.total_std[0].max() / np.sqrt(20_000) + 1e-6
        np.testing.assert_allclose(draws.mean(0), dist.mean[0], atol=err)
        np.testing.assert_allclose(draws.std(0), dist.total_std[0], rtol=0.05, atol=1e-4)
    if rule == "top_component":
        mean = model.predict([[0.55]])[0]
        times = np.array([5, 20, 35])
        via = model.condition_via_points([0.55], times, mean[times])
        assert sorted(via.weights.tolist())[-1] == 1.0 and np.sum(via.weights > 0) == 1
        np.testing.assert_allclose(via.mean_trajectory, mean, atol=1e-6)
