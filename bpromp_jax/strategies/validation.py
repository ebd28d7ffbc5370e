"""Checks of concrete inputs before a jitted strategy call: clear errors for wrong shapes, NaN,
empty candidate sets and n_demos out of range."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from bpromp_jax.validation import check_box, check_finite


class _HasContextDim(Protocol):
    """What the checks read of a strategy: D_c (not ``_base.Strategy``: ``_base`` imports this
    module)."""

    n_context: int


def _as_float_array(name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be a real array, got dtype {a.dtype}")
    return a


def _check_context_array(name: str, a, n_context: int, letter: str) -> np.ndarray:
    """``a`` as a finite float array (..., n >= 1, D_c); ``letter`` names n in the message."""
    c = _as_float_array(name, a)
    if c.ndim < 2 or c.shape[-1] != n_context:
        raise ValueError(f"{name} must have shape ({letter}, {n_context}), got {c.shape}")
    if c.shape[-2] == 0:
        raise ValueError(f"{name} is empty")
    check_finite(name, c)
    return c


def validate_data(
    X: ArrayLike, n_demos: ArrayLike, n_context: int, covariance_prior: ArrayLike | None = None
) -> None:
    """Check demonstrations ``X`` (..., N_max, D_c + D_w) and ``n_demos`` (...).

    Leading (repetition) axes are allowed. Requires 2 <= n_demos <= N_max (integers) and finite
    values in the valid rows (padding rows are not checked); ``covariance_prior`` (d, d), if
    given, must be finite, symmetric and positive definite.
    """
    X = _as_float_array("X", X)
    if X.ndim < 2 or X.shape[-1] <= n_context:
        raise ValueError(
            f"X must have shape (N_max, D_c + D_w) with D_c = {n_context} and D_w >= 1, "
            f"got {X.shape}"
        )
    n_max = X.shape[-2]
    n = np.asarray(n_demos)
    if not np.issubdtype(n.dtype, np.integer):
        raise ValueError(f"n_demos must be integer, got dtype {n.dtype}")
    if n.shape != X.shape[:-2]:
        raise ValueError(f"n_demos must have shape {X.shape[:-2]} to match X, got {n.shape}")
    if np.any(n < 2) or np.any(n > n_max):
        raise ValueError(f"n_demos must lie in [2, N_max = {n_max}], got {n.tolist()}")
    valid = np.arange(n_max) < n[..., None]  # (..., N_max)
    check_finite("X (valid rows)", np.where(valid[..., None], X, 0.0))
    if covariance_prior is not None:
        p = _as_float_array("covariance_prior", covariance_prior)
        d = X.shape[-1]
        if p.shape != (d, d):
            raise ValueError(f"covariance_prior must have shape {(d, d)}, got {p.shape}")
        check_finite("covariance_prior", p)
        if not np.allclose(p, p.T) or np.any(np.linalg.eigvalsh(p) <= 0):
            raise ValueError("covariance_prior must be symmetric positive definite")


def validate_candidates(
    candidates: ArrayLike, n_context: int, exclude: ArrayLike | None = None
) -> None:
    """Check candidates (..., G, D_c) (G >= 1, finite) and ``exclude`` (..., G) bool.

    At least one candidate per set must be allowed.
    """
    c = _check_context_array("candidates", candidates, n_context, "G")
    if exclude is not None:
        e = np.asarray(exclude)
        if e.dtype != bool:
            raise ValueError(f"exclude must be a bool array, got dtype {e.dtype}")
        if e.shape != c.shape[:-1]:
            raise ValueError(f"exclude must have shape {c.shape[:-1]}, got {e.shape}")
        if np.any(np.all(e, axis=-1)):
            raise ValueError("every candidate is excluded: nothing to select")


def validate_contexts(contexts: ArrayLike, n_context: int) -> None:
    """Check query contexts (..., M, D_c): M >= 1 and finite."""
    _check_context_array("contexts", contexts, n_context, "M")


def validate_bounds(bounds: ArrayLike, n_context: int) -> None:
    """Check a context box (D_c, 2): finite, lower < upper."""
    check_box(_as_float_array("bounds", bounds), n_context)


def check_inputs(
    strategy: _HasContextDim,
    *,
    X: ArrayLike | None = None,
    n_demos: ArrayLike | None = None,
    covariance_prior: ArrayLike | None = None,
    candidates: ArrayLike | None = None,
    exclude: ArrayLike | None = None,
    contexts: ArrayLike | None = None,
    bounds: ArrayLike | None = None,
) -> None:
    """Validate concrete inputs of ``strategy``'s methods (not jitted); raise ValueError.

    Pass whichever arguments a call will use: ``X`` with ``n_demos`` (and optionally
    ``covariance_prior``) for ``fit``; ``contexts`` for ``predict``; ``candidates`` (and
    ``exclude``) for ``select``; ``bounds`` for ``select_in_box``.
    """
    dc = strategy.n_context
    if (X is None) != (n_demos is None):
        raise ValueError("X and n_demos go together")
    if X is not None:
        validate_data(X, n_demos, dc, covariance_prior)
    if candidates is not None:
        validate_candidates(candidates, dc, exclude)
    elif exclude is not None:
        raise ValueError("exclude needs candidates")
    if contexts is not None:
        validate_contexts(contexts, dc)
    if bounds is not None:
        validate_bounds(bounds, dc)
