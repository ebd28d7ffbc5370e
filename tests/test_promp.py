"""Tests for bpromp_jax.promp against independent NumPy/SciPy references."""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from bpromp_jax import promp

# ------------------------------------------------------------------------------------------
# Independent references (written from the formulas, not from the module)
# ------------------------------------------------------------------------------------------


def ref_phi(T: int, M: int, normalize: bool = False) -> np.ndarray:
    """phi_m(t) = exp(-(t - c_m)^2 / (2 h)), c = linspace(0, T-1, M), h = ((T-1)/M)^2."""
    out = np.empty((T, M))
    h = ((T - 1) / M) ** 2
    for t in range(T):
        for m in range(M):
            c = m * (T - 1) / (M - 1) if M > 1 else 0.0
            out[t, m] = np.exp(-((t - c) ** 2) / (2 * h))
    if normalize:
        out /= out.sum(axis=1, keepdims=True)
    return out


def ref_block(T: int, M: int, D: int) -> np.ndarray:
    return np.kron(ref_phi(T, M), np.eye(D))


def ref_observed_rows(T: int, M: int, D: int, times: np.ndarray) -> np.ndarray:
    """Rows t*D + d of the explicit block basis, in (v, d) order."""
    big = ref_block(T, M, D)
    rows = [t * D + d for t in times for d in range(D)]
    return big[rows]


def ref_condition(mu, sigma, A, y, r):
    """Condition the joint Gaussian of (w, y = A w + eps) on y with numpy.linalg.solve."""
    s_wy = sigma @ A.T
    s_yy = A @ sigma @ A.T + np.diag(r)
    mean = mu + s_wy @ np.linalg.solve(s_yy, y - A @ mu)
    cov = sigma - s_wy @ np.linalg.solve(s_yy, s_wy.T)
    return mean, cov


def random_spd(rng: np.random.Generator, n: int) -> np.ndarray:
    b = rng.standard_normal((n, n))
    return b @ b.T / n + 0.1 * np.eye(n)


# ------------------------------------------------------------------------------------------
# Basis
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize(("T", "M"), [(50, 20), (7, 3), (101, 1)])
def test_basis_values_match_formula(T, M, normalize):
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=2, normalize=normalize)
        assert b.phi_1d.dtype == jnp.float64
        np.testing.assert_allclose(b.phi_1d, ref_phi(T, M, normalize), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(b.centres, np.linspace(0, T - 1, M), rtol=1e-13)
        np.testing.assert_allclose(b.width, ((T - 1) / M) ** 2, rtol=1e-13)
        assert (b.n_steps, b.n_basis, b.n_dims, b.n_weights) == (T, M, 2, 2 * M)
        assert bool(b.normalized) == normalize
    if normalize:
        np.testing.assert_allclose(np.asarray(b.phi_1d).sum(1), 1.0, rtol=1e-12)


def test_basis_width_is_a_variance():
    # At one standard deviation sqrt(h) from a centre the feature is exp(-1/2).
    T, M = 201, 20
    b = promp.rbf_basis(T, M)
    h = float(b.width)
    assert h == pytest.approx(100.0)  # ((201 - 1) / 20)^2
    c = float(b.centres[0])
    assert float(b.phi_1d[int(c + np.sqrt(h)), 0]) == pytest.approx(np.exp(-0.5), rel=1e-6)


def test_basis_default_dtype_is_float32():
    b = promp.rbf_basis(30)
    assert b.phi_1d.dtype == jnp.float32
    assert b.phi_1d.shape == (30, 20)
    assert not bool(b.normalized)


@pytest.mark.parametrize(
    ("args", "match"),
    [((1,), "n_steps"), ((10, 0), "n_basis"), ((10, 5, 0), "n_dims"), ((10.0,), "n_steps")],
)
def test_basis_rejects_bad_sizes(args, match):
    with pytest.raises(ValueError, match=match):
        promp.rbf_basis(*args)


def test_basis_rejects_integer_dtype():
    with pytest.raises(ValueError, match="floating"):
        promp.rbf_basis(10, dtype=jnp.int32)


@pytest.mark.parametrize("D", [1, 2, 3])
def test_block_basis_is_kronecker(D):
    with jax.enable_x64(True):
        b = promp.rbf_basis(40, 6, n_dims=D)
        big = np.asarray(promp.block_basis(b))
    assert big.shape == (40 * D, 6 * D)
    np.testing.assert_allclose(big, np.kron(np.asarray(b.phi_1d), np.eye(D)), rtol=0, atol=0)
    np.testing.assert_allclose(big, ref_block(40, 6, D), rtol=1e-13, atol=1e-15)
    # Time-major convention: row t*D + d, column m*D + d.
    if D > 1:
        assert big[3 * D + 1, 2 * D + 1] == pytest.approx(ref_phi(40, 6)[3, 2])
        assert big[3 * D + 1, 2 * D + 0] == 0.0


# ------------------------------------------------------------------------------------------
# Weights and reconstruction
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("D", [1, 3])
def test_fit_weights_matches_lstsq_on_block_matrix(D):
    rng = np.random.default_rng(0)
    T, M, N = 60, 20, 4
    trajs = rng.standard_normal((N, T, D))
    big = ref_block(T, M, D)
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        w = np.asarray(promp.fit_weights(b, trajs))
        w_single = np.asarray(promp.fit_weights(b, trajs[1]))
    assert w.shape == (N, M * D)
    for i in range(N):
        ref, *_ = np.linalg.lstsq(big, trajs[i].reshape(T * D), rcond=None)
        np.testing.assert_allclose(w[i], ref, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(w_single, w[1], rtol=1e-12, atol=1e-12)


def test_fit_weights_ridge_matches_closed_form():
    rng = np.random.default_rng(1)
    T, M, D, ridge = 30, 10, 2, 0.7
    trajs = rng.standard_normal((3, T, D))
    big = ref_block(T, M, D)
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        w = np.asarray(promp.fit_weights(b, trajs, ridge=ridge))
        w0 = np.asarray(promp.fit_weights(b, trajs))
    ref = np.linalg.solve(big.T @ big + ridge * np.eye(M * D), big.T @ trajs.reshape(3, -1).T).T
    np.testing.assert_allclose(w, ref, rtol=1e-10, atol=1e-12)
    assert not np.allclose(w, w0)  # the ridge actually does something


def test_fit_weights_batch_shapes():
    b = promp.rbf_basis(25, 5, n_dims=2)
    x = np.random.default_rng(2).standard_normal((2, 3, 25, 2)).astype(np.float32)
    w = promp.fit_weights(b, x)
    assert w.shape == (2, 3, 10)
    np.testing.assert_allclose(w[1, 2], promp.fit_weights(b, x[1, 2]), rtol=1e-5, atol=1e-5)


def test_fit_weights_rejects_bad_input():
    b = promp.rbf_basis(25, 5, n_dims=2)
    with pytest.raises(ValueError, match="trajectories"):
        promp.fit_weights(b, np.zeros((24, 2)))
    with pytest.raises(ValueError, match="trajectories"):
        promp.fit_weights(b, np.zeros((25, 3)))
    with pytest.raises(ValueError, match="trailing axis"):
        promp.fit_weights(promp.rbf_basis(25, 5), np.zeros(25))
    with pytest.raises(ValueError, match="ridge"):
        promp.fit_weights(b, np.zeros((25, 2)), ridge=-1.0)
    with pytest.raises(ValueError, match="singular"):
        promp.fit_weights(promp.rbf_basis(4, 6), np.zeros((4, 1)))
    # ... but a ridge makes T < M solvable.
    assert np.all(np.isfinite(promp.fit_weights(promp.rbf_basis(4, 6), np.ones((4, 1)), 1e-3)))


@pytest.mark.parametrize("normalize", [False, True])
def test_reconstruction_of_span_is_exact(normalize):
    rng = np.random.default_rng(3)
    T, M, D = 80, 20, 2
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D, normalize=normalize)
        w_true = rng.standard_normal((5, M * D))
        # Reference trajectory from the explicit block matrix (time-major flattening).
        big = np.kron(ref_phi(T, M, normalize), np.eye(D))
        trajs = (w_true @ big.T).reshape(5, T, D)
        np.testing.assert_allclose(promp.reconstruct(b, w_true), trajs, rtol=1e-12, atol=1e-12)
        w_fit = promp.fit_weights(b, trajs)
        np.testing.assert_allclose(w_fit, w_true, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(promp.reconstruct(b, w_fit), trajs, atol=1e-10)


def test_reconstruct_rejects_bad_weights():
    b = promp.rbf_basis(25, 5, n_dims=2)
    with pytest.raises(ValueError, match="weights"):
        promp.reconstruct(b, np.zeros(9))


@settings(max_examples=30, deadline=None)
@given(
    shape=st.sampled_from([(12, 3, 1), (20, 5, 2), (33, 8, 3)]),
    data=st.data(),
)
def test_property_weights_round_trip(shape, data):
    T, M, D = shape
    w = data.draw(
        hnp.arrays(
            np.float64,
            (M * D,),
            elements=st.floats(-100, 100, allow_nan=False, allow_infinity=False),
        )
    )
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        traj = promp.reconstruct(b, w)
        assert traj.shape == (T, D)
        np.testing.assert_allclose(promp.fit_weights(b, traj), w, rtol=1e-7, atol=1e-7)


# ------------------------------------------------------------------------------------------
# Alignment
# ------------------------------------------------------------------------------------------


def test_align_matches_np_interp():
    rng = np.random.default_rng(4)
    demos = [rng.standard_normal((n, 2)) for n in (5, 17, 40)]
    out = promp.align_trajectories(demos, 11)
    assert out.shape == (3, 11, 2)
    assert out.dtype == np.float64
    phase = np.linspace(0, 1, 11)
    for i, a in enumerate(demos):
        src = np.arange(len(a)) / (len(a) - 1)
        for d in range(2):
            np.testing.assert_allclose(out[i, :, d], np.interp(phase, src, a[:, d]), rtol=1e-14)
        np.testing.assert_array_equal(out[i, 0], a[0])
        np.testing.assert_allclose(out[i, -1], a[-1], rtol=1e-14)


def test_align_1d_inputs_and_identity():
    a = np.linspace(-1.0, 2.0, 9)
    out = promp.align_trajectories([a, a[:, None]], 9)
    assert out.shape == (2, 9, 1)
    np.testing.assert_allclose(out[0, :, 0], a, rtol=1e-14)
    np.testing.assert_allclose(out[1], out[0])
    # A linear ramp stays a linear ramp at any resolution.
    np.testing.assert_allclose(
        promp.align_trajectories([a], 31)[0, :, 0], np.linspace(-1, 2, 31), atol=1e-14
    )


def test_align_errors():
    good = np.zeros((5, 2))
    bad = np.zeros((6, 2))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"demonstration 1 .*non-finite.*step 3, dimension 1"):
        promp.align_trajectories([good, bad], 10)
    inf = good.copy()
    inf[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"demonstration 2 .*non-finite"):
        promp.align_trajectories([good, good, inf], 10)
    with pytest.raises(ValueError, match="demonstration 1 has 1 time step"):
        promp.align_trajectories([good, np.zeros((1, 2))], 10)
    with pytest.raises(ValueError, match=r"demonstration 2 has D = 3 .* demonstration 0 has D = 2"):
        promp.align_trajectories([good, good, np.zeros((5, 3))], 10)
    with pytest.raises(ValueError, match="demonstration 0 must be"):
        promp.align_trajectories([np.zeros((3, 2, 1))], 10)
    with pytest.raises(ValueError, match="demonstration 1 is not a numeric"):
        promp.align_trajectories([good, ["a", "b"]], 10)
    with pytest.raises(ValueError, match="empty"):
        promp.align_trajectories([], 10)
    with pytest.raises(ValueError, match="n_steps"):
        promp.align_trajectories([good], 1)


# ------------------------------------------------------------------------------------------
# Via-point conditioning
# ------------------------------------------------------------------------------------------


def _gaussian_problem(seed: int, T=40, M=8, D=2, V=3):
    rng = np.random.default_rng(seed)
    mu = rng.standard_normal(M * D)
    sigma = random_spd(rng, M * D)
    times = np.sort(rng.choice(T, size=V, replace=False)).astype(np.int32)
    pos = rng.standard_normal((V, D))
    noise = rng.uniform(0.01, 0.2, size=(V, D))
    return mu, sigma, times, pos, noise


@pytest.mark.parametrize("scalar_noise", [False, True])
def test_condition_gaussian_matches_joint_gaussian(scalar_noise):
    T, M, D, V = 40, 8, 2, 3
    mu, sigma, times, pos, noise = _gaussian_problem(5, T, M, D, V)
    if scalar_noise:
        noise = 0.05
    A = ref_observed_rows(T, M, D, times)
    r = np.broadcast_to(noise, (V, D)).reshape(-1)
    ref_mean, ref_cov = ref_condition(mu, sigma, A, pos.reshape(-1), r)
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        mean, cov = promp.condition_gaussian(b, mu, sigma, times, pos, noise)
        mean, cov = np.asarray(mean), np.asarray(cov)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-9, atol=1e-10)
    np.testing.assert_array_equal(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # Conditioning shrinks the variance at the via-points.
    assert np.all(np.diag(A @ cov @ A.T) < np.diag(A @ sigma @ A.T))


def test_condition_gaussian_passes_through_via_point_as_noise_vanishes():
    T, M, D = 50, 10, 2
    mu, sigma, _, _, _ = _gaussian_problem(6, T, M, D)
    times = np.array([0, 21, 49])
    target = np.array([[1.0, -2.0], [0.5, 3.0], [-1.0, 0.0]])
    errs = []
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        for noise in (1e-2, 1e-5, 1e-10):
            mean, cov = promp.condition_gaussian(b, mu, sigma, times, target, noise)
            traj = np.asarray(promp.reconstruct(b, mean))
            errs.append(np.abs(traj[times] - target).max())
            A = ref_observed_rows(T, M, D, times)
            var_at_vp = np.diag(A @ np.asarray(cov) @ A.T)
        mean0, _ = promp.condition_gaussian(b, mu, sigma, times, target, 0.0)
        traj0 = np.asarray(promp.reconstruct(b, mean0))
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-7
    assert var_at_vp.max() < 1e-8
    np.testing.assert_allclose(traj0[times], target, atol=1e-8)


def test_condition_gaussian_validation():
    b = promp.rbf_basis(20, 4, n_dims=2)
    mu, sigma = np.zeros(8), np.eye(8)
    pos = np.zeros((2, 2))
    with pytest.raises(ValueError, match="mean_w"):
        promp.condition_gaussian(b, np.zeros(7), sigma, [1, 2], pos, 0.1)
    with pytest.raises(ValueError, match="cov_w"):
        promp.condition_gaussian(b, mu, np.eye(7), [1, 2], pos, 0.1)
    with pytest.raises(ValueError, match="integer"):
        promp.condition_gaussian(b, mu, sigma, np.array([1.0, 2.0]), pos, 0.1)
    with pytest.raises(ValueError, match=r"times must lie in \[0, 19\]"):
        promp.condition_gaussian(b, mu, sigma, [1, 20], pos, 0.1)
    with pytest.raises(ValueError, match="positions"):
        promp.condition_gaussian(b, mu, sigma, [1, 2], np.zeros((2, 3)), 0.1)
    with pytest.raises(ValueError, match="noise"):
        promp.condition_gaussian(b, mu, sigma, [1, 2], pos, np.ones(2))
    with pytest.raises(ValueError, match="noise"):
        promp.condition_gaussian(b, mu, sigma, [1, 2], pos, -0.1)
    with pytest.raises(ValueError, match="empty"):
        promp.condition_gaussian(b, mu, sigma, np.zeros(0, int), np.zeros((0, 2)), 0.1)


def test_condition_mixture_matches_scipy():
    T, M, D, V, K = 30, 6, 2, 2, 3
    rng = np.random.default_rng(7)
    pi = np.array([0.2, 0.5, 0.3])
    means = 0.5 * rng.standard_normal((K, M * D))
    covs = np.stack([random_spd(rng, M * D) for _ in range(K)])
    times = np.array([4, 25])
    pos = rng.standard_normal((V, D))
    noise = rng.uniform(0.05, 0.1, size=(V, D))
    A = ref_observed_rows(T, M, D, times)
    y, r = pos.reshape(-1), noise.reshape(-1)
    loglik = np.array(
        [
            scipy.stats.multivariate_normal(A @ means[k], A @ covs[k] @ A.T + np.diag(r)).logpdf(y)
            for k in range(K)
        ]
    )
    ref_w = pi * np.exp(loglik - loglik.max())
    ref_w /= ref_w.sum()
    with jax.enable_x64(True):
        b = promp.rbf_basis(T, M, n_dims=D)
        w2, m2, c2 = promp.condition_mixture(b, pi, means, covs, times, pos, noise)
        # Unnormalised input weights give the same answer.
        w3, _, _ = promp.condition_mixture(b, 10 * pi, means, covs, times, pos, noise)
        w2, m2, c2, w3 = (np.asarray(a) for a in (w2, m2, c2, w3))
    assert w2.dtype == np.float64
    assert w2.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(w2, ref_w, rtol=1e-9)
    np.testing.assert_allclose(w3, ref_w, rtol=1e-9)
    assert not np.allclose(ref_w, pi)  # the reweighting is non-trivial
    for k in range(K):
        rm, rc = ref_condition(means[k], covs[k], A, y, r)
        np.testing.assert_allclose(m2[k], rm, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(c2[k], rc, rtol=1e-9, atol=1e-10)


def test_condition_mixture_far_via_point_and_zero_weight():
    # A via-point far from every component must not underflow to NaN (log-space weights),
    # and a component of zero weight stays at zero.
    T, M = 20, 4
    means = np.stack([np.zeros(M), np.full(M, 3.0), np.full(M, -3.0)])
    covs = np.stack([0.01 * np.eye(M)] * 3)
    b = promp.rbf_basis(T, M)
    w, _, _ = promp.condition_mixture(
        b, np.array([0.5, 0.0, 0.5]), means, covs, [10], [[1e3]], 1e-4
    )
    w = np.asarray(w)
    assert np.all(np.isfinite(w))
    assert w[1] == 0.0
    assert w[0] == pytest.approx(1.0, abs=1e-6)  # the closer (mean 0 > mean -3) component wins


def test_condition_mixture_validation():
    b = promp.rbf_basis(20, 4)
    means, covs = np.zeros((2, 4)), np.stack([np.eye(4)] * 2)
    with pytest.raises(ValueError, match="weights"):
        promp.condition_mixture(b, np.ones(3), means, covs, [1], [[0.0]], 0.1)
    with pytest.raises(ValueError, match="weights"):
        promp.condition_mixture(b, np.zeros(2), means, covs, [1], [[0.0]], 0.1)
    with pytest.raises(ValueError, match="covs"):
        promp.condition_mixture(b, np.ones(2), means, covs[:1], [1], [[0.0]], 0.1)
    with pytest.raises(ValueError, match="means"):
        promp.condition_mixture(b, np.ones(2), np.zeros(4), covs, [1], [[0.0]], 0.1)


# ------------------------------------------------------------------------------------------
# float32, jit and vmap
# ------------------------------------------------------------------------------------------


def test_float32_pipeline_is_finite_and_accurate():
    T, M, D = 600, 20, 2  # the paper's 1-D experiment length, default basis
    rng = np.random.default_rng(8)
    t = np.linspace(0, 1, T)
    demos = [np.stack([np.sin(3 * t + k), np.cos(2 * t) * k], axis=1) for k in range(4)]
    trajs = promp.align_trajectories(demos, T)
    b = promp.rbf_basis(T, M, n_dims=D)
    w = promp.fit_weights(b, trajs)
    assert w.dtype == jnp.float32
    rec = np.asarray(promp.reconstruct(b, w))
    assert np.all(np.isfinite(rec))
    # float32 matches the float64 least-squares projection (the basis itself cannot represent
    # these demos exactly: the projection error is ~0.1, so compare projections, not demos).
    big = ref_block(T, M, D)
    ref_w, *_ = np.linalg.lstsq(big, trajs.reshape(4, -1).T, rcond=None)
    ref_rec = (big @ ref_w).T.reshape(4, T, D)
    assert np.abs(rec - ref_rec).max() < 1e-4
    mu = np.asarray(w).mean(0)
    cov = np.cov(np.asarray(w).T) + 1e-2 * np.eye(M * D) + 0.1 * random_spd(rng, M * D)
    mean_c, cov_c = promp.condition_gaussian(b, mu, cov, [0, 300], [[0.0, 1.0], [0.5, 0.5]], 1e-4)
    assert mean_c.dtype == jnp.float32 and cov_c.dtype == jnp.float32
    assert np.all(np.isfinite(mean_c)) and np.all(np.isfinite(cov_c))
    wk, mk, ck = promp.condition_mixture(
        b, np.ones(2), np.stack([mu, mu + 0.1]), np.stack([cov, cov]), [300], [[0.5, 0.5]], 1e-4
    )
    assert np.all(np.isfinite(wk)) and np.all(np.isfinite(mk)) and np.all(np.isfinite(ck))


def test_jit_vmap_matches_loop():
    T, M, D = 40, 8, 2
    mu, sigma, _, _, _ = _gaussian_problem(9, T, M, D)
    rng = np.random.default_rng(9)
    B = 4
    times = rng.integers(0, T, size=(B, 2)).astype(np.int32)
    pos = rng.standard_normal((B, 2, D)).astype(np.float32)
    trajs = rng.standard_normal((B, T, D)).astype(np.float32)
    b = promp.rbf_basis(T, M, n_dims=D)

    cond = jax.jit(jax.vmap(promp.condition_gaussian, in_axes=(None, None, None, 0, 0, None)))
    means, covs = cond(b, mu, sigma, times, pos, 0.01)
    fit = jax.jit(jax.vmap(promp.fit_weights, in_axes=(None, 0, None)))
    ws = fit(b, trajs, 0.1)
    for i in range(B):
        m_i, c_i = promp.condition_gaussian(b, mu, sigma, times[i], pos[i], 0.01)
        np.testing.assert_allclose(means[i], m_i, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(covs[i], c_i, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(ws[i], promp.fit_weights(b, trajs[i], 0.1), rtol=1e-4, atol=1e-5)

    # The basis is a pytree whose n_dims stays static under jit.
    rec = jax.jit(promp.reconstruct)(b, ws)
    np.testing.assert_allclose(rec, promp.reconstruct(b, ws), rtol=1e-5, atol=1e-6)
    assert len(jax.tree_util.tree_leaves(b)) == 5
