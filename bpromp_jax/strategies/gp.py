"""GP: an adaptation of Maeda et al. (CoRL 2017) to external contexts (docs/method.md Sec. 9)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular

from bpromp_jax.strategies._base import (
    Array,
    _check_count,
    _check_n_context,
    _check_positive,
    _method_jit,
    _ScoreArgmax,
)

# ----------------------------------------------------------------------------------------------
# GP (Maeda et al. 2017, adapted to external contexts)
# ----------------------------------------------------------------------------------------------


class GPModel(NamedTuple):
    """A GP from contexts to weights fitted on padded demonstrations.

    Padding rows are decoupled: their kernel rows/columns are zero except a unit diagonal, and
    their targets are zero, so they change nothing (see :func:`gp_fit`).

    Attributes:
        contexts: (N_max, D_c) demonstrated contexts (padding zeroed).
        mask: (N_max,) bool, valid rows.
        chol: (N_max, N_max) lower Cholesky factor of the masked K + noise I.
        alpha: (N_max, D_w) (K + noise I)^{-1} (W - m) (zero on padding).
        mean: (D_w,) the prior mean m (zeros, or the demonstrations' mean).
    """

    contexts: Array
    mask: Array
    chol: Array
    alpha: Array
    mean: Array


def se_kernel(a: Array, b: Array, length_scale: float, signal_variance: float) -> Array:
    """k(a, b) = s^2 exp(-|a - b|^2 / (2 l^2)) for (A, D) x (B, D); (A, B)."""
    sq = jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)
    return signal_variance * jnp.exp(-0.5 * sq / length_scale**2)


def gp_fit(
    X: Array,
    n_demos: Array,
    n_context: int,
    length_scale: float,
    signal_variance: float,
    noise: float,
    prior_mean: str = "zero",
) -> GPModel:
    """GP regression of the weights on the contexts over the first ``n_demos`` rows of X.

    ``K_ij = k(c_i, c_j)`` on valid pairs, 0 on pairs involving padding, plus ``noise`` on the
    valid diagonal and 1 on the padded one: K is block-diagonal [[K_valid + noise I, 0], [0, I]],
    its Cholesky factor is [[chol(K_valid + noise I), 0], [0, I]] and the padded targets are 0, so
    the posterior equals the unpadded one. Solves are Cholesky solves.
    """
    n_max = X.shape[0]
    mask = jnp.arange(n_max) < n_demos
    X = jnp.where(mask[:, None], X, 0.0)
    c, w = X[:, :n_context], X[:, n_context:]
    if prior_mean == "data":
        mean = jnp.sum(w, axis=0) / jnp.sum(mask).astype(w.dtype)
    else:
        mean = jnp.zeros(w.shape[1], w.dtype)
    resid = jnp.where(mask[:, None], w - mean, 0.0)
    pair = mask[:, None] & mask[None, :]
    k = jnp.where(pair, se_kernel(c, c, length_scale, signal_variance), 0.0)
    k = k + jnp.diag(jnp.where(mask, jnp.asarray(noise, k.dtype), 1.0))
    chol = jnp.linalg.cholesky(k)
    alpha = cho_solve((chol, True), resid)
    return GPModel(c, mask, chol, alpha, mean)


def gp_predict(
    model: GPModel, contexts: Array, length_scale: float, signal_variance: float
) -> tuple[Array, Array]:
    """Posterior mean (M, D_w) and latent variance (M,) (shared by every output) at contexts.

    mean = m + k_*^T alpha; var = s^2 - k_*^T (K + noise I)^{-1} k_* (noise-free, like
    scikit-learn's ``alpha``), clipped at 0.
    """
    ks = se_kernel(contexts, model.contexts, length_scale, signal_variance)
    ks = jnp.where(model.mask[None, :], ks, 0.0)  # (M, N_max)
    mean = model.mean + ks @ model.alpha
    v = solve_triangular(model.chol, ks.T, lower=True)  # (N_max, M)
    var = jnp.maximum(signal_variance - jnp.sum(v**2, axis=0), 0.0)
    return mean, var


@dataclasses.dataclass(frozen=True)
class GP(_ScoreArgmax):
    """The GP baseline (Maeda et al., CoRL 2017, adapted to external contexts; paper Sec. V).

    A GP from contexts to the whole weight vector w, every output sharing the kernel
    k(c, c') = s^2 exp(-|c - c'|^2 / (2 l^2)) with l = ``length_scale`` = 1 and
    s^2 = ``signal_variance`` = 0.1^2 (the paper's values), observation noise variance
    ``noise`` = 1e-8 on the diagonal (a jitter: the demonstrations are interpolated), and prior
    mean ``prior_mean`` = "zero" (scikit-learn's GaussianProcessRegressor with
    ``normalize_y=False``) or "data" (the demonstrations' mean weight vector). The prior mean
    changes predictions only, never the variance nor the queries.

    The paper's GP maps contexts to trajectories; since reconstruction ``tau = Phi w`` is linear
    and every output shares one kernel, the GP on weights gives mean trajectories
    ``Phi E[w | c]`` identical to a GP on the reconstructed trajectories, and the trajectory
    variance is the same scalar function var(c) times a fixed matrix (Phi Phi^T here, I on raw
    trajectories): the argmax of the variance, the query, is the same.

    ``select`` picks the non-excluded candidate of largest predictive variance;
    ``select_in_box`` the best of ``n_box_samples`` = 2048 contexts drawn uniformly in the box.
    ``key`` is unused by ``fit`` and ``select``.
    """

    name: ClassVar[str] = "gp"
    n_context: int
    length_scale: float = 1.0
    signal_variance: float = 0.1**2
    noise: float = 1e-8
    prior_mean: str = "zero"
    n_box_samples: int = 2048

    def __post_init__(self):
        _check_n_context(self.n_context)
        _check_positive(
            length_scale=self.length_scale, signal_variance=self.signal_variance, noise=self.noise
        )
        if self.prior_mean not in ("zero", "data"):
            raise ValueError(f"prior_mean must be 'zero' or 'data', got {self.prior_mean!r}")
        _check_count(n_box_samples=self.n_box_samples)

    @_method_jit
    def _fit(self, key: Array, X: Array, n_demos: Array, covariance_prior: Array) -> GPModel:
        """GP on the first ``n_demos`` rows of ``X``; ``key`` and ``covariance_prior`` unused."""
        return gp_fit(
            X,
            n_demos,
            self.n_context,
            self.length_scale,
            self.signal_variance,
            self.noise,
            self.prior_mean,
        )

    def mean_and_variance(self, model: GPModel, contexts: Array) -> tuple[Array, Array]:
        """Posterior mean (M, D_w) and variance (M,) at contexts (M, D_c)."""
        return gp_predict(model, contexts, self.length_scale, self.signal_variance)

    def score(self, model: GPModel, contexts: Array) -> Array:
        """The predictive variance (M,) (the acquisition value)."""
        return self.mean_and_variance(model, contexts)[1]

    @_method_jit
    def _predict(self, model: GPModel, contexts: Array) -> Array:
        """The GP mean E[w | c]; (M, D_w)."""
        return self.mean_and_variance(model, contexts)[0]
