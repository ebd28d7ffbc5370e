"""A session's settings (``session.json``): the context box and names, the trajectory's
dimension names, the session's own choices (seed, entropy grid, shortest demonstration) and
the estimator's parameters, which are :class:`BayesianProMP`'s own (``get_params()``), stored
in full when the session is created.

Every setting is checked before anything is written (:func:`check_settings`), and again when a
``session.json`` is read (:func:`read_settings`), so a hand-edited file is refused naming the
file and the key.
"""

from __future__ import annotations

import datetime as _dt
import math
import numbers
import unicodedata
from pathlib import Path
from typing import Any

import numpy as np

from bpromp_jax import io, strategies
from bpromp_jax.bayesian_promp import PAPER_SETTINGS, BayesianProMP
from bpromp_jax.validation import check_box, check_int, check_positive, check_seed, real_array

FORMAT = "bpromp-jax-session"
#: session.json's format: 2 stores the estimator's parameters as one object, ``estimator``
#: (1, read as well, kept five of them beside the session's own settings)
VERSION = 2
SETTINGS_FILE = "session.json"
#: the largest |value| a demonstration may hold: squares beyond 1e16 leave float64 no
#: resolution for values of order 1 in the mixture fit's sums
MAX_ABS_VALUE = 1e8
#: the most grid points of the entropy grid (``grid_size ** D_c``): H_lower is evaluated at
#: every one on each ``next`` and ``status`` (10^6 points in 1-D, 1000 x 1000 in 2-D, 100 per
#: axis in 3-D)
MAX_GRID_POINTS = 10**6
#: the most time steps T a session aligns its demonstrations to (``n_steps``, or the longest
#: demonstration when ``n_steps`` is None): the fit holds N x T x D values and T x n_basis
MAX_STEPS = 100_000

#: the estimator parameters a session sets itself: the box from its bounds, the seed per call
MANAGED = frozenset({"context_bounds", "random_state"})
#: the keys of session.json besides ``estimator``
SESSION_KEYS = (
    "format",
    "version",
    "created",
    "context_names",
    "bounds",
    "dim_names",
    "min_samples",
    "seed",
    "grid_size",
)
#: session.json version 1: estimator parameters kept beside the session's settings
_V1_ESTIMATOR_KEYS = ("n_steps", "n_basis", "n_components", "context_std", "weight_std")


def now() -> str:
    """The time in UTC, to the second (ISO 8601), as the session's files record it."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def estimator_defaults() -> dict[str, Any]:
    """The parameters a session stores for its estimator and their defaults: every
    :class:`BayesianProMP` parameter but the :data:`MANAGED` ones."""
    return {k: v for k, v in BayesianProMP().get_params().items() if k not in MANAGED}


def _breaks_a_csv_header(name: str) -> bool:
    """Whether ``name`` would split or garble a CSV header: a comma, a double quote, a control
    character (a newline, a tab) or a line or paragraph separator."""
    return any(ch in ',"' or unicodedata.category(ch) in ("Cc", "Zl", "Zp") for ch in name)


def check_names(kind: str, names: Any, strict: bool = False) -> list[str]:
    """``names`` as a list of unique, non-empty names that a CSV header can hold.

    ``strict`` (the names of a session.json): a list of strings without surrounding spaces;
    otherwise a single name or any sequence, converted with ``str`` and stripped.
    """
    if strict:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"{kind} names must be a list of strings, got {names!r}")
        out = list(names)
        if any(n != n.strip() for n in out):
            raise ValueError(f"{kind} names must not begin or end with spaces, got {out!r}")
    else:
        if isinstance(names, str):
            names = [names]
        out = [str(n).strip() for n in names]
    if not out:
        raise ValueError(f"at least one {kind} name is required")
    if any(not n or _breaks_a_csv_header(n) for n in out):
        raise ValueError(
            f"{kind} names must be non-empty, without commas, double quotes or control "
            f"characters (a newline, a tab), got {out!r}"
        )
    if len(set(out)) != len(out):
        raise ValueError(f"{kind} names must be unique, got {out}")
    return out


def check_bounds(bounds: Any, n_context: int) -> np.ndarray:
    """The box (D_c, 2) of :func:`check_box`, with every bound within :data:`MAX_ABS_VALUE`
    in magnitude (a context beyond it could not be stored)."""
    b = check_box(real_array("bounds", bounds), n_context, flat=True)
    if np.abs(b).max() > MAX_ABS_VALUE:
        raise ValueError(
            f"bounds must lie within {MAX_ABS_VALUE:g} in magnitude (a demonstration's values "
            f"are limited to it), got {b.tolist()}"
        )
    return b


def _max_grid_size(n_context: int) -> int:
    """The most points per axis whose grid over ``n_context`` axes has at most
    :data:`MAX_GRID_POINTS` points (1 where even 2 per axis have more)."""
    n = max(1, round(MAX_GRID_POINTS ** (1.0 / n_context)))
    while n**n_context > MAX_GRID_POINTS:
        n -= 1
    while (n + 1) ** n_context <= MAX_GRID_POINTS:
        n += 1
    return n


def check_grid_size(value: Any, n_context: int) -> int:
    """``grid_size`` (``--grid-size``) as an integer >= 2 whose grid over ``n_context`` axes,
    ``grid_size ** n_context`` points, has at most :data:`MAX_GRID_POINTS`; checked before
    the grid is built.

    Raises:
        ValueError: not an integer >= 2, or too many points (the message names the option,
            the limit and the largest grid_size within it).
    """
    n = check_int("grid_size", value, 2)
    points = n**n_context  # a Python int: no overflow
    if points > MAX_GRID_POINTS:
        largest = _max_grid_size(n_context)
        way_out = (
            f"pass --grid-size {largest} or fewer"
            if largest >= 2
            else "use fewer context axes (even 2 points per axis exceed it)"
        )
        raise ValueError(
            f"grid_size (--grid-size) = {n} gives {n}^{n_context} = {points:.3g} grid points, "
            f"beyond the limit of {MAX_GRID_POINTS:g} (MAX_GRID_POINTS); {way_out}"
        )
    return n


def default_grid_size(n_context: int) -> int:
    """Grid points per context axis: the paper's 100 (1-D) and 20 x 20 (2-D); 10 / 5 above,
    fewer where 5 per axis would exceed :data:`MAX_GRID_POINTS` (from 9 context axes on; 2
    where even 2 per axis exceed it, which :func:`check_grid_size` then refuses)."""
    return max(2, min({1: 100, 2: 20, 3: 10}.get(n_context, 5), _max_grid_size(n_context)))


def _check_n_steps(value: Any) -> int | None:
    """``n_steps`` (``--steps``): None, or an integer in [2, :data:`MAX_STEPS`]."""
    n = check_int("n_steps", value, 2, allow_none=True)
    if n is not None and n > MAX_STEPS:
        raise ValueError(
            f"n_steps (--steps) = {n} is beyond the limit of {MAX_STEPS} time steps "
            "(MAX_STEPS); pass a smaller --steps"
        )
    return n


def _positive(name: str, value: Any) -> float:
    """``value`` (a real number, never a string or a boolean) as a finite float > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return check_positive(name, value)


def check_estimator_settings(params: Any) -> dict[str, Any]:
    """The estimator's parameters a session stores: ``params`` (a dict of
    :class:`BayesianProMP` parameters but the :data:`MANAGED` ones) completed by their
    defaults, each within its range (scikit-learn's parameter validation, as ``fit`` checks
    it), JSON values of the types the defaults have (no boolean for a number), the strategy
    by registered name or import path, and ``n_steps`` within :data:`MAX_STEPS` and not below
    ``n_basis`` without a ridge.

    Raises:
        ValueError: the message names the parameter.
    """
    if not isinstance(params, dict):
        raise ValueError(f"estimator must be an object of BayesianProMP parameters, got {params!r}")
    defaults = estimator_defaults()
    unknown = sorted(set(params) - set(defaults))
    if unknown:
        raise ValueError(f"unknown estimator parameter(s) {unknown}; allowed: {sorted(defaults)}")
    out = {**defaults, **params}
    for name, value in out.items():
        if isinstance(value, bool) and not isinstance(defaults[name], bool):
            raise ValueError(f"{name} must not be a boolean, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    out["n_steps"] = _check_n_steps(out["n_steps"])
    out["n_basis"] = check_int("n_basis", out["n_basis"], 1)
    out["n_components"] = check_int("n_components", out["n_components"], 1, allow_none=True)
    out["context_std"] = _positive("context_std", out["context_std"])
    out["weight_std"] = _positive("weight_std", out["weight_std"])
    if not isinstance(out["strategy"], str):
        raise ValueError(
            "a session stores its strategy by registered name or import path "
            f"('package.module:Class'), got {out['strategy']!r}"
        )
    BayesianProMP(**out)._validate_params()  # InvalidParameterError is a ValueError
    if out["n_steps"] is not None and out["n_steps"] < out["n_basis"] and not out["ridge"]:
        raise ValueError(
            f"n_steps = {out['n_steps']} is below n_basis = {out['n_basis']}: "
            "the weights of a demonstration would be undetermined; pass more --steps, "
            "fewer --basis, or --ridge > 0 (ridge: regularised weights)"
        )
    return out


def check_settings(s: dict, strict: bool) -> dict:
    """The settings a session stores (every key of :data:`SESSION_KEYS` but ``format``,
    ``version`` and ``created``, and ``estimator``), checked and normalised; ``strict`` for a
    session.json's names (:func:`check_names`).

    Raises:
        ValueError: a bad setting (the message names its key).
    """
    names = check_names("context", s["context_names"], strict)
    dims = check_names("dimension", s["dim_names"], strict)
    bounds = check_bounds(s["bounds"], len(names))
    estimator = check_estimator_settings(s["estimator"])
    strategies.resolve_strategy(estimator["strategy"], len(names))  # it builds for these
    return {
        "context_names": names,
        "bounds": bounds.tolist(),
        "dim_names": dims,
        "min_samples": check_int("min_samples", s["min_samples"], 2),
        "seed": check_seed(s["seed"]),
        "grid_size": None
        if s["grid_size"] is None
        else check_grid_size(s["grid_size"], len(names)),
        "estimator": estimator,
    }


def _upgrade_v1(settings: dict) -> dict:
    """A version-1 session.json in version 2's form (in memory; the file stays as it is)."""
    params = settings["estimator_params"]
    if not isinstance(params, dict):
        raise ValueError(f"estimator_params must be an object, got {params!r}")
    twice = sorted(set(params) & set(_V1_ESTIMATOR_KEYS))
    if twice:
        raise ValueError(
            f"estimator_params holds {twice}, which version 1 keeps beside it (one value each)"
        )
    out = {k: settings[k] for k in SESSION_KEYS}
    out["estimator"] = {**{k: settings[k] for k in _V1_ESTIMATOR_KEYS}, **params}
    return out


def read_settings(path: Path) -> dict:
    """The settings of the session folder ``path``, read from its session.json, checked as
    :func:`check_settings` checks them and normalised: a version-1 file is read in version
    2's form (``version`` 2 in memory; the file stays as it is), and parameters the
    estimator gained since the file was written take their defaults, except ``prediction``
    and ``mean_precision_prior``: a file without them was written when the estimator had the
    paper's, and keeps them (:data:`~bpromp_jax.bayesian_promp.PAPER_SETTINGS`).

    Raises:
        ValueError: not a session folder, an unknown format version, a key missing or
            unknown, or a bad setting (the message names the file and the key).
    """
    file = path / SETTINGS_FILE
    try:
        settings = io.load_json(file)
    except FileNotFoundError as err:
        raise ValueError(f"{path} is not a session folder (no {SETTINGS_FILE})") from err
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read {file}: {err}") from err
    if not isinstance(settings, dict) or settings.get("format") != FORMAT:
        raise ValueError(f"{file} is not a bpromp-jax session file")
    version = settings.get("version")
    if type(version) is not int:  # "2", 2.0 and true are not the format's integer
        raise ValueError(f"{file}: version must be an integer, got {version!r}")
    if version not in (1, VERSION):
        raise ValueError(
            f"{file} has session format version {version}, "
            f"this bpromp-jax reads versions 1 and {VERSION}"
        )
    keys = {
        *SESSION_KEYS,
        *((*_V1_ESTIMATOR_KEYS, "estimator_params") if version == 1 else ("estimator",)),
    }
    try:
        missing, unknown = sorted(keys - set(settings)), sorted(set(settings) - keys)
        if missing:
            raise ValueError(f"lacks the setting(s) {missing}")
        if unknown:
            raise ValueError(
                f"holds unknown setting(s) {unknown} (format version {version}: {sorted(keys)})"
            )
        if version == 1:
            settings = _upgrade_v1(settings)
        if isinstance(settings["estimator"], dict):  # what the file's estimator was created with
            settings["estimator"] = {**PAPER_SETTINGS, **settings["estimator"]}
        checked = check_settings(settings, strict=True)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{file}: {err}") from err
    return {**{k: settings[k] for k in SESSION_KEYS}, **checked, "version": VERSION}
