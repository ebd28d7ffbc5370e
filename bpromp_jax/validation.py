"""Checks of user input shared by the estimators, the strategies, the session and the runner.

One function per rule, each raising ValueError that names the argument, so that every entry
point words the same problem the same way. NumPy only: they run on the host, before any
compiled work (values under ``jit`` are checked by the callers only when concrete).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: the largest seed NumPy and scikit-learn accept
MAX_SEED = 2**32 - 1


def real_array(name: str, a: Any, dtype: Any = float) -> np.ndarray:
    """``a`` as a ``dtype`` array; ValueError unless it holds real numbers (integers or floats:
    never booleans, complex numbers, strings or objects, which NumPy would cast silently or
    with a warning)."""
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an array of real numbers: {err}") from None
    if arr.dtype.kind not in "iuf":
        kind = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes"}
        what = kind.get(arr.dtype.kind, f"dtype {arr.dtype}")
        raise ValueError(f"{name} must hold real numbers, got {what}")
    return arr.astype(dtype, copy=False)


def check_finite(name: str, a: ArrayLike) -> None:
    """ValueError naming the first NaN / inf entry of ``a``."""
    a = np.asarray(a)
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(
            f"{name} contains NaN or inf (first at index {tuple(int(i) for i in bad)})"
        )


def check_box(bounds: Any, n_context: int, name: str = "bounds", flat: bool = False) -> np.ndarray:
    """A context box as a float array (D_c, 2): finite, lower < upper in every dimension.

    ``flat=True`` also accepts the 2 D_c numbers (lo1, hi1, lo2, hi2, ...) in one list (the
    command line's form); a single (low, high) pair is accepted for D_c = 1.
    """
    try:
        b = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numbers, got {bounds!r}") from err
    if (flat and b.size == 2 * n_context) or (b.shape == (2,) and n_context == 1):
        b = b.reshape(n_context, 2)
    if b.shape != (n_context, 2):
        raise ValueError(
            f"{name} must have shape ({n_context}, 2): one (low, high) pair per context, "
            f"got shape {b.shape}"
        )
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} must be finite, got {b.tolist()}")
    if np.any(b[:, 0] >= b[:, 1]):
        raise ValueError(f"{name} needs lower < upper in every dimension, got {b.tolist()}")
    return b


def check_int(name: str, value: Any, minimum: int, allow_none: bool = False) -> int | None:
    """``value`` as an int >= ``minimum`` (bools and floats refused); None if allowed."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from err
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return v


def check_seed(seed: Any, name: str = "seed") -> int:
    """A seed NumPy and scikit-learn accept: an integer in [0, 2^32 - 1]; ValueError naming
    ``name`` otherwise."""
    seed = check_int(name, seed, 0)
    if seed > MAX_SEED:
        raise ValueError(f"{name} must be at most 2^32 - 1 = {MAX_SEED}, got {seed}")
    return seed


def check_density_weight(density_weight: float) -> float:
    """lambda of the information density (docs/method.md, Sec. 11) as a float; ValueError
    unless a finite number >= 0 (bools refused)."""
    w = density_weight
    if isinstance(w, bool) or not isinstance(w, int | float) or not 0.0 <= w < math.inf:
        raise ValueError(f"density_weight must be a finite number >= 0, got {w!r}")
    return float(w)


#: the value of ``mean_precision_prior`` that lets each fit choose beta_0 (docs/method.md, Sec. 13)
AUTO = "auto"


def check_mean_precision_prior(
    value: Any, name: str = "mean_precision_prior"
) -> float | str | None:
    """beta_0 of the BGMM: a finite number > 0 (as a float), None (scikit-learn's 1) or
    ``"auto"`` (chosen by the data); ValueError naming ``name`` otherwise (bools refused)."""
    if value is None or (isinstance(value, str) and value == AUTO):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number > 0, None or 'auto', got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a number > 0, None or 'auto', got {value!r}")
    return float(value)
