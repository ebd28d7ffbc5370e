"""BayesianProMP: predictions against independent references, the API, and bad input."""

import jax
import numpy as np
import pytest
from sklearn.linear_model import LinearRegression

from bpromp_jax import BayesianGaussianMixture, BayesianProMP, promp


def _linear_demos(n, n_steps=60, seed=0, noise=0.01):
    """Trajectories whose shape depends linearly on a 1-D context."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.05, 1.0, size=(n, 1))
    t = np.linspace(0, 1, n_steps)
    tr = (1.5 - c) * np.sin(np.pi * t)[None, :] + noise * rng.normal(size=(n, n_steps))
    return c, tr[:, :, None]


@pytest.fixture(scope="module")
def fitted(computed_once):
    def compute():
        c, tr = _linear_demos(40)
        model = BayesianProMP(n_components=1, context_bounds=[[0.05, 1.0]], random_state=0)
        return model.fit(c, tr), c, tr

    with jax.enable_x64(True):  # fitted in float64
        return computed_once("bayesian-promp-fitted", compute)


def test_fitted_attributes(fitted):
    model, c, _ = fitted
    assert isinstance(model.mixture_, BayesianGaussianMixture)
    assert model.mixture_.means_.shape == (1, 1 + 20)
    np.testing.assert_allclose(model.mixture_.means_[0, 0], c.mean(), rtol=1e-2)  # contexts first
    assert model.weights_.shape == (40, 20) and model.basis_.phi_1d.shape == (60, 20)
    assert (model.n_context_, model.n_steps_, model.n_dims_) == (1, 60, 1)


def test_one_gaussian_prediction_is_the_linear_regression_of_weights(x64, fitted):
    """With K = 1 and many demonstrations, E[w | c] tends to least squares regression of w on c."""
    model, c, _ = fitted
    reg = LinearRegression().fit(c, model.weights_)
    query = np.array([[0.2], [0.5], [0.9]])
    expected = np.asarray(promp.reconstruct(model.basis_, reg.predict(query)))
    np.testing.assert_allclose(model.predict(query), expected, atol=0.02)


def test_distribution_matches_samples_of_the_predictive(x64, fitted):
    """``total`` against Monte Carlo; its split into aleatoric and epistemic parts is checked
    against Eqs. 10-13 in tests/test_predictive.py."""
    model, _, _ = fitted
    dist = model.predict_distribution([[0.3], [1.0]], full_covariance=True)
    assert dist.aleatoric_cov.shape == (2, 60, 60)
    samples = model.sample([0.3], n_samples=20_000, random_state=1)
    assert samples.shape == (20_000, 60, 1)
    np.testing.assert_allclose(
        samples.mean(0), dist.mean[0], atol=5 * dist.total_std[0].max() / np.sqrt(20_000) + 1e-6
    )
    np.testing.assert_allclose(samples.std(0), dist.total_std[0], rtol=0.05, atol=1e-4)


def test_variable_length_demonstrations_are_aligned(x64):
    c, tr = _linear_demos(6, n_steps=50)
    lengths = [50, 45, 60, 52, 48, 55]
    ragged = [
        np.interp(np.linspace(0, 1, n), np.linspace(0, 1, 50), tr[i, :, 0])[:, None]
        for i, n in enumerate(lengths)
    ]
    model = BayesianProMP(n_steps=50, random_state=0).fit(c, ragged)
    assert model.n_steps_ == 50 and model.mixture_.n_components == 5
    assert model.predict([[0.5]]).shape == (1, 50, 1)


def test_entropy_and_next_context(x64):
    c, tr = _linear_demos(5, seed=3)
    model = BayesianProMP(context_bounds=[[0.05, 1.0]], random_state=0).fit(c, tr)
    grid = np.linspace(0.05, 1.0, 40)[:, None]
    h = model.epistemic_entropy(grid)
    np.testing.assert_allclose(model.next_context(grid=grid), grid[np.argmax(h)])
    exclude = np.zeros(40, bool)
    exclude[np.argmax(h)] = True
    np.testing.assert_allclose(
        model.next_context(grid=grid, exclude=exclude), grid[np.argsort(h)[-2]]
    )
    best = model.next_context(n_starts=8, search_steps=100)
    assert 0.05 <= best[0] <= 1.0
    assert model.epistemic_entropy(best[None])[0] >= h.max() - 1e-9
    assert np.all(model.epistemic_entropy(grid, bound="upper") >= h - 1e-9)


def test_condition_via_points_passes_through_them(x64, fitted):
    model, _, _ = fitted
    out = model.condition_via_points([0.5], times=[30], positions=[[2.0]], noise=1e-8)
    assert abs(out.mean_trajectory[30, 0] - 2.0) < 1e-3
    assert out.weights.shape == (1,) and out.covs.shape == (1, 20, 20)


BAD = [
    (lambda c, t: (c.copy() * np.nan, t), "contexts contains NaN"),
    (
        lambda c, t: (c, np.where(np.arange(60) == 3, np.nan, t[..., 0])[..., None]),
        "trajectories contains NaN",
    ),
    (lambda c, t: (c[:3], t), "3 contexts but 5 trajectories"),
    (lambda c, t: (c, t[:, :1]), "at least 2 time steps"),
    (lambda c, t: (c + 5.0, t), "outside the declared bounds"),
    (lambda c, t: (c[:1], t[:1]), "at least 2 demonstrations"),
    # NumPy would cast these silently (or complex to its real part with a warning)
    (lambda c, t: (c + 0j, t), "contexts must hold real numbers, got complex numbers"),
    (lambda c, t: (c, t + 1j), "trajectories must hold real numbers, got complex numbers"),
    (lambda c, t: (c > 0.5, t), "contexts must hold real numbers, got booleans"),
    (lambda c, t: (c, list(t > 0)), "trajectory 0 must hold real numbers, got booleans"),
    (lambda c, t: (c.astype(str), t), "contexts must hold real numbers, got strings"),
]


@pytest.mark.parametrize(("mutate", "match"), BAD)
def test_bad_input_is_rejected(mutate, match):
    c, tr = _linear_demos(5)
    c, tr = mutate(c, tr)
    with pytest.raises(ValueError, match=match):
        BayesianProMP(context_bounds=[[0.05, 1.0]]).fit(c, tr)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"context_std": -0.1}, "context_std"),  # squared in the prior: -0.1 would act as 0.1
        ({"weight_std": 0.0}, "weight_std"),
        ({"alpha": 1.0}, "alpha"),
        ({"prediction": "median"}, "prediction"),
        ({"n_basis": 0}, "n_basis"),
        ({"ridge": -1.0}, "ridge"),
        ({"init_params": "nope"}, "init_params"),
    ],
)
def test_bad_parameters_are_rejected_before_the_fit(params, match, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("the fit started")

    monkeypatch.setattr(BayesianProMP, "_fit", no_work)
    with pytest.raises(ValueError, match=f"'{match}' parameter"):
        BayesianProMP(**params).fit(*_linear_demos(5)[:2])


def test_bad_query_is_rejected(x64, fitted):
    model, _, _ = fitted
    with pytest.raises(ValueError, match="dimensions"):
        model.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="outside"):
        model.epistemic_entropy([[1.5]])
    with pytest.raises(ValueError, match="dimensions"):
        model.next_context(grid=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="excluded"):
        model.next_context(grid=[[0.2], [0.4]], exclude=[True, True])
    with pytest.raises(ValueError, match="list"):
        BayesianProMP().fit([[0.1], [0.2]], "not trajectories")
    with pytest.raises(ValueError, match="complex"):
        model.predict(np.array([[0.3 + 0.1j]]))


def test_bad_arguments_raise_before_any_work(fitted):
    model, _, _ = fitted
    with pytest.raises(ValueError, match="n_starts must be an integer >= 1"):
        model.next_context(bounds=[[0.05, 1.0]], n_starts=-1)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        model.sample([0.5], -1)
    with pytest.raises(ValueError, match="empty"):
        model.next_context(grid=np.zeros((0, 1)))
    with pytest.raises(ValueError, match="outside context_bounds"):
        model.next_context(bounds=[[0.0, 5.0]])  # a context there could not be predicted
    with pytest.raises(ValueError, match="finite"):
        BayesianProMP(context_bounds=[[0.0, np.inf]]).fit(*_linear_demos(5)[:2])


def test_a_context_too_far_from_the_data_raises_instead_of_nan(fitted):
    """Without context_bounds, a context whose distance overflows gives an error, not NaN or a
    silent 0 entropy; in float32 the overflow comes sooner."""
    _, c, tr = fitted
    model = BayesianProMP(n_components=1, random_state=0).fit(c, tr)  # no context_bounds
    assert np.all(np.isfinite(model.predict_distribution([[1e20]]).mean))  # float64: finite
    for call in (model.predict_distribution, model.epistemic_entropy, model.predict):
        with pytest.raises(ValueError, match="too far from the demonstrations"):
            call([[1e200]])
    m32 = BayesianProMP(n_components=1, random_state=0).fit(
        c.astype(np.float32), tr.astype(np.float32)
    )
    with pytest.raises(ValueError, match="overflows in float32"):
        m32.epistemic_entropy([[1e20]])


class _FromResponsibilities(BayesianGaussianMixture):
    """The estimator started from given responsibilities (``resp0_``)."""

    def _initial_responsibilities(self, X):
        return self.resp0_


def test_one_compiled_fit_serves_every_number_of_demonstrations():
    """K = min(5, N - 1) changes with N, yet N = 3..6 (one row bucket of 8) compile one fit
    (``acquisition.fit_model_compiled``): the mixture is fitted in 5 slots, the last 5 - K
    masked; its fitted attributes hold the K components and equal an unpadded fit of the
    mixture estimator (no slots, no padding) started from the same k-means responsibilities."""
    from bpromp_jax import acquisition, kmeans

    rng = np.random.default_rng(3)
    c = rng.uniform(0.05, 1.0, (6, 1))
    tr = np.sin(np.linspace(0, 3, 30))[None, :, None] * c[:, :, None] + 0.01 * rng.normal(
        size=(6, 30, 1)
    )
    BayesianProMP(random_state=0).fit(c[:3], tr[:3])
    compiled = acquisition._fit_model_traced_prior._cache_size()
    models = {n: BayesianProMP(random_state=0).fit(c[:n], tr[:n]) for n in (4, 5, 6)}
    assert acquisition._fit_model_traced_prior._cache_size() == compiled
    grid = np.linspace(0.05, 1.0, 7)[:, None]
    for n, model in models.items():
        k = min(5, n - 1)
        fitted = model.mixture_
        assert fitted.means_.shape[0] == k and fitted.weights_.shape == (k,)
        with jax.enable_x64(True):  # the fit's k-means start: its key, on the padded rows
            k_fit = jax.random.split(model.key_)[0]
            rows = np.arange(len(model.data_)) < n
            resp = kmeans.initial_responsibilities(
                jax.random.split(k_fit, 1)[0], model.data_, jax.numpy.asarray(rows),
                jax.numpy.arange(5) < k,
            )  # fmt: skip
        ref = _FromResponsibilities(**fitted.get_params())
        ref.resp0_ = np.asarray(resp)[:n, :k]
        ref.fit(np.concatenate([c[:n], model.weights_], axis=1))
        for name in ("means_", "weights_", "covariances_", "mean_precision_", "lower_bound_"):
            np.testing.assert_allclose(
                getattr(fitted, name), getattr(ref, name), rtol=1e-6, atol=1e-8, err_msg=name
            )
        assert np.all(np.isfinite(model.epistemic_entropy(grid)))


def test_next_contexts_are_distinct_believed_requests():
    """q = 1 is next_context; q = 4 gives distinct, non-excluded grid points spread over the box
    (each believed request lowers the entropy around it), and the estimator is unchanged."""
    rng = np.random.default_rng(5)
    c = rng.uniform(0.3, 0.6, (6, 1))
    tr = np.sin(np.linspace(0, 3, 30))[None, :, None] * c[:, :, None] + 0.01 * rng.normal(
        size=(6, 30, 1)
    )
    model = BayesianProMP(random_state=0).fit(c, tr)
    grid = np.linspace(0.05, 1.0, 40)[:, None]
    exclude = np.zeros(40, bool)
    exclude[[0, 39]] = True
    np.testing.assert_array_equal(
        model.next_contexts(1, grid=grid, exclude=exclude)[0],
        model.next_context(grid=grid, exclude=exclude),
    )
    before = model.weights_.copy()
    picks = model.next_contexts(4, grid=grid, exclude=exclude)
    assert picks.shape == (4, 1) and len(np.unique(picks)) == 4
    assert not np.isin(picks[:, 0], grid[exclude, 0]).any()
    assert np.isin(picks[:, 0], grid[:, 0]).all()
    assert np.ptp(picks) > 0.3  # not four neighbours of the first pick
    np.testing.assert_array_equal(model.weights_, before)
    with pytest.raises(ValueError, match="exceeds the 38 grid points"):
        model.next_contexts(39, grid=grid, exclude=exclude)
    with pytest.raises(ValueError, match="q must be an integer"):
        model.next_contexts(0, grid=grid)
    # in the box: q = 1 is the continuous next_context, q = 3 stays inside the box
    box = [[0.05, 1.0]]
    kw = dict(bounds=box, n_starts=4, search_steps=30, random_state=2)
    np.testing.assert_allclose(model.next_contexts(1, **kw)[0], model.next_context(**kw))
    in_box = model.next_contexts(3, **kw)
    assert in_box.shape == (3, 1) and np.all((in_box >= 0.05) & (in_box <= 1.0))


def test_the_paper_prior_is_diagonal_with_its_standard_deviations():
    """docs/method.md, Sec. 2: diag([0.1^2] * D_c + [1^2] * M D), written out by hand."""
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    np.testing.assert_allclose(
        paper_covariance_prior(2, 3), np.diag([0.01, 0.01, 1, 1, 1]), rtol=1e-15, atol=0
    )
    np.testing.assert_allclose(
        paper_covariance_prior(1, 1, context_std=0.5, weight_std=2.0),
        np.diag([0.25, 4.0]),
        rtol=1e-15,
        atol=0,
    )
