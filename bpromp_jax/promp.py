"""Probabilistic movement primitives (ProMPs): basis, weights, alignment, conditioning.

Pure-functional JAX implementation of Sec. III-A of Kulak et al., "Active Learning of Bayesian
Probabilistic Movement Primitives" (RA-L 2021), with the basis of Sec. V / docs/method.md, Sec. 1
and the standard ProMP via-point conditioning of Paraschos et al. (NeurIPS 2013).

Conventions (used throughout the package)
------------------------------------------
* ``T`` time steps, ``M`` basis functions, ``D`` trajectory dimensions (degrees of freedom).
* A trajectory is an array ``(T, D)``; batches are ``(..., T, D)`` (usually ``(N, T, D)``).
* **Time-major flattening.** A flattened trajectory is ``tau[t * D + d] = traj[t, d]``, i.e.
  ``traj.reshape(T * D)`` (C order). The weight vector is ``w[m * D + d] = W[m, d]``, i.e.
  ``W.reshape(M * D)`` for the ``(M, D)`` weight matrix ``W``. With these orderings the block
  basis of Eq. 1 is exactly ``Phi = kron(Phi_1d, I_D)`` and ``tau = Phi @ w`` is
  ``(Phi_1d @ W).reshape(T * D)``.
* Time points are integer time-step indices ``0 .. T-1`` (not phases).
* Nothing here enables float64. Results take the floating dtype of their inputs (float32 by
  default; float64 inside ``with jax.enable_x64(True):`` when the inputs are float64).

All array functions are jit- and vmap-compatible. Shape checks run at trace time; checks on
*values* (finite, in range, non-negative) run only when the value is concrete (not traced).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_factor, cho_solve, solve_triangular
from jax.scipy.special import logsumexp

from bpromp_jax.validation import check_int

__all__ = [
    "RBFBasis",
    "align_trajectories",
    "block_basis",
    "condition_gaussian",
    "condition_mixture",
    "fit_weights",
    "rbf_basis",
    "reconstruct",
]

ArrayLike = jax.typing.ArrayLike

_LOG_2PI = float(np.log(2.0 * np.pi))


class RBFBasis(NamedTuple):
    """Gaussian RBF basis of a ProMP (an immutable pytree; every field is an array leaf).

    Fields
    ------
    phi_1d : (T, M) float
        ``phi_1d[t, m] = phi_m(t)``, the 1-D basis matrix ``Phi^{1d}`` of Eq. 1 (already
        normalised when ``normalized`` is true).
    centres : (M,) float
        Centres ``c_m`` in time steps.
    width : () float
        ``h``, the RBF *variance* in time steps squared.
    dims : (D,) int32
        ``arange(D)``. Only its *shape* matters: it carries ``n_dims`` statically through
        ``jit``/``vmap`` (a Python int field would be traced as a leaf).
    normalized : () bool
        Whether rows of ``phi_1d`` were divided by their sum (informational only).
    """

    phi_1d: jax.Array
    centres: jax.Array
    width: jax.Array
    dims: jax.Array
    normalized: jax.Array

    @property
    def n_steps(self) -> int:
        """T, the number of time steps (static)."""
        return self.phi_1d.shape[-2]

    @property
    def n_basis(self) -> int:
        """M, the number of basis functions (static)."""
        return self.phi_1d.shape[-1]

    @property
    def n_dims(self) -> int:
        """D, the trajectory dimension (static)."""
        return self.dims.shape[-1]

    @property
    def n_weights(self) -> int:
        """M * D, the length of a weight vector (static)."""
        return self.n_basis * self.n_dims


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def _concrete(x: ArrayLike) -> np.ndarray | None:
    """Return ``x`` as a NumPy array when it is concrete, ``None`` when it is traced."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _check_basis(basis: RBFBasis) -> None:
    if not isinstance(basis, RBFBasis):
        raise ValueError(f"basis must be an RBFBasis, got {type(basis).__name__}")
    if jnp.ndim(basis.phi_1d) != 2 or jnp.ndim(basis.dims) != 1:
        raise ValueError(
            "basis.phi_1d must be (T, M) and basis.dims (D,); got shapes "
            f"{jnp.shape(basis.phi_1d)} and {jnp.shape(basis.dims)} (a batched basis must be "
            "used under vmap)"
        )


def _float_dtype(*arrays: ArrayLike) -> jnp.dtype:
    """Floating result dtype of ``arrays`` (ints promote to the default float)."""
    return jnp.result_type(*arrays, float)


def _check_via_points(
    basis: RBFBasis, times: ArrayLike, positions: ArrayLike, noise: ArrayLike
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Validate via-points; return ``times (V,)``, ``positions (V, D)``, ``noise (V, D)``."""
    T, D = basis.n_steps, basis.n_dims
    times = jnp.asarray(times)
    positions = jnp.asarray(positions)
    noise = jnp.asarray(noise)
    if times.ndim != 1:
        raise ValueError(f"times must be a 1-D array (V,) of time indices, got shape {times.shape}")
    if not jnp.issubdtype(times.dtype, jnp.integer):
        raise ValueError(f"times must hold integer time-step indices, got dtype {times.dtype}")
    V = times.shape[0]
    if V == 0:
        raise ValueError("at least one via-point is required (times is empty)")
    if positions.shape != (V, D):
        raise ValueError(
            f"positions must have shape (V, D) = ({V}, {D}) to match times and the basis, "
            f"got {positions.shape}"
        )
    if noise.shape not in ((), (V, D)):
        raise ValueError(
            f"noise must be a scalar or have shape (V, D) = ({V}, {D}), got {noise.shape}"
        )
    t_np = _concrete(times)
    if t_np is not None and (t_np.min() < 0 or t_np.max() >= T):
        raise ValueError(
            f"times must lie in [0, {T - 1}] (time-step indices), got min {t_np.min()} "
            f"and max {t_np.max()}"
        )
    p_np = _concrete(positions)
    if p_np is not None and not np.all(np.isfinite(p_np)):
        raise ValueError("positions must be finite")
    n_np = _concrete(noise)
    if n_np is not None and not (np.all(np.isfinite(n_np)) and np.all(n_np >= 0)):
        raise ValueError("noise variances must be finite and >= 0")
    return times, positions, jnp.broadcast_to(noise, (V, D))


# --------------------------------------------------------------------------------------------
# Basis
# --------------------------------------------------------------------------------------------


def rbf_basis(
    n_steps: int,
    n_basis: int = 20,
    n_dims: int = 1,
    normalize: bool = False,
    dtype: jnp.dtype | None = None,
) -> RBFBasis:
    """Gaussian RBF basis of Sec. V (docs/method.md, Sec. 1).

    ``M = n_basis`` centres evenly spread over the time steps, ``c = linspace(0, T - 1, M)``;
    width ``h = ((T - 1) / M)^2``, a *variance* in time steps squared;
    ``phi_m(t) = exp(-(t - c_m)^2 / (2 h))`` for ``t = 0 .. T - 1``.

    **Default: unnormalised features** (``normalize=False``); the paper does not say, and the
    resulting Gram matrix is well conditioned (condition number ~3e3 for M = 20, any T), so no
    normalisation or jitter is needed. With ``normalize=True`` each row is divided by its sum
    (``sum_m phi_m(t) = 1``).

    Args:
        n_steps: T >= 2 (static).
        n_basis: M >= 1 (static). Defaults to the paper's 20.
        n_dims: D >= 1 (static).
        normalize: divide each row of ``phi_1d`` by its sum.
        dtype: floating dtype of the arrays; default the JAX default float (float32 unless
            x64 is enabled). Values are computed in float64 NumPy, then cast.

    Returns:
        RBFBasis with ``phi_1d`` (T, M), ``centres`` (M,), ``width`` (), ``dims`` (D,).
    """
    T = check_int("n_steps", n_steps, 2)
    M = check_int("n_basis", n_basis, 1)
    D = check_int("n_dims", n_dims, 1)
    dtype = jnp.result_type(float) if dtype is None else jnp.dtype(dtype)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"dtype must be a floating dtype, got {dtype}")
    t = np.arange(T, dtype=np.float64)
    centres = np.linspace(0.0, T - 1.0, M)
    width = ((T - 1.0) / M) ** 2  # h, a variance (Sec. V)
    phi = np.exp(-((t[:, None] - centres[None, :]) ** 2) / (2.0 * width))  # (T, M)
    if normalize:
        phi = phi / phi.sum(axis=1, keepdims=True)
    return RBFBasis(
        phi_1d=jnp.asarray(phi, dtype=dtype),
        centres=jnp.asarray(centres, dtype=dtype),
        width=jnp.asarray(width, dtype=dtype),
        dims=jnp.arange(D, dtype=jnp.int32),
        normalized=jnp.asarray(bool(normalize)),
    )


def block_basis(basis: RBFBasis) -> jax.Array:
    """Block basis matrix ``Phi = Phi_1d kron I_D`` of Eq. 1.

    Rows are time-major (``row = t * D + d``), columns weight-major (``col = m * D + d``), so
    ``block_basis(b) @ w == reconstruct(b, w).reshape(T * D)``.

    Returns:
        (T * D, M * D) array. Built explicitly: prefer :func:`reconstruct`/:func:`fit_weights`,
        which exploit the Kronecker structure, for large T.
    """
    _check_basis(basis)
    phi = basis.phi_1d
    return jnp.kron(phi, jnp.eye(basis.n_dims, dtype=phi.dtype))  # Eq. 1


# --------------------------------------------------------------------------------------------
# Weights
# --------------------------------------------------------------------------------------------


def fit_weights(basis: RBFBasis, trajectories: ArrayLike, ridge: ArrayLike = 0.0) -> jax.Array:
    """Least-squares ProMP weights (Eq. 2), optionally ridge-regularised.

    ``w = (Phi^T Phi + ridge I)^{-1} Phi^T tau``. With ``Phi = Phi_1d kron I_D``,
    ``Phi^T Phi + ridge I = (G + ridge I_M) kron I_D`` with the M x M Gram matrix
    ``G = Phi_1d^T Phi_1d``, so ``W = (G + ridge I_M)^{-1} Phi_1d^T traj`` (M, D), solved by a
    Cholesky factorisation of the M x M matrix only; the big matrix is never built.

    No jitter is added by default (``ridge=0.0`` is Eq. 2 exactly): the default basis' Gram
    matrix is well conditioned. It is singular when ``T < M``; then pass ``ridge > 0``.

    Args:
        basis: RBFBasis with T steps, M basis functions, D dims.
        trajectories: (..., T, D), e.g. (N, T, D) or a single (T, D).
        ridge: scalar >= 0, Tikhonov regulariser added to the Gram matrix' diagonal.

    Returns:
        (..., M * D) weights, flattened as ``w[m * D + d]``.
    """
    _check_basis(basis)
    T, M, D = basis.n_steps, basis.n_basis, basis.n_dims
    tau = jnp.asarray(trajectories)
    if tau.ndim < 2 or tau.shape[-2:] != (T, D):
        raise ValueError(
            f"trajectories must have shape (..., T, D) = (..., {T}, {D}), got {tau.shape}"
            + (" (add a trailing axis for D = 1)" if tau.shape == (T,) else "")
        )
    ridge = jnp.asarray(ridge)
    if ridge.ndim != 0:
        raise ValueError(f"ridge must be a scalar, got shape {ridge.shape}")
    r_np = _concrete(ridge)
    if r_np is not None:
        if not (np.isfinite(r_np) and r_np >= 0):
            raise ValueError(f"ridge must be finite and >= 0, got {r_np}")
        if r_np == 0 and T < M:
            raise ValueError(
                f"the Gram matrix is singular with fewer time steps ({T}) than basis "
                f"functions ({M}); pass ridge > 0"
            )
    dtype = _float_dtype(tau, basis.phi_1d)
    return _solve_weights(basis.phi_1d.astype(dtype), tau.astype(dtype), ridge.astype(dtype))


@jax.jit
def _solve_weights(phi: jax.Array, tau: jax.Array, ridge: jax.Array) -> jax.Array:
    """Eq. 2 via the Kronecker structure: phi (T, M), tau (..., T, D) -> (..., M * D)."""
    M, D = phi.shape[1], tau.shape[-1]
    batch = tau.shape[:-2]
    dtype = phi.dtype
    gram = phi.T @ phi + ridge * jnp.eye(M, dtype=dtype)  # Phi^T Phi (+ ridge I)
    chol = cho_factor(gram, lower=True)
    rhs = jnp.einsum("tm,...td->...md", phi, tau)  # Phi^T tau, as (..., M, D)
    rhs = jnp.moveaxis(rhs, -2, 0).reshape(M, -1)  # (M, prod(batch) * D)
    w = cho_solve(chol, rhs)  # Eq. 2
    w = jnp.moveaxis(w.reshape((M, *batch, D)), 0, -2)  # (..., M, D)
    return w.reshape((*batch, M * D))


def reconstruct(basis: RBFBasis, weights: ArrayLike) -> jax.Array:
    """Trajectories from weights, ``tau = Phi w`` (Eq. 1 without noise).

    Args:
        basis: RBFBasis with T steps, M basis functions, D dims.
        weights: (..., M * D), flattened as ``w[m * D + d]``.

    Returns:
        (..., T, D) trajectories.
    """
    _check_basis(basis)
    M, D = basis.n_basis, basis.n_dims
    w = jnp.asarray(weights)
    if w.ndim < 1 or w.shape[-1] != M * D:
        raise ValueError(f"weights must have shape (..., M * D) = (..., {M * D}), got {w.shape}")
    dtype = _float_dtype(w, basis.phi_1d)
    W = w.astype(dtype).reshape((*w.shape[:-1], M, D))
    return jnp.einsum("tm,...md->...td", basis.phi_1d.astype(dtype), W)  # Eq. 1


# --------------------------------------------------------------------------------------------
# Alignment
# --------------------------------------------------------------------------------------------


def align_trajectories(trajectories: Sequence[ArrayLike], n_steps: int) -> np.ndarray:
    """Align demonstrations of different lengths by linear interpolation (Sec. V-A).

    Demonstration ``i`` with ``T_i`` samples is given phases ``j / (T_i - 1)``,
    ``j = 0 .. T_i - 1``, and interpolated (``np.interp``, per dimension) at ``n_steps``
    evenly spaced phases ``linspace(0, 1, n_steps)``; first and last samples are kept.

    Args:
        trajectories: sequence of N arrays, each (T_i, D) or (T_i,) (treated as D = 1).
        n_steps: T >= 2, the common length.

    Returns:
        (N, T, D) float64 NumPy array (NumPy so that float64 survives without x64; pass it to
        :func:`fit_weights`, which casts it to the basis' dtype).

    Raises:
        ValueError: empty input; a demonstration not 1-D/2-D, non-numeric, with a non-finite
            value, fewer than 2 steps, or a D differing from demonstration 0 (the message names
            the index of the offending demonstration).
    """
    T = check_int("n_steps", n_steps, 2)
    if isinstance(trajectories, np.ndarray | jax.Array) and np.ndim(trajectories) < 2:
        raise ValueError("trajectories must be a sequence of (T_i, D) or (T_i,) arrays")
    demos = list(trajectories)
    if not demos:
        raise ValueError("trajectories is empty: at least one demonstration is required")
    arrays: list[np.ndarray] = []
    for i, demo in enumerate(demos):
        try:
            a = np.asarray(demo, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(f"demonstration {i} is not a numeric array: {err}") from err
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2:
            raise ValueError(
                f"demonstration {i} must be (T_i, D) or (T_i,), got shape {np.shape(demo)}"
            )
        if a.shape[0] < 2:
            raise ValueError(f"demonstration {i} has {a.shape[0]} time step(s); at least 2 needed")
        if a.shape[1] < 1:
            raise ValueError(f"demonstration {i} has D = 0 dimensions")
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(
                f"demonstration {i} has a non-finite value (NaN or inf) at step {bad[0]}, "
                f"dimension {bad[1]}"
            )
        if arrays and a.shape[1] != arrays[0].shape[1]:
            raise ValueError(
                f"demonstration {i} has D = {a.shape[1]} dimensions but demonstration 0 has "
                f"D = {arrays[0].shape[1]}"
            )
        arrays.append(a)
    target = np.linspace(0.0, 1.0, T)
    out = np.empty((len(arrays), T, arrays[0].shape[1]), dtype=np.float64)
    for i, a in enumerate(arrays):
        src = np.linspace(0.0, 1.0, a.shape[0])
        for d in range(a.shape[1]):
            out[i, :, d] = np.interp(target, src, a[:, d])
    return out


# --------------------------------------------------------------------------------------------
# Via-point conditioning
# --------------------------------------------------------------------------------------------


def _observation_matrix(phi: jax.Array, times: jax.Array, n_dims: int) -> jax.Array:
    """Rows of ``Phi`` observed at ``times``: ``Phi_1d[times] kron I_D``, (V * D, M * D)."""
    return jnp.kron(phi[times], jnp.eye(n_dims, dtype=phi.dtype))  # rows (v, d), time-major


def _condition(
    H: jax.Array, y: jax.Array, r: jax.Array, mean: jax.Array, cov: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Condition ``N(mean, cov)`` on ``y = H w + eps``, ``eps ~ N(0, diag(r))``.

    Returns the posterior mean (MD,), covariance (MD, MD) and ``log N(y; H mean, S)``.
    """
    hs = H @ cov  # H Sigma, (VD, MD)
    innov_cov = hs @ H.T + jnp.diag(r)  # S = H Sigma H^T + R
    innov_cov = 0.5 * (innov_cov + innov_cov.T)
    chol, _ = cho_factor(innov_cov, lower=True)
    resid = y - H @ mean  # innovation y - H mu
    # Whitened Cholesky solve of S: K = Sigma H^T S^{-1} = (L^{-1} H Sigma)^T L^{-1}.
    a = solve_triangular(chol, hs, lower=True)  # L^{-1} H Sigma
    z = solve_triangular(chol, resid, lower=True)  # L^{-1} (y - H mu)
    mean_post = mean + a.T @ z  # mu + K (y - H mu)
    cov_post = cov - a.T @ a  # Sigma - K H Sigma
    cov_post = 0.5 * (cov_post + cov_post.T)
    log_det = 2.0 * jnp.sum(jnp.log(jnp.diag(chol)))
    loglik = -0.5 * (y.shape[0] * _LOG_2PI + log_det + z @ z)  # log N(y; H mu, S)
    return mean_post, cov_post, loglik


def condition_gaussian(
    basis: RBFBasis,
    mean_w: ArrayLike,
    cov_w: ArrayLike,
    times: ArrayLike,
    positions: ArrayLike,
    noise: ArrayLike = 1e-6,
) -> tuple[jax.Array, jax.Array]:
    """Condition a Gaussian weight distribution on via-points (Paraschos et al. 2013).

    Observations ``y_v = Phi_1d[t_v] kron I_D  w + eps_v`` with ``eps_v ~ N(0, diag(noise_v))``.
    With the observed rows ``H`` of ``Phi`` (time-major) and ``S = H Sigma H^T + R``:
    ``mu' = mu + Sigma H^T S^{-1} (y - H mu)`` and ``Sigma' = Sigma - Sigma H^T S^{-1} H Sigma``
    (Cholesky of S; the result is symmetrised). ``noise = 0`` is allowed while ``H Sigma H^T``
    is positive definite.

    Args:
        basis: RBFBasis with T steps, M basis functions, D dims.
        mean_w: (M * D,) prior mean of the weights.
        cov_w: (M * D, M * D) prior covariance of the weights.
        times: (V,) integer time-step indices in [0, T - 1] (repeats allowed).
        positions: (V, D) desired positions at those times.
        noise: observation noise *variance*, a scalar or (V, D); default 1e-6 (a near-exact
            via-point). Repeated times need ``noise > 0``.

    Returns:
        ``(mean_w', cov_w')`` of shapes (M * D,) and (M * D, M * D).
    """
    args = _prepare_conditioning(basis, mean_w, cov_w, times, positions, noise, 0)
    return _condition_gaussian_core(*args)


@jax.jit
def _condition_gaussian_core(
    phi: jax.Array, times: jax.Array, y: jax.Array, r: jax.Array, mean: jax.Array, cov: jax.Array
) -> tuple[jax.Array, jax.Array]:
    H = _observation_matrix(phi, times, r.shape[-1])
    mean_post, cov_post, _ = _condition(H, y.reshape(-1), r.reshape(-1), mean, cov)
    return mean_post, cov_post


def condition_mixture(
    basis: RBFBasis,
    weights: ArrayLike,
    means: ArrayLike,
    covs: ArrayLike,
    times: ArrayLike,
    positions: ArrayLike,
    noise: ArrayLike = 1e-6,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Condition a Gaussian mixture over weights on via-points.

    Every component is conditioned as in :func:`condition_gaussian`; the mixture weights
    become ``pi_k' ∝ pi_k N(y; H mu_k, H Sigma_k H^T + R)`` (the marginal likelihood of the
    via-points), computed in log space and normalised with logsumexp. Components with
    ``pi_k = 0`` keep weight 0. At least one ``pi_k`` must be positive.

    Args:
        basis: RBFBasis with T steps, M basis functions, D dims.
        weights: (K,) non-negative mixture weights (need not sum to 1).
        means: (K, M * D) component means.
        covs: (K, M * D, M * D) component covariances.
        times: (V,) integer time-step indices in [0, T - 1].
        positions: (V, D) desired positions.
        noise: observation noise variance, a scalar or (V, D); default 1e-6.

    Returns:
        ``(weights', means', covs')`` of shapes (K,), (K, M * D), (K, M * D, M * D);
        ``weights'`` sums to 1.
    """
    phi, times, y, r, means_a, covs_a = _prepare_conditioning(
        basis, means, covs, times, positions, noise, 1
    )
    K = means_a.shape[0]
    pi = jnp.asarray(weights)
    if pi.shape != (K,):
        raise ValueError(f"weights must have shape (K,) = ({K},), got {pi.shape}")
    pi_np = _concrete(pi)
    if pi_np is not None and not (
        np.all(np.isfinite(pi_np)) and np.all(pi_np >= 0) and pi_np.sum() > 0
    ):
        raise ValueError("mixture weights must be finite, >= 0 and not all zero")
    return _condition_mixture_core(phi, times, y, r, pi.astype(means_a.dtype), means_a, covs_a)


@jax.jit
def _condition_mixture_core(
    phi: jax.Array,
    times: jax.Array,
    y: jax.Array,
    r: jax.Array,
    pi: jax.Array,
    means: jax.Array,
    covs: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    H = _observation_matrix(phi, times, r.shape[-1])
    cond = jax.vmap(_condition, in_axes=(None, None, None, 0, 0))
    means_post, covs_post, loglik = cond(H, y.reshape(-1), r.reshape(-1), means, covs)
    log_post = jnp.log(pi) + loglik  # log pi_k + log p_k(y)
    weights_post = jnp.exp(log_post - logsumexp(log_post))  # normalised reweighting
    return weights_post, means_post, covs_post


def _prepare_conditioning(
    basis: RBFBasis,
    mean: ArrayLike,
    cov: ArrayLike,
    times: ArrayLike,
    positions: ArrayLike,
    noise: ArrayLike,
    n_batch: int,
) -> tuple[jax.Array, ...]:
    """Validate and cast conditioning inputs; ``n_batch`` leading axes (0 or 1) on mean/cov.

    Returns ``(phi (T, M), times (V,), positions (V, D), noise (V, D), mean, cov)``.
    """
    _check_basis(basis)
    MD = basis.n_weights
    mean = jnp.asarray(mean)
    cov = jnp.asarray(cov)
    mname, cname = ("means", "covs") if n_batch else ("mean_w", "cov_w")
    lead = mean.shape[:n_batch] if mean.ndim == n_batch + 1 else None
    if lead is None or mean.shape[n_batch:] != (MD,):
        want = "(K, M * D)" if n_batch else "(M * D,)"
        raise ValueError(f"{mname} must have shape {want} with M * D = {MD}, got {mean.shape}")
    if cov.shape != (*lead, MD, MD):
        raise ValueError(
            f"{cname} must have shape {(*lead, MD, MD)} to match {mname}, got {cov.shape}"
        )
    times, positions, noise = _check_via_points(basis, times, positions, noise)
    dtype = _float_dtype(mean, cov, positions, noise, basis.phi_1d)
    return (
        basis.phi_1d.astype(dtype),
        times,
        positions.astype(dtype),  # (V, D); flattened time-major to match the rows of H
        noise.astype(dtype),  # (V, D)
        mean.astype(dtype),
        cov.astype(dtype),
    )
