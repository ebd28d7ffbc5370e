"""Human-in-the-loop active-learning sessions (paper Sec. V-B, Algorithm 1 with a real teacher).

A :class:`TeachingSession` is a folder that holds everything a teaching session needs, so that a
robot program, the ``bpromp-jax`` console script and a person can take turns on it::

    SESSION/
      session.json        settings: context names and box, dimension names, T, basis, prior
      demos/0000.npz      one self-describing file per demonstration (context, raw trajectory)
      demos/0001.npz
      index.json          list of the demonstrations (a cache for people and tools)
      history.json        the model's uncertainty after each ``next`` (mean epistemic entropy)
      model.npz           the fitted model, kept until the demonstrations change (a cache)
      figures/            next_<N>.png (Fig. 7 maps), predictions' plots
      predictions/        CSV files written by the console script's ``predict``

Crash safety: every file is written by :mod:`bpromp_jax.io` (temporary file, fsync, atomic
rename), and the demonstration files are the truth. ``add`` writes the demonstration file first
and the index second; the loader scans ``demos/`` and never reads the index, so a crash between
the two writes loses nothing (the index is rewritten by the next ``add``). Temporary files of
an interrupted write start with a dot and are ignored. A write that fails with an error (the
index cannot be written) removes the demonstration file ``add`` wrote.

Bad input, a damaged session included, raises :class:`ValueError` before anything is written.

A demonstration's id is its file number: ``add`` gives it one more than the largest id present
(0 for the first). Ids stay with their demonstrations when others are removed; the id of a
removed demonstration that was the largest is given again by the next ``add``.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as _dt
import hashlib
import json
import math
import numbers
import os
import re
import unicodedata
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.utils import check_array

from bpromp_jax import io, plotting, promp, saving, strategies
from bpromp_jax.acquisition import box_grid
from bpromp_jax.bayesian_promp import BayesianProMP
from bpromp_jax.plotting import describe_context
from bpromp_jax.predictive import Prediction, check_prediction
from bpromp_jax.trajectory_files import write_prediction_csv
from bpromp_jax.validation import (
    check_box,
    check_density_weight,
    check_int,
    check_positive,
    check_seed,
    real_array,
)

try:  # POSIX advisory locks keep a robot program and the console script from racing
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock
    fcntl = None

FORMAT = "bpromp-jax-session"
VERSION = 1
SETTINGS_FILE = "session.json"
INDEX_FILE = "index.json"
HISTORY_FILE = "history.json"
MODEL_FILE = "model.npz"  # the fitted model, keyed by what it was fitted on (bpromp_jax.saving)
DEMO_DIR = "demos"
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
PREDICTION_DIR = "predictions"  # where `bpromp-jax predict` writes by default
FIGURE_DIR = "figures"
_DEMO_NAME = re.compile(r"^(\d{4}|[1-9]\d{4,})\.npz$")  # exactly the names `add` writes

#: BayesianProMP parameters the session sets itself (everything else may be passed to create)
_MANAGED = {"n_steps", "context_bounds", "random_state", "n_basis", "n_components"}
#: the keys of session.json (TeachingSession.create writes them all)
_SETTINGS_KEYS = {
    "format",
    "version",
    "created",
    "context_names",
    "bounds",
    "dim_names",
    "n_steps",
    "min_samples",
    "n_basis",
    "n_components",
    "context_std",
    "weight_std",
    "seed",
    "grid_size",
    "estimator_params",
}
_MANAGED |= {"context_std", "weight_std"}

#: tolerance of the duplicate check (relative, absolute), about float32 round-off
DUPLICATE_RTOL, DUPLICATE_ATOL = 1e-6, 1e-9


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _finite_or_none(x: float) -> float | None:
    """JSON has no NaN / inf."""
    return float(x) if math.isfinite(x) else None


def _breaks_a_csv_header(name: str) -> bool:
    """Whether ``name`` would split or garble a CSV header: a comma, a double quote, a control
    character (a newline, a tab) or a line or paragraph separator."""
    return any(ch in ',"' or unicodedata.category(ch) in ("Cc", "Zl", "Zp") for ch in name)


def _names(kind: str, names: Any, strict: bool = False) -> list[str]:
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


def _check_bounds(bounds: Any, n_context: int) -> np.ndarray:
    """The box (D_c, 2) of :func:`check_box`, with every bound within :data:`MAX_ABS_VALUE`
    in magnitude (a context beyond it could not be stored)."""
    b = check_box(real_array("bounds", bounds), n_context, flat=True)
    if np.abs(b).max() > MAX_ABS_VALUE:
        raise ValueError(
            f"bounds must lie within {MAX_ABS_VALUE:g} in magnitude (a demonstration's values "
            f"are limited to it), got {b.tolist()}"
        )
    return b


def _positive(name: str, value: Any) -> float:
    """``value`` (a real number, never a string or a boolean) as a finite float > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return check_positive(name, value)


def _check_settings(s: dict, strict: bool) -> dict:
    """The settings ``create`` stores (every key of :data:`_SETTINGS_KEYS` but ``format``,
    ``version`` and ``created``), checked and normalised; ``strict`` for a session.json's
    names (:func:`_names`).

    Raises:
        ValueError: a bad setting (the message names its key).
    """
    names = _names("context", s["context_names"], strict)
    dims = _names("dimension", s["dim_names"], strict)
    bounds = _check_bounds(s["bounds"], len(names))
    _check_estimator_params(s["estimator_params"])
    if "strategy" in s["estimator_params"]:  # it must build for these contexts
        strategies.resolve_strategy(s["estimator_params"]["strategy"], len(names))
    out = {
        "context_names": names,
        "bounds": bounds.tolist(),
        "dim_names": dims,
        "n_steps": _check_n_steps(s["n_steps"]),
        "min_samples": check_int("min_samples", s["min_samples"], 2),
        "n_basis": check_int("n_basis", s["n_basis"], 1),
        "n_components": check_int("n_components", s["n_components"], 1, allow_none=True),
        "context_std": _positive("context_std", s["context_std"]),
        "weight_std": _positive("weight_std", s["weight_std"]),
        "seed": check_seed(s["seed"]),
        "grid_size": None
        if s["grid_size"] is None
        else check_grid_size(s["grid_size"], len(names)),
        "estimator_params": dict(s["estimator_params"]),
    }
    ridge = out["estimator_params"].get("ridge", 0.0)
    if isinstance(ridge, bool):  # a Real to scikit-learn's validation
        raise ValueError(f"ridge must be a number >= 0, got {ridge!r}")
    if out["n_steps"] is not None and out["n_steps"] < out["n_basis"] and not ridge:
        raise ValueError(
            f"n_steps = {out['n_steps']} is below n_basis = {out['n_basis']}: "
            "the weights of a demonstration would be undetermined; pass more --steps, "
            "fewer --basis, or --ridge > 0 (ridge: regularised weights)"
        )
    return out


def _check_n_steps(value: Any) -> int | None:
    """``n_steps`` (``--steps``): None, or an integer in [2, :data:`MAX_STEPS`]."""
    n = check_int("n_steps", value, 2, allow_none=True)
    if n is not None and n > MAX_STEPS:
        raise ValueError(
            f"n_steps (--steps) = {n} is beyond the limit of {MAX_STEPS} time steps "
            "(MAX_STEPS); pass a smaller --steps"
        )
    return n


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


def _duplicate_of(demos: list[dict], c: np.ndarray, tr: np.ndarray) -> int | None:
    """The id of the first of ``demos`` with context ``c`` and trajectory ``tr`` (same length,
    values within ``DUPLICATE_RTOL`` / ``DUPLICATE_ATOL``), or None."""
    for d in demos:
        if (
            d["trajectory"].shape == tr.shape
            and np.allclose(d["context"], c, rtol=DUPLICATE_RTOL, atol=DUPLICATE_ATOL)
            and np.allclose(d["trajectory"], tr, rtol=DUPLICATE_RTOL, atol=DUPLICATE_ATOL)
        ):
            return d["id"]
    return None


def default_grid_size(n_context: int) -> int:
    """Grid points per context axis: the paper's 100 (1-D) and 20 x 20 (2-D); 10 / 5 above,
    fewer where 5 per axis would exceed :data:`MAX_GRID_POINTS` (from 9 context axes on; 2
    where even 2 per axis exceed it, which :func:`check_grid_size` then refuses)."""
    return max(2, min({1: 100, 2: 20, 3: 10}.get(n_context, 5), _max_grid_size(n_context)))


def _check_estimator_params(params: Any) -> None:
    """ValueError unless ``params`` (a dict) holds only :class:`BayesianProMP` parameters that
    the session does not manage itself, each within its range."""
    if not isinstance(params, dict):
        raise ValueError(f"estimator parameters must be a dict, got {type(params).__name__}")
    allowed = set(BayesianProMP().get_params()) - _MANAGED
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(f"unknown estimator parameter(s) {unknown}; allowed: {sorted(allowed)}")
    strategy = params.get("strategy", "entropy")
    if not isinstance(strategy, str):
        raise ValueError(
            "a session stores its strategy by registered name or import path "
            f"('package.module:Class'), got {strategy!r}"
        )
    BayesianProMP(**params)._validate_params()  # InvalidParameterError is a ValueError


class TeachingSession:
    """A teaching session stored in a folder (see the module docstring for the layout).

    Make one with :meth:`create`, reopen it with :meth:`open`. A robot program runs::

        session = TeachingSession.open("pouring")
        while len(session) < 22:
            context = session.next()             # (D_c,) where the model is most uncertain
            trajectory = record_demonstration(context)   # (T_i, D), any length
            session.add(context, trajectory)

    Attributes:
        path: the session folder.
        settings: the contents of ``session.json`` (do not modify).
    """

    def __init__(self, path: str | os.PathLike, settings: dict):
        self.path = Path(path)
        self.settings = settings
        self._model_cache: tuple[str, BayesianProMP] | None = None

    # -- creating and opening ----------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        context_names: Sequence[str],
        bounds: Any,
        dim_names: Sequence[str],
        n_steps: int | None = None,
        n_basis: int = 20,
        context_std: float = 0.1,
        weight_std: float = 1.0,
        n_components: int | None = None,
        seed: int = 0,
        grid_size: int | None = None,
        min_samples: int = 2,
        **estimator_params: Any,
    ) -> TeachingSession:
        """Create a new session folder (it must not exist, or be empty).

        Args:
            path: the folder.
            context_names: D_c names of the context variables.
            bounds: (D_c, 2) the box of valid contexts (or a flat list lo1, hi1, lo2, ...).
            dim_names: D names of the trajectory dimensions.
            n_steps: T, the length every demonstration is aligned to by linear interpolation,
                at most :data:`MAX_STEPS`; None: the longest demonstration so far (as
                :class:`BayesianProMP` does). At least ``n_basis`` unless ``ridge`` > 0.
            n_basis, context_std, weight_std, n_components: the ProMP basis and the BGMM prior
                (paper: 20 RBFs, 0.1, 1, K = min(5, N - 1) for None).
            seed: seeds the BGMM initialisation and the continuous search.
            grid_size: points per context axis of the entropy grid (None:
                :func:`default_grid_size`); the grid, ``grid_size ** D_c`` points, holds at
                most :data:`MAX_GRID_POINTS`.
            min_samples: the fewest samples a demonstration may have (at least 2).
            The names must be unique and hold no comma, double quote or control character
            (they head the columns of CSV files); every bound lies within
            :data:`MAX_ABS_VALUE` in magnitude.
            **estimator_params: other :class:`BayesianProMP` parameters (e.g. ``max_iter``,
                ``ridge`` > 0: regularised weights, for demonstrations of fewer time steps than
                basis functions, or ``mean_precision_prior="auto"``: beta_0 chosen by the data
                at each fit, docs/method.md Sec. 13; history.json records the value used).

        Raises:
            ValueError: bad settings or an existing, non-empty folder (nothing is written).
            OSError: a file cannot be written; the files and folders this call made are
                removed again.
        """
        path = Path(path)
        checked = _check_settings(
            {
                "context_names": context_names,
                "bounds": bounds,
                "dim_names": dim_names,
                "n_steps": n_steps,
                "min_samples": min_samples,
                "n_basis": n_basis,
                "n_components": n_components,
                "context_std": context_std,
                "weight_std": weight_std,
                "seed": seed,
                "grid_size": grid_size,
                "estimator_params": estimator_params,
            },
            strict=False,
        )
        settings = {"format": FORMAT, "version": VERSION, "created": _now(), **checked}
        try:
            json.dumps(settings)
        except TypeError as err:
            raise ValueError(f"estimator parameters must be JSON values: {err}") from err
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ValueError(f"{path} already exists and is not an empty folder")
        made = [p for p in (*reversed(path.parents), path) if not p.exists()]
        try:
            (path / DEMO_DIR).mkdir(parents=True, exist_ok=True)
            io.save_json(path / INDEX_FILE, {"demonstrations": []})
            io.save_json(path / HISTORY_FILE, [])
            # last: a folder with session.json is a complete session
            io.save_json(path / SETTINGS_FILE, settings)
        except Exception:  # a write failed: take back what this call made
            for name in (SETTINGS_FILE, HISTORY_FILE, INDEX_FILE):
                with contextlib.suppress(OSError):
                    (path / name).unlink()
            for folder in [path / DEMO_DIR, *reversed(made)]:
                with contextlib.suppress(OSError):  # only empty folders go
                    folder.rmdir()
            raise
        return cls(path, settings)

    @classmethod
    def open(cls, path: str | os.PathLike) -> TeachingSession:
        """Open an existing session folder (reads only).

        Every setting is checked as :meth:`create` checks it (the names must be the strings
        ``create`` writes, the numbers numbers), and the file is kept as it is.

        Raises:
            ValueError: not a session folder, an unknown format version, or a bad setting (the
                message names the file and the key).
        """
        path = Path(path)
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
        if type(version) is not int:  # "1", 1.0 and true are not the format's integer
            raise ValueError(f"{file}: version must be the integer {VERSION}, got {version!r}")
        if version != VERSION:
            raise ValueError(
                f"{file} has session format version {version}, "
                f"this bpromp-jax reads version {VERSION}"
            )
        missing = sorted(_SETTINGS_KEYS - set(settings))
        if missing:
            raise ValueError(f"{file} lacks the setting(s) {missing}")
        try:
            _check_settings(settings, strict=True)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{file}: {err}") from err
        return cls(path, settings)

    # -- settings ------------------------------------------------------------------------------

    @property
    def context_names(self) -> list[str]:
        """The D_c context names, in the order of a context's values."""
        return list(self.settings["context_names"])

    @property
    def dim_names(self) -> list[str]:
        """The D trajectory dimension names, in the order of a trajectory's columns."""
        return list(self.settings["dim_names"])

    @property
    def bounds(self) -> np.ndarray:
        """(D_c, 2) the box of valid contexts."""
        return np.asarray(self.settings["bounds"], dtype=float)

    @property
    def n_context(self) -> int:
        """D_c, the number of context dimensions."""
        return len(self.settings["context_names"])

    @property
    def n_dims(self) -> int:
        """D, the number of trajectory dimensions."""
        return len(self.settings["dim_names"])

    def grid(self, grid_size: int | None = None) -> np.ndarray:
        """The entropy grid over the box; (G, D_c).

        Raises:
            ValueError: ``grid_size`` below 2, or a grid of more than :data:`MAX_GRID_POINTS`
                points (checked before it is built).
        """
        n = grid_size if grid_size is not None else self.settings["grid_size"]
        n = default_grid_size(self.n_context) if n is None else n
        return box_grid(self.bounds, check_grid_size(n, self.n_context))

    @property
    def ridge(self) -> float:
        """The ridge term of the weight least squares (``estimator_params``; 0: none)."""
        return float(self.settings["estimator_params"].get("ridge", 0.0))

    def _too_few_steps(self, n_steps: int | None) -> str | None:
        """Why the weights cannot be fitted at T = ``n_steps`` (fewer time steps than basis
        functions without a ridge, :func:`bpromp_jax.promp.fit_weights`), or None."""
        m = self.settings["n_basis"]
        if n_steps is None or n_steps >= m or self.ridge > 0:
            return None
        return (
            f"fewer than the session's {m} basis functions (--basis): without --steps the "
            "demonstrations are aligned to the longest one, and the weights cannot be fitted "
            f"from fewer time steps than basis functions; record at least {m} samples, or "
            f"make the session with `bpromp-jax init --steps T` (T >= {m}) or `--ridge R` "
            "(R > 0)"
        )

    def estimator(self, seed: int | None = None, n_steps: int | None = None) -> BayesianProMP:
        """An unfitted :class:`BayesianProMP` with the session's settings (``n_steps`` None:
        :meth:`n_steps`)."""
        s = self.settings
        return BayesianProMP(
            n_basis=s["n_basis"],
            n_components=s["n_components"],
            n_steps=self.n_steps() if n_steps is None else n_steps,
            context_std=s["context_std"],
            weight_std=s["weight_std"],
            context_bounds=self.bounds,
            random_state=s["seed"] if seed is None else check_int("seed", seed, 0),
            **s["estimator_params"],
        )

    # -- demonstrations ------------------------------------------------------------------------

    def _demo_files(self) -> list[tuple[int, Path]]:
        """(id, path) of every complete demonstration file, by id."""
        folder = self.path / DEMO_DIR
        if not folder.is_dir():
            return []
        found = []
        for p in folder.iterdir():
            m = _DEMO_NAME.match(p.name)  # interrupted writes (".0003.npz.*.tmp") never match
            if m and p.is_file():
                found.append((int(m.group(1)), p))
        return sorted(found)

    def _load(self) -> list[dict]:
        """Every demonstration: dicts with id, context (D_c,), trajectory (T_i, D), added.

        Raises:
            ValueError: a demonstration file is unreadable or does not fit the session (the
                message names it and the command that removes it).
        """
        demos, damaged = self._load_healthy()
        if damaged:
            raise ValueError(damaged[0]["reason"])
        return demos

    def _demo_path(self, demo_id: int) -> Path:
        """The file of demonstration ``demo_id`` (``demos/0003.npz``)."""
        return self.path / DEMO_DIR / f"{demo_id:04d}.npz"

    def _describe(self, demo_id: int) -> str:
        """How messages name a demonstration: its id and its file."""
        return f"demonstration {demo_id} ({self._demo_path(demo_id)})"

    def _demo_problem(self, c: np.ndarray, tr: np.ndarray) -> str | None:
        """Why a context and a trajectory (float arrays) cannot be one of the session's
        demonstrations (the wrong shapes, fewer than 2 samples, a NaN, an inf or a value beyond
        :data:`MAX_ABS_VALUE`, a context outside the box), or None when they can."""
        if c.shape != (self.n_context,) or tr.ndim != 2 or tr.shape[1] != self.n_dims:
            return (
                f"does not match session.json: context {c.shape}, trajectory {tr.shape} "
                f"(expected ({self.n_context},) and (T, {self.n_dims}))"
            )
        if len(tr) < 2:
            return f"has {len(tr)} sample(s); a demonstration needs at least 2"
        values = np.concatenate([c, tr.ravel()])
        if not np.all(np.isfinite(values)) or np.abs(values).max() > MAX_ABS_VALUE:
            return f"holds a NaN, an inf or a value beyond {MAX_ABS_VALUE:g} in magnitude"
        b = self.bounds
        for j, name in enumerate(self.context_names):
            if not b[j, 0] <= c[j] <= b[j, 1]:
                return (
                    f"has its context {name} = {c[j]:g} outside the box [{b[j, 0]:g}, {b[j, 1]:g}]"
                )
        return None

    def _load_healthy(self) -> tuple[list[dict], list[dict]]:
        """The readable demonstrations, and the damaged ones as dicts with id, file, reason
        (the reason names the demonstration's id and file, and the command that removes it)."""
        demos, damaged = [], []
        for i, p in self._demo_files():
            remedy = (
                f"remove it with `bpromp-jax remove {self.path} {i}` (TeachingSession.remove({i}))"
            )
            try:
                arrays = io.load_npz(p)
                c = np.asarray(arrays["context"], dtype=float)
                tr = np.asarray(arrays["trajectory"], dtype=float)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
                # truncated or not written by us: say which, and how to go on
                reason = (
                    f"{self._describe(i)} is unreadable ({type(err).__name__}: {err}); "
                    f"{remedy} or move it away"
                )
                damaged.append({"id": i, "file": str(p), "reason": reason})
                continue
            problem = self._demo_problem(c, tr)
            if problem is not None:  # written around the checks of `add`, or edited by hand
                reason = f"{self._describe(i)} {problem}; {remedy}"
                damaged.append({"id": i, "file": str(p), "reason": reason})
                continue
            demos.append(
                {
                    "id": i,
                    "context": c,
                    "trajectory": tr,
                    "added": str(arrays.get("added", "")),
                    "source": str(arrays.get("source", "")),
                }
            )
        return demos, damaged

    def __len__(self) -> int:
        """The number of demonstrations."""
        return len(self._demo_files())

    def n_steps(self, demos: list[dict] | None = None) -> int | None:
        """T: the setting, or the longest demonstration (None while there is none)."""
        if self.settings["n_steps"] is not None:
            return int(self.settings["n_steps"])
        demos = self._load() if demos is None else demos
        return max((len(d["trajectory"]) for d in demos), default=None)

    def demonstration_ids(self) -> list[int]:
        """Ids of the demonstrations (their file numbers), in order."""
        return [i for i, _ in self._demo_files()]

    def demonstrations(self, raw: bool = False) -> tuple[np.ndarray, np.ndarray | list[np.ndarray]]:
        """The demonstrations, in the order they were added.

        Returns:
            contexts (N, D_c) and trajectories (N, T, D) aligned to :meth:`n_steps` by linear
            interpolation; with ``raw=True`` the trajectories as recorded, a list of (T_i, D).
        """
        demos = self._load()
        contexts = np.array([d["context"] for d in demos]).reshape(len(demos), self.n_context)
        raw_tr = [d["trajectory"] for d in demos]
        if raw:
            return contexts, raw_tr
        if not demos:
            return contexts, np.zeros((0, self.n_steps(demos) or 0, self.n_dims))
        return contexts, promp.align_trajectories(raw_tr, self.n_steps(demos))

    def check_context(self, context: Any) -> np.ndarray:
        """A valid context (D_c,) float64 from ``context``.

        Raises:
            ValueError: not D_c finite numbers, or outside the box.
        """
        c = real_array("the context", context)
        c = c.reshape(1) if c.ndim == 0 else c
        if c.shape != (self.n_context,):
            raise ValueError(
                f"the context must have {self.n_context} value(s) "
                f"({', '.join(self.context_names)}), got shape {c.shape}"
            )
        if not np.all(np.isfinite(c)):
            raise ValueError(f"the context contains NaN or inf: {c.tolist()}")
        b = self.bounds
        for j, name in enumerate(self.context_names):
            if not b[j, 0] <= c[j] <= b[j, 1]:
                raise ValueError(
                    f"context {name} = {c[j]:g} is outside the box [{b[j, 0]:g}, {b[j, 1]:g}]"
                )
        return c

    def check_trajectory(self, trajectory: Any) -> np.ndarray:
        """A valid trajectory (T_i, D) float64 from ``trajectory`` ((T_i,) when D = 1).

        Raises:
            ValueError: not numbers, the wrong number of columns, fewer than ``min_samples``
                samples, a NaN / inf, or a value beyond :data:`MAX_ABS_VALUE` (naming the
                column, the value and the sample).
        """
        tr = real_array("the trajectory", trajectory)
        if tr.ndim == 1 and self.n_dims == 1:
            tr = tr[:, None]
        if tr.ndim != 2 or tr.shape[1] != self.n_dims:
            raise ValueError(
                f"the trajectory must have {self.n_dims} column(s) "
                f"({', '.join(self.dim_names)}), one row per sample; got shape {tr.shape}"
            )
        # scikit-learn's checks and messages for NaN / inf and the minimum length
        tr = check_array(
            tr,
            dtype=np.float64,
            ensure_all_finite=True,
            ensure_min_samples=self.settings["min_samples"],
            input_name="trajectory",
        )
        big = np.abs(tr) > MAX_ABS_VALUE
        if np.any(big):
            t, j = np.argwhere(big)[0]
            raise ValueError(
                f"the trajectory's {self.dim_names[j]} = {tr[t, j]:g} at sample {t} exceeds "
                f"{MAX_ABS_VALUE:g} in magnitude: record it in units that keep the values "
                "near 1 (the mixture fit sums their squares in float64)"
            )
        return tr

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """An exclusive lock (POSIX ``flock``) on session.json, which is never rewritten."""
        if fcntl is None:  # pragma: no cover
            yield
            return
        with open(self.path / SETTINGS_FILE, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def _write_index(self, demos: list[dict]) -> None:
        entries = [
            {
                "id": d["id"],
                "file": f"{DEMO_DIR}/{d['id']:04d}.npz",
                "context": d["context"].tolist(),
                "n_samples": len(d["trajectory"]),
                "added": d["added"],
                "source": d["source"],
            }
            for d in demos
        ]
        io.save_json(self.path / INDEX_FILE, {"demonstrations": entries})

    def find_duplicate(self, context: Any, trajectory: Any) -> int | None:
        """The id of a stored demonstration with the same context and the same trajectory
        (same length, values within ``DUPLICATE_RTOL`` / ``DUPLICATE_ATOL``), or None."""
        c, tr = self.check_context(context), self.check_trajectory(trajectory)
        return _duplicate_of(self._load(), c, tr)

    def add(
        self,
        context: Any,
        trajectory: Any,
        allow_duplicate: bool = False,
        source: str = "",
    ) -> int:
        """Store one demonstration; returns its id, its file number (one more than the
        largest id present, 0 for the first; see the module docstring).

        Every check runs before the first write: the context, the trajectory, a duplicate and
        the session's own files (a damaged demonstration file stops it). Without ``n_steps``
        the trajectory may have at most :data:`MAX_STEPS` samples and, without a ridge, the
        longest demonstration (this one included) must have at least ``n_basis`` samples, or
        no fit could determine the weights. The demonstration
        file is written first, then the index; when the index cannot be written the
        demonstration file is removed again and the error raised.

        Args:
            context: (D_c,) inside the box.
            trajectory: (T_i, D) the recorded trajectory, any length >= ``min_samples``; it is
                stored as given and aligned to T when the model is fitted.
            allow_duplicate: store it even if the same demonstration is already there.
            source: free text kept with it (e.g. the file it came from).

        Raises:
            ValueError: bad context or trajectory, a trajectory the session could not fit
                (too long, or too short for the basis), a duplicate or a damaged demonstration
                file in the session; nothing is written.
            OSError: a file cannot be written; the session is left as it was.
        """
        c = self.check_context(context)
        try:
            tr = self.check_trajectory(trajectory)
        except ValueError as err:  # name the file the trajectory came from
            raise ValueError(f"{source}: {err}" if source else str(err)) from err
        problem = self._demo_problem(c, tr)  # what the loader would refuse (none after checks)
        if problem is not None:
            raise ValueError(f"the demonstration {problem}")
        where = f"{source}: " if source else ""
        if self.settings["n_steps"] is None and len(tr) > MAX_STEPS:
            raise ValueError(
                f"{where}the trajectory has {len(tr)} samples, beyond the limit of {MAX_STEPS} "
                "time steps (MAX_STEPS) that a session without --steps aligns its "
                "demonstrations to; record it at a lower rate, or make the session with "
                "`bpromp-jax init --steps T`"
            )
        with self._locked():
            demos, damaged = self._load_healthy()
            if damaged:  # every later load would stop on it: store nothing
                raise ValueError(damaged[0]["reason"])
            longest = self.n_steps([*demos, {"trajectory": tr}])
            problem = self._too_few_steps(longest)
            if problem is not None:  # no fit could ever use the session's data
                raise ValueError(
                    f"{where}the trajectory has {len(tr)} samples, the longest demonstration "
                    f"of the session would have {longest}: {problem}"
                )
            if not allow_duplicate:
                dup = _duplicate_of(demos, c, tr)
                if dup is not None:
                    raise ValueError(
                        f"the same demonstration is already stored as {self._describe(dup)} "
                        "(allow_duplicate=True, or --allow-duplicate, adds it again)"
                    )
            new_id = demos[-1]["id"] + 1 if demos else 0
            record = {
                "id": new_id,
                "context": c,
                "trajectory": tr,
                "added": _now(),
                "source": str(source),
            }
            # 1. the self-describing demonstration file (atomic): from here on it is stored
            file = self._demo_path(new_id)
            io.save_npz(file, {k: record[k] for k in ("context", "trajectory", "added", "source")})
            # 2. the index of every demonstration (so it also repairs an earlier crash)
            try:
                self._write_index([*demos, record])
            except Exception:  # an error, not a kill: leave the session as it was
                with contextlib.suppress(OSError):
                    file.unlink()
                raise
        return new_id

    def remove(self, demo_id: int) -> None:
        """Delete demonstration ``demo_id`` (its file, readable or damaged) and rewrite the
        index. The other demonstrations keep their ids.

        Raises:
            ValueError: no demonstration has that id.
        """
        demo_id = check_int("demonstration id", demo_id, 0)
        with self._locked():
            files = dict(self._demo_files())
            if demo_id not in files:
                raise ValueError(
                    f"{self.path} has no demonstration {demo_id} (ids: {sorted(files)})"
                )
            files[demo_id].unlink()
            self._model_cache = None
            try:
                self._write_index(self._load())
            except ValueError:  # another damaged file: the index is rebuilt by the next add
                pass

    def index_is_current(self) -> bool:
        """Whether index.json lists exactly the demonstration files (False after a crash
        between the two writes of :meth:`add`; the next ``add`` repairs it)."""
        try:
            index = io.load_json(self.path / INDEX_FILE)
            listed = [int(e["id"]) for e in index["demonstrations"]]
        except (OSError, ValueError, KeyError, TypeError):
            return False
        return listed == self.demonstration_ids()

    # -- the model -----------------------------------------------------------------------------

    def _fingerprint(self, demos: list[dict], seed: int) -> str:
        """A hash of the release, the settings, the seed and the data: equal hashes, equal
        models."""
        from bpromp_jax._version import __version__

        h = hashlib.sha256(f"{__version__} {saving.FORMAT_VERSION}".encode())
        h.update(json.dumps(self.settings, sort_keys=True).encode())
        h.update(str(seed).encode())
        for d in demos:
            h.update(str(d["id"]).encode())
            h.update(d["context"].tobytes())
            h.update(str(d["trajectory"].shape).encode())
            h.update(d["trajectory"].tobytes())
        return h.hexdigest()

    def _seed(self, seed: int | None) -> int:
        return self.settings["seed"] if seed is None else check_seed(seed)

    def fit(self, seed: int | None = None) -> BayesianProMP:
        """The :class:`BayesianProMP` fitted to all demonstrations: fitted once and kept, in
        memory and in the folder's :data:`MODEL_FILE`, until the demonstrations, the settings
        or the seed change (a later process loads it instead of refitting).

        Raises:
            ValueError: fewer than 2 demonstrations, or, without ``n_steps`` and a ridge, a
                longest demonstration of fewer samples than basis functions.
        """
        return self._fit(self._load(), self._seed(seed))

    def _fit(self, demos: list[dict], seed: int) -> BayesianProMP:
        if len(demos) < 2:
            raise ValueError(
                f"the model needs at least 2 demonstrations, the session has {len(demos)}"
            )
        key = self._fingerprint(demos, seed)
        if self._model_cache is not None and self._model_cache[0] == key:
            return self._model_cache[1]
        saved = self._saved_model(key)
        if saved is not None:
            self._model_cache = (key, saved)
            return saved
        contexts = np.array([d["context"] for d in demos])
        n_steps = self.n_steps(demos)
        problem = self._too_few_steps(n_steps)
        if problem is not None:  # e.g. the one long demonstration was removed
            raise ValueError(f"the longest demonstration has {n_steps} samples, {problem}")
        trajectories = promp.align_trajectories([d["trajectory"] for d in demos], n_steps)
        model = self.estimator(seed, n_steps).fit(contexts, trajectories)
        self._model_cache = (key, model)
        with contextlib.suppress(OSError):  # a read-only folder: the model is just not kept
            saving.save_model(model, self.path / MODEL_FILE, extra={"fingerprint": key})
        return model

    def _saved_model(self, key: str) -> BayesianProMP | None:
        """The model kept in the folder (:data:`MODEL_FILE`) if it was fitted on exactly these
        demonstrations, settings and seed by this release (``key``); else None (a damaged or
        stale file is refitted and replaced)."""
        path = self.path / MODEL_FILE
        if not path.is_file():
            return None
        try:
            if saving.saved_extra(path).get("fingerprint") != key:
                return None
            return BayesianProMP.load(path)
        except (ValueError, KeyError, OSError):
            return None

    def _metrics(self, model: BayesianProMP, grid: np.ndarray) -> tuple[np.ndarray, dict]:
        """H_lower on the grid (G,) and its summary (mean, max, where)."""
        values = model.epistemic_entropy(grid)
        i = int(np.nanargmax(values)) if np.any(np.isfinite(values)) else 0
        return values, {
            "mean_entropy": _finite_or_none(float(np.nanmean(values))),
            "max_entropy": _finite_or_none(float(values[i])),
            "most_uncertain": grid[i].tolist(),
        }

    def next(
        self,
        method: str = "grid",
        grid_size: int | None = None,
        seed: int | None = None,
        n_starts: int | None = None,
        plot: bool = True,
        count: int = 1,
        density_weight: float = 0.0,
    ) -> np.ndarray:
        """Fit and choose the context to demonstrate next (Algorithm 1): the argmax of the
        epistemic entropy H_lower over the grid, or by continuous search in the box. With
        ``count`` q > 1, q contexts for one round of demonstrations (beyond the paper:
        :meth:`BayesianProMP.next_contexts`, the kriging-believer rule: distinct grid points on the
        grid; in the box nothing but the believed demonstrations keeps them apart).

        Also records the uncertainty metrics in history.json (one entry per data state and
        seed: a second ``next`` on the same demonstrations replaces it) and, with ``plot``, writes
        ``figures/next_<N>.png`` (N demonstrations): the entropy map of Fig. 7 (1-D: a curve;
        more: 1-D slices through the query).

        Args:
            method: "grid" (a grid point) or "continuous" (the strategy's search in the box;
                for the entropy strategy the best of 512 uniform contexts polished by projected
                gradient ascent from it and ``n_starts`` random starts, None: 32).
            grid_size: points per axis of the grid (None: the session's).
            seed: None for the session's.
            density_weight: lambda > 0 asks by the information density H_lower(c) + lambda
                log p(c) instead, nearer the demonstrations given (beyond the paper;
                docs/method.md, Sec. 11); recorded in history.json.

        Returns:
            the context (D_c,), inside the box; with ``count`` > 1 the contexts (q, D_c) in the
            order they were chosen (history.json records them, the figure the first).

        Raises:
            ValueError: fewer than 2 demonstrations, a bad argument or an unreadable
                history.json (checked first); nothing is written.
        """
        if method not in ("grid", "continuous"):
            raise ValueError(f"method must be 'grid' or 'continuous', got {method!r}")
        if n_starts is not None:
            check_int("n_starts", n_starts, 1)
        check_int("count", count, 1)
        lam = check_density_weight(density_weight)
        seed = self._seed(seed)
        grid = self.grid(grid_size)
        self.history()  # before the figure: a history.json that cannot be updated stops here
        demos = self._load()
        model = self._fit(demos, seed)
        values, metrics = self._metrics(model, grid)
        ask = model.next_contexts if count > 1 else lambda _, **kw: model.next_context(**kw)[None]
        if method == "grid":
            found = ask(count, grid=grid, density_weight=lam or None)
            # the grid points themselves in float64 (the model computes in float32, whose
            # rounding could step outside the box)
            contexts = grid[[int(np.argmin(np.sum((grid - f) ** 2, axis=1))) for f in found]]
        else:
            found = ask(
                count,
                bounds=self.bounds,
                n_starts=n_starts,
                random_state=seed,
                density_weight=lam or None,
            )
            contexts = np.clip(found, self.bounds[:, 0], self.bounds[:, 1])
        context = contexts[0]
        n = len(model.contexts_)
        entry = {
            "n_demonstrations": n,
            "time": _now(),
            "method": method,
            "seed": seed,
            "grid_points": len(grid),
            "next_context": context.tolist(),
            "next_entropy": _finite_or_none(float(model.epistemic_entropy(context[None])[0])),
            "mean_precision_prior": model.mean_precision_prior_,  # beta_0 used (Sec. 13)
            **metrics,
            "fingerprint": self._fingerprint(demos, seed),
        }
        if count > 1:
            entry["next_contexts"] = contexts.tolist()
        if lam:
            entry["density_weight"] = lam
        if plot:
            figure = self.path / FIGURE_DIR / f"next_{n:04d}"
            fig = plotting.plot_next_request(
                model, grid, values, context, self.bounds, self.context_names
            )
            plotting.save_figure(fig, figure, formats=("png",))
            entry["figure"] = f"{FIGURE_DIR}/next_{n:04d}.png"
        with self._locked():
            history = [h for h in self.history() if h.get("fingerprint") != entry["fingerprint"]]
            io.save_json(self.path / HISTORY_FILE, [*history, entry])
        return context if count == 1 else contexts

    def predict(
        self,
        context: Any,
        out: str | os.PathLike | None = None,
        plot: bool = True,
        seed: int | None = None,
        prediction: str = "mixture_mean",
        overwrite: bool = False,
    ) -> Prediction:
        """The predicted trajectory distribution at ``context`` (D_c,).

        ``prediction`` is :class:`BayesianProMP`'s: ``"mixture_mean"`` (the whole conditional
        mixture) or ``"top_component"`` (its component of largest weight at ``context``).
        An existing ``out`` (or its ``.png``) is replaced only with ``overwrite``; inside the
        session folder only ``predictions/`` may be written.

        With ``out`` (a ``.csv`` path) it writes the CSV (columns ``step``, then for each
        dimension ``<name>``, ``<name>_aleatoric_std``, ``<name>_epistemic_std``) and, with
        ``plot``, the same name with ``.png``: the mean with +-2 std bands and the
        demonstrations.

        Returns:
            :class:`Prediction` (mean, aleatoric_std, epistemic_std), each (T, D).

        Raises:
            ValueError: a bad context or fewer than 2 demonstrations; nothing is written.
        """
        c = self.check_context(context)
        check_prediction(prediction)
        if out is not None:
            self._check_output(Path(out), plot, overwrite)
        model = copy.copy(self.fit(seed)).set_params(prediction=prediction)  # cache untouched
        dist = model.predict_distribution(c[None])
        pred = Prediction(dist.mean[0], dist.aleatoric_std[0], dist.epistemic_std[0])
        if out is not None:
            out = Path(out)
            write_prediction_csv(out, pred, self.dim_names)
            if plot:
                _, demos = self.demonstrations()
                title = describe_context(self.context_names, c)
                fig = plotting.plot_prediction(pred, demos, self.dim_names, title)
                plotting.save_figure(fig, out.with_suffix(""), formats=("png",))
        return pred

    def _check_output(self, out: Path, plot: bool, overwrite: bool) -> None:
        """ValueError unless ``out`` (and its plot) may be written: outside the session's own
        files, and new unless ``overwrite``."""
        if out.suffix.lower() != ".csv":
            raise ValueError(f"the prediction file must end in .csv, got {out}")
        targets = [out, out.with_suffix(".png")] if plot else [out]
        own = self.path.resolve()
        for t in targets:
            where = t.resolve()
            if where.is_relative_to(own) and not where.is_relative_to(own / PREDICTION_DIR):
                raise ValueError(
                    f"{t} is inside the session folder: predictions go to {own / PREDICTION_DIR} "
                    "or outside the session"
                )
            if t.exists() and not overwrite:
                raise ValueError(f"{t} exists: pass --force (overwrite=True) to replace it")

    # -- status --------------------------------------------------------------------------------

    def history(self) -> list[dict]:
        """The recorded uncertainty metrics, one entry per ``next`` and data state ([] without
        history.json).

        Raises:
            ValueError: history.json is unreadable, or holds something other than a list of
                objects (the message names the file).
        """
        file = self.path / HISTORY_FILE
        try:
            history = io.load_json(file)
        except FileNotFoundError:
            return []
        except (OSError, ValueError) as err:
            raise ValueError(f"cannot read {file}: {err}") from err
        if not isinstance(history, list) or not all(isinstance(h, dict) for h in history):
            what = (
                f"a JSON {type(history).__name__}"
                if not isinstance(history, list)
                else "a list with an entry that is not an object"
            )
            raise ValueError(
                f"{file} holds {what}, not the list of entries `next` writes; "
                "move it away to start a new history"
            )
        return history

    def status(self, grid_size: int | None = None) -> dict:
        """Where the session stands (JSON-ready; writes nothing).

        Returns a dict with ``n_demonstrations``, ``ids`` and ``contexts`` (N lists) of the
        readable demonstrations, ``n_steps``,
        ``mean_entropy`` (H_lower averaged over the grid of the box), ``max_entropy`` and
        ``most_uncertain`` (its argmax; None for these three below 2 demonstrations),
        ``history`` (metrics after each ``next``), ``index_current`` and ``damaged``
        (unreadable or invalid demonstration files: id, file, reason). The metrics of the
        last ``next`` are reused when the data have not changed since. With a damaged file the
        healthy demonstrations are still listed and no model is fitted (every fit would stop
        on it until it is removed).
        """
        demos, damaged = self._load_healthy()
        seed = self.settings["seed"]
        grid = self.grid(grid_size)
        out: dict[str, Any] = {
            "path": str(self.path),
            "n_demonstrations": len(demos),
            "context_names": self.context_names,
            "bounds": self.settings["bounds"],
            "dim_names": self.dim_names,
            "n_steps": self.n_steps(demos),
            "ids": [d["id"] for d in demos],
            "contexts": [d["context"].tolist() for d in demos],
            "mean_entropy": None,
            "max_entropy": None,
            "most_uncertain": None,
            "history": self.history(),
            "index_current": self.index_is_current(),
            "damaged": damaged,
        }
        if len(demos) >= 2 and not damaged:
            key = self._fingerprint(demos, seed)
            cached = [
                h
                for h in out["history"]
                if h.get("fingerprint") == key and h.get("grid_points") == len(grid)
            ]
            if cached:
                metrics = {
                    k: cached[-1][k] for k in ("mean_entropy", "max_entropy", "most_uncertain")
                }
            else:
                metrics = self._metrics(self._fit(demos, seed), grid)[1]
            out.update(metrics)
        return out
