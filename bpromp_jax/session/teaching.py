"""The teaching logic of a session (paper Sec. V-B, Algorithm 1 with a real teacher): checking
what a teacher gives, fitting the model once per set of demonstrations, choosing the next
context and recording the uncertainty after each request, predicting, and the status report.

The folder's files are :mod:`bpromp_jax.session.folder`'s (demonstrations, index, lock) and
:mod:`bpromp_jax.session.settings`' (session.json); this module adds ``history.json`` and the
fitted model ``model.npz`` (a cache). It writes no figure and no prediction file: it returns
what they are drawn from (:class:`Request`, :class:`Prediction`), and the console script
(:mod:`bpromp_jax.cli`) writes them.

Bad input, a damaged session included, raises :class:`ValueError` before anything is written.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from sklearn.utils import check_array

from bpromp_jax import io, promp, saving
from bpromp_jax.acquisition import box_grid
from bpromp_jax.bayesian_promp import BayesianProMP
from bpromp_jax.predictive import Prediction, check_prediction
from bpromp_jax.session.folder import DEMO_DIR, INDEX_FILE, Demonstration, DemonstrationFolder
from bpromp_jax.session.settings import (
    FORMAT,
    MAX_ABS_VALUE,
    MAX_STEPS,
    SETTINGS_FILE,
    VERSION,
    check_grid_size,
    check_settings,
    default_grid_size,
    now,
    read_settings,
)
from bpromp_jax.validation import check_density_weight, check_int, check_seed, real_array

HISTORY_FILE = "history.json"
MODEL_FILE = "model.npz"  # the fitted model, keyed by what it was fitted on (bpromp_jax.saving)

#: tolerance of the duplicate check (relative, absolute), about float32 round-off
DUPLICATE_RTOL, DUPLICATE_ATOL = 1e-6, 1e-9


def _finite_or_none(x: float) -> float | None:
    """JSON has no NaN / inf."""
    return float(x) if math.isfinite(x) else None


def _duplicate_of(demos: Sequence[Demonstration], c: np.ndarray, tr: np.ndarray) -> int | None:
    """The id of the first of ``demos`` with context ``c`` and trajectory ``tr`` (same length,
    values within ``DUPLICATE_RTOL`` / ``DUPLICATE_ATOL``), or None."""
    for d in demos:
        if (
            d.trajectory.shape == tr.shape
            and np.allclose(d.context, c, rtol=DUPLICATE_RTOL, atol=DUPLICATE_ATOL)
            and np.allclose(d.trajectory, tr, rtol=DUPLICATE_RTOL, atol=DUPLICATE_ATOL)
        ):
            return d.id
    return None


class Request(NamedTuple):
    """What :meth:`TeachingSession.request` chose and what it chose from (a Fig. 7 map is
    drawn from it: :func:`bpromp_jax.plotting.plot_next_request`)."""

    contexts: np.ndarray  # (q, D_c) the contexts to demonstrate, in the order chosen
    grid: np.ndarray  # (G, D_c) the entropy grid over the box
    entropy: np.ndarray  # (G,) H_lower at each grid point
    model: BayesianProMP  # the model fitted to the demonstrations
    entry: dict  # what history.json recorded for it


class TeachingSession:
    """A teaching session stored in a folder::

        SESSION/
          session.json      settings: context names and box, dimension names, seed, grid and
                            the estimator's parameters (bpromp_jax.session.settings)
          demos/0000.npz    one self-describing file per demonstration
          index.json        list of the demonstrations (bpromp_jax.session.folder)
          history.json      the model's uncertainty after each request (mean epistemic entropy)
          model.npz         the fitted model, kept until the demonstrations change (a cache)
          figures/          written by the console script: next_<N>.png (Fig. 7 maps)
          predictions/      written by the console script: CSV files and their plots

    Make one with :meth:`create`, reopen it with :meth:`open`. A robot program runs::

        session = TeachingSession.open("pouring")
        while len(session) < 22:
            context = session.next()             # (D_c,) where the model is most uncertain
            trajectory = record_demonstration(context)   # (T_i, D), any length
            session.add(context, trajectory)

    Attributes:
        path: the session folder.
        settings: the contents of ``session.json``, checked and normalised
            (:func:`~bpromp_jax.session.settings.read_settings`; do not modify).
        folder: its :class:`DemonstrationFolder`.
    """

    def __init__(self, path: str | os.PathLike, settings: dict):
        self.path = Path(path)
        self.settings = settings
        self.folder = DemonstrationFolder(
            self.path,
            settings["context_names"],
            settings["bounds"],
            settings["dim_names"],
            lock_file=self.path / SETTINGS_FILE,  # never rewritten
        )
        self._model_cache: tuple[str, BayesianProMP] | None = None

    # -- creating and opening ----------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        context_names: Sequence[str],
        bounds: Any,
        dim_names: Sequence[str],
        *,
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
            seed: seeds the BGMM initialisation and the continuous search.
            grid_size: points per context axis of the entropy grid (None:
                :func:`default_grid_size`); the grid, ``grid_size ** D_c`` points, holds at
                most :data:`MAX_GRID_POINTS`.
            min_samples: the fewest samples a demonstration may have (at least 2).
            **estimator_params: :class:`BayesianProMP` parameters but ``context_bounds`` and
                ``random_state`` (the session's box and seed), stored in full with the
                estimator's defaults for the rest. E.g. ``n_steps``: T, the length every
                demonstration is aligned to by linear interpolation, at most
                :data:`MAX_STEPS`, None: the longest demonstration so far; ``n_basis``,
                ``context_std``, ``weight_std``, ``n_components``; ``ridge`` > 0: regularised
                weights, for demonstrations of fewer time steps than basis functions;
                ``mean_precision_prior="auto"``: beta_0 chosen by the data at each fit
                (docs/method.md Sec. 13; history.json records the value used); ``strategy``:
                a registered name or an import path.
            The names must be unique and hold no comma, double quote or control character
            (they head the columns of CSV files); every bound lies within
            :data:`MAX_ABS_VALUE` in magnitude.

        Raises:
            ValueError: bad settings or an existing, non-empty folder (nothing is written).
            OSError: a file cannot be written; the files and folders this call made are
                removed again.
        """
        path = Path(path)
        checked = check_settings(
            {
                "context_names": context_names,
                "bounds": bounds,
                "dim_names": dim_names,
                "min_samples": min_samples,
                "seed": seed,
                "grid_size": grid_size,
                "estimator": estimator_params,
            },
            strict=False,
        )
        settings = {"format": FORMAT, "version": VERSION, "created": now(), **checked}
        try:
            json.dumps(settings)
        except TypeError as err:
            raise ValueError(f"estimator parameters must be JSON values: {err}") from err
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ValueError(f"{path} already exists and is not an empty folder")
        made = [p for p in (*reversed(path.parents), path) if not p.exists()]
        session = cls(path, settings)
        try:
            (path / DEMO_DIR).mkdir(parents=True, exist_ok=True)
            session.folder.write_index([])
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
        return session

    @classmethod
    def open(cls, path: str | os.PathLike) -> TeachingSession:
        """Open an existing session folder (reads only).

        Every setting is checked as :meth:`create` checks it (the names must be the strings
        ``create`` writes, the numbers numbers); the file is never rewritten.

        Raises:
            ValueError: not a session folder, an unknown format version, or a bad setting (the
                message names the file and the key).
        """
        return cls(Path(path), read_settings(Path(path)))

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
        """The ridge term of the weight least squares (0: none)."""
        return float(self.settings["estimator"]["ridge"])

    def _too_few_steps(self, n_steps: int | None) -> str | None:
        """Why the weights cannot be fitted at T = ``n_steps`` (fewer time steps than basis
        functions without a ridge, :func:`bpromp_jax.promp.fit_weights`), or None."""
        m = self.settings["estimator"]["n_basis"]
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
        """An unfitted :class:`BayesianProMP` with the session's settings: its stored
        parameters, the session's box, the seed (None: the session's) and ``n_steps`` (None:
        :meth:`n_steps`)."""
        return BayesianProMP(
            **{
                **self.settings["estimator"],
                "n_steps": self.n_steps() if n_steps is None else n_steps,
                "context_bounds": self.bounds,
                "random_state": self._seed(seed),
            }
        )

    # -- demonstrations ------------------------------------------------------------------------

    def __len__(self) -> int:
        """The number of demonstrations."""
        return len(self.folder)

    def n_steps(self, demos: Sequence[Demonstration] | None = None) -> int | None:
        """T: the setting, or the longest demonstration (None while there is none)."""
        if self.settings["estimator"]["n_steps"] is not None:
            return int(self.settings["estimator"]["n_steps"])
        demos = self.folder.load() if demos is None else demos
        return max((len(d.trajectory) for d in demos), default=None)

    def demonstration_ids(self) -> list[int]:
        """Ids of the demonstrations (their file numbers), in order."""
        return self.folder.ids()

    def demonstrations(self, raw: bool = False) -> tuple[np.ndarray, np.ndarray | list[np.ndarray]]:
        """The demonstrations, in the order they were added.

        Returns:
            contexts (N, D_c) and trajectories (N, T, D) aligned to :meth:`n_steps` by linear
            interpolation; with ``raw=True`` the trajectories as recorded, a list of (T_i, D).
        """
        demos = self.folder.load()
        contexts = np.array([d.context for d in demos]).reshape(len(demos), self.n_context)
        raw_tr = [d.trajectory for d in demos]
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

    def find_duplicate(self, context: Any, trajectory: Any) -> int | None:
        """The id of a stored demonstration with the same context and the same trajectory
        (same length, values within ``DUPLICATE_RTOL`` / ``DUPLICATE_ATOL``), or None."""
        c, tr = self.check_context(context), self.check_trajectory(trajectory)
        return _duplicate_of(self.folder.load(), c, tr)

    def add(
        self,
        context: Any,
        trajectory: Any,
        allow_duplicate: bool = False,
        source: str = "",
    ) -> int:
        """Store one demonstration; returns its id, its file number (one more than the
        largest id present, 0 for the first).

        Every check runs before the first write: the context, the trajectory, a duplicate and
        the session's own files (a damaged demonstration file stops it). Without ``n_steps``
        the trajectory may have at most :data:`MAX_STEPS` samples and, without a ridge, the
        longest demonstration (this one included) must have at least ``n_basis`` samples, or
        no fit could determine the weights. :meth:`DemonstrationFolder.store` writes it (the
        demonstration file, then the index; an index that cannot be written takes the file
        back).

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
        problem = self.folder.problem(c, tr)  # what the loader would refuse (none after checks)
        if problem is not None:
            raise ValueError(f"the demonstration {problem}")
        where = f"{source}: " if source else ""
        if self.settings["estimator"]["n_steps"] is None and len(tr) > MAX_STEPS:
            raise ValueError(
                f"{where}the trajectory has {len(tr)} samples, beyond the limit of {MAX_STEPS} "
                "time steps (MAX_STEPS) that a session without --steps aligns its "
                "demonstrations to; record it at a lower rate, or make the session with "
                "`bpromp-jax init --steps T`"
            )
        with self.folder.locked():
            demos, damaged = self.folder.scan()
            if damaged:  # every later load would stop on it: store nothing
                raise ValueError(damaged[0].reason)
            longest = max([len(tr), *(len(d.trajectory) for d in demos)])
            longest = self.settings["estimator"]["n_steps"] or longest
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
                        f"the same demonstration is already stored as {self.folder.describe(dup)} "
                        "(allow_duplicate=True, or --allow-duplicate, adds it again)"
                    )
            return self.folder.store(demos, c, tr, source)

    def remove(self, demo_id: int) -> None:
        """Delete demonstration ``demo_id`` (its file, readable or damaged) and rewrite the
        index. The other demonstrations keep their ids.

        Raises:
            ValueError: no demonstration has that id.
        """
        demo_id = check_int("demonstration id", demo_id, 0)
        with self.folder.locked():
            self.folder.delete(demo_id)
            self._model_cache = None

    def index_is_current(self) -> bool:
        """Whether index.json lists exactly the demonstration files (False after a crash
        between the two writes of :meth:`add`; the next ``add`` repairs it)."""
        return self.folder.index_is_current()

    # -- the model -----------------------------------------------------------------------------

    def _fingerprint(self, demos: Sequence[Demonstration], seed: int) -> str:
        """A hash of the release, the settings, the seed and the data: equal hashes, equal
        models."""
        from bpromp_jax._version import __version__

        h = hashlib.sha256(f"{__version__} {saving.FORMAT_VERSION}".encode())
        h.update(json.dumps(self.settings, sort_keys=True).encode())
        h.update(str(seed).encode())
        for d in demos:
            h.update(str(d.id).encode())
            h.update(d.context.tobytes())
            h.update(str(d.trajectory.shape).encode())
            h.update(d.trajectory.tobytes())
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
        return self._fit(self.folder.load(), self._seed(seed))

    def _fit(self, demos: Sequence[Demonstration], seed: int) -> BayesianProMP:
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
        contexts = np.array([d.context for d in demos])
        n_steps = self.n_steps(demos)
        problem = self._too_few_steps(n_steps)
        if problem is not None:  # e.g. the one long demonstration was removed
            raise ValueError(f"the longest demonstration has {n_steps} samples, {problem}")
        trajectories = promp.align_trajectories([d.trajectory for d in demos], n_steps)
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

    def request(
        self,
        method: str = "grid",
        grid_size: int | None = None,
        seed: int | None = None,
        n_starts: int | None = None,
        count: int = 1,
        density_weight: float = 0.0,
    ) -> Request:
        """Fit and choose the contexts to demonstrate next (Algorithm 1), and record the
        uncertainty in history.json (one entry per data state and seed: a second request on
        the same demonstrations replaces it).

        The strategy's choice (the paper's: the argmax of the epistemic entropy H_lower) over
        the grid, or by its continuous search in the box. With ``count`` q > 1, q contexts for
        one round of demonstrations (beyond the paper: :meth:`BayesianProMP.next_contexts`,
        the kriging-believer rule: distinct grid points on the grid; in the box nothing but
        the believed demonstrations keeps them apart).

        Args:
            method: "grid" (a grid point) or "continuous" (the strategy's search in the box;
                for the entropy strategy the best of 512 uniform contexts polished by projected
                gradient ascent from it and ``n_starts`` random starts, None: 32).
            grid_size: points per axis of the grid (None: the session's).
            seed: None for the session's.
            count: q, the contexts for one round.
            density_weight: lambda > 0 asks by the information density H_lower(c) + lambda
                log p(c) instead, nearer the demonstrations given (beyond the paper;
                docs/method.md, Sec. 11); recorded in history.json.

        Returns:
            :class:`Request`: the contexts (q, D_c), inside the box, the grid and H_lower on
            it, the fitted model and the history entry.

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
        self.history()  # a history.json that cannot be updated stops here
        demos = self.folder.load()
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
        entry = {
            "n_demonstrations": len(demos),
            "time": now(),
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
        with self.folder.locked():
            history = [h for h in self.history() if h.get("fingerprint") != entry["fingerprint"]]
            io.save_json(self.path / HISTORY_FILE, [*history, entry])
        return Request(contexts, grid, values, model, entry)

    def next(
        self,
        method: str = "grid",
        grid_size: int | None = None,
        seed: int | None = None,
        n_starts: int | None = None,
        count: int = 1,
        density_weight: float = 0.0,
    ) -> np.ndarray:
        """The context to demonstrate next: :meth:`request`'s (same arguments, same record in
        history.json).

        Returns:
            the context (D_c,), inside the box; with ``count`` > 1 the contexts (q, D_c) in the
            order they were chosen.
        """
        contexts = self.request(method, grid_size, seed, n_starts, count, density_weight).contexts
        return contexts[0] if count == 1 else contexts

    def predict(
        self, context: Any, *, seed: int | None = None, prediction: str | None = None
    ) -> Prediction:
        """The predicted trajectory distribution at ``context`` (D_c,).

        ``prediction`` is :class:`BayesianProMP`'s: ``"top_component"`` (the component of
        largest weight at ``context``) or ``"mixture_mean"`` (the whole conditional mixture,
        the paper's reading); None: the session's own setting (``estimator.prediction`` of
        session.json; docs/method.md, Sec. 15).
        :func:`bpromp_jax.trajectory_files.write_prediction_csv` writes it as CSV and
        :func:`bpromp_jax.plotting.plot_prediction` draws it.

        Returns:
            :class:`Prediction` (mean, aleatoric_std, epistemic_std), each (T, D).

        Raises:
            ValueError: a bad context or prediction, or fewer than 2 demonstrations.
        """
        c = self.check_context(context)
        if prediction is None:
            prediction = self.settings["estimator"]["prediction"]
        check_prediction(prediction)
        model = copy.copy(self.fit(seed)).set_params(prediction=prediction)  # cache untouched
        dist = model.predict_distribution(c[None])
        return Prediction(dist.mean[0], dist.aleatoric_std[0], dist.epistemic_std[0])

    # -- status --------------------------------------------------------------------------------

    def history(self) -> list[dict]:
        """The recorded uncertainty metrics, one entry per request and data state ([] without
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
        demos, damaged = self.folder.scan()
        seed = self.settings["seed"]
        grid = self.grid(grid_size)
        out: dict[str, Any] = {
            "path": str(self.path),
            "n_demonstrations": len(demos),
            "context_names": self.context_names,
            "bounds": self.settings["bounds"],
            "dim_names": self.dim_names,
            "n_steps": self.n_steps(demos),
            "ids": [d.id for d in demos],
            "contexts": [d.context.tolist() for d in demos],
            "mean_entropy": None,
            "max_entropy": None,
            "most_uncertain": None,
            "history": self.history(),
            "index_current": self.folder.index_is_current(),
            "damaged": [d._asdict() for d in damaged],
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
