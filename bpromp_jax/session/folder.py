"""The demonstrations of a session on disk: one self-describing file per demonstration
(``demos/NNNN.npz``: context, raw trajectory, when it was added, its source), an index of them
(``index.json``, a cache for people and tools) and the lock writers take.

The demonstration files are the truth: the loader scans ``demos/`` and never reads the index.
:meth:`DemonstrationFolder.store` writes the file first and the index second, so a crash
between the two loses nothing (the next store rewrites the index), and an error while writing
the index removes the file again. Temporary files of an interrupted write start with a dot and
are ignored. A file that cannot be read or does not fit the session is *damaged*:
:meth:`DemonstrationFolder.scan` reports it with the way out (remove it), and
:meth:`DemonstrationFolder.load` stops on it rather than skipping it.

A demonstration's id is its file number: a new one gets one more than the largest id present
(0 for the first). Ids stay with their demonstrations when others are removed.
"""

from __future__ import annotations

import contextlib
import re
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bpromp_jax import io
from bpromp_jax.session.settings import MAX_ABS_VALUE, now

try:  # POSIX advisory locks keep a robot program and the console script from racing
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock
    fcntl = None

DEMO_DIR = "demos"
INDEX_FILE = "index.json"
#: how a session's damage report says to remove demonstration ``{id}`` of folder ``{root}``
SESSION_REMEDY = "remove it with `bpromp-jax remove {root} {id}` (TeachingSession.remove({id}))"
_DEMO_NAME = re.compile(r"^(\d{4}|[1-9]\d{4,})\.npz$")  # exactly the names `store` writes


class Demonstration(NamedTuple):
    """One stored demonstration."""

    id: int
    context: np.ndarray  # (D_c,) float64
    trajectory: np.ndarray  # (T_i, D) float64, as recorded
    added: str  # when it was stored (ISO 8601, UTC)
    source: str  # free text given with it (e.g. the file it came from)


class Damaged(NamedTuple):
    """A demonstration file that cannot be one of the session's demonstrations."""

    id: int
    file: str
    reason: str  # names the id, the file, what is wrong and the command that removes it


class DemonstrationFolder:
    """The ``demos/`` folder and ``index.json`` of the session folder ``root``.

    Args:
        root: the session folder.
        context_names: (D_c,) names of the context's values, in order.
        bounds: (D_c, 2) the box every context lies in.
        dim_names: (D,) names of a trajectory's columns.
        lock_file: the file writers ``flock``; it must exist and never be replaced (a session
            locks its session.json, which is never rewritten).
        remedy: how a damage report says to remove demonstration ``{id}`` (default: the
            console script's ``remove``).
    """

    def __init__(
        self,
        root: Path,
        context_names: Sequence[str],
        bounds: Any,
        dim_names: Sequence[str],
        lock_file: Path,
        remedy: str = SESSION_REMEDY,
    ):
        self.root = Path(root)
        self.remedy = remedy
        self.context_names = list(context_names)
        self.bounds = np.asarray(bounds, dtype=float)
        self.dim_names = list(dim_names)
        self.lock_file = Path(lock_file)

    def file_of(self, demo_id: int) -> Path:
        """The file of demonstration ``demo_id`` (``demos/0003.npz``)."""
        return self.root / DEMO_DIR / f"{demo_id:04d}.npz"

    def describe(self, demo_id: int) -> str:
        """How messages name a demonstration: its id and its file."""
        return f"demonstration {demo_id} ({self.file_of(demo_id)})"

    def files(self) -> list[tuple[int, Path]]:
        """(id, path) of every complete demonstration file, by id."""
        folder = self.root / DEMO_DIR
        if not folder.is_dir():
            return []
        found = []
        for p in folder.iterdir():
            m = _DEMO_NAME.match(p.name)  # interrupted writes (".0003.npz.*.tmp") never match
            if m and p.is_file():
                found.append((int(m.group(1)), p))
        return sorted(found)

    def ids(self) -> list[int]:
        """Ids of the demonstrations (their file numbers), in order."""
        return [i for i, _ in self.files()]

    def __len__(self) -> int:
        return len(self.files())

    def problem(self, c: np.ndarray, tr: np.ndarray) -> str | None:
        """Why a context and a trajectory (float arrays) cannot be one of the session's
        demonstrations (the wrong shapes, fewer than 2 samples, a NaN, an inf or a value beyond
        :data:`MAX_ABS_VALUE`, a context outside the box), or None when they can."""
        n_context, n_dims = len(self.context_names), len(self.dim_names)
        if c.shape != (n_context,) or tr.ndim != 2 or tr.shape[1] != n_dims:
            return (
                f"does not match session.json: context {c.shape}, trajectory {tr.shape} "
                f"(expected ({n_context},) and (T, {n_dims}))"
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

    def scan(self) -> tuple[list[Demonstration], list[Damaged]]:
        """The readable demonstrations, and the damaged files (each reason names the
        demonstration's id and file, and the command that removes it)."""
        demos, damaged = [], []
        for i, p in self.files():
            remedy = self.remedy.format(root=self.root, id=i)
            try:
                arrays = io.load_npz(p)
                c = np.asarray(arrays["context"], dtype=float)
                tr = np.asarray(arrays["trajectory"], dtype=float)
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
                # truncated or not written by us: say which, and how to go on
                reason = (
                    f"{self.describe(i)} is unreadable ({type(err).__name__}: {err}); "
                    f"{remedy} or move it away"
                )
                damaged.append(Damaged(i, str(p), reason))
                continue
            problem = self.problem(c, tr)
            if problem is not None:  # written around the checks of `add`, or edited by hand
                damaged.append(Damaged(i, str(p), f"{self.describe(i)} {problem}; {remedy}"))
                continue
            added, source = str(arrays.get("added", "")), str(arrays.get("source", ""))
            demos.append(Demonstration(i, c, tr, added, source))
        return demos, damaged

    def load(self) -> list[Demonstration]:
        """Every demonstration, by id.

        Raises:
            ValueError: a demonstration file is damaged (the message names it and the command
                that removes it).
        """
        demos, damaged = self.scan()
        if damaged:
            raise ValueError(damaged[0].reason)
        return demos

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """An exclusive lock (POSIX ``flock``) on :attr:`lock_file`."""
        if fcntl is None:  # pragma: no cover
            yield
            return
        with open(self.lock_file, "rb") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def write_index(self, demos: Sequence[Demonstration]) -> None:
        """Write ``index.json``, the list of ``demos`` (atomically)."""
        entries = [
            {
                "id": d.id,
                "file": f"{DEMO_DIR}/{d.id:04d}.npz",
                "context": d.context.tolist(),
                "n_samples": len(d.trajectory),
                "added": d.added,
                "source": d.source,
            }
            for d in demos
        ]
        io.save_json(self.root / INDEX_FILE, {"demonstrations": entries})

    def index_is_current(self) -> bool:
        """Whether index.json lists exactly the demonstration files (False after a crash
        between the two writes of :meth:`store`; the next store repairs it)."""
        try:
            index = io.load_json(self.root / INDEX_FILE)
            listed = [int(e["id"]) for e in index["demonstrations"]]
        except (OSError, ValueError, KeyError, TypeError):
            return False
        return listed == self.ids()

    def store(
        self,
        demos: Sequence[Demonstration],
        context: np.ndarray,
        trajectory: np.ndarray,
        source: str = "",
    ) -> int:
        """Write a new demonstration, context (D_c,) and trajectory (T_i, D); returns its id,
        one more than the largest id present. ``demos`` are the folder's demonstrations
        (loaded under :meth:`locked`, which the caller holds): the index lists them and the
        new one.

        The demonstration file is written first (atomically: from then on it is stored), the
        index second (so it also repairs an earlier crash); when the index cannot be written
        the demonstration file is removed again and the error raised.

        Raises:
            ValueError: a demonstration that the loader would report as damaged
                (:meth:`problem`); nothing is written.
        """
        context = np.asarray(context, dtype=float)
        trajectory = np.asarray(trajectory, dtype=float)
        problem = self.problem(context, trajectory)
        if problem is not None:
            raise ValueError(f"the demonstration {problem}")
        new_id = max(self.ids(), default=-1) + 1
        record = Demonstration(new_id, context, trajectory, now(), str(source))
        file = self.file_of(record.id)
        io.save_npz(
            file, {k: getattr(record, k) for k in ("context", "trajectory", "added", "source")}
        )
        try:
            self.write_index([*demos, record])
        except Exception:  # an error, not a kill: leave the folder as it was
            with contextlib.suppress(OSError):
                file.unlink()
            raise
        return record.id

    def delete(self, demo_id: int) -> None:
        """Delete demonstration ``demo_id``'s file (readable or damaged) and rewrite the index
        (left for the next store while another file is damaged). The caller holds the lock.

        Raises:
            ValueError: no demonstration has that id.
        """
        files = dict(self.files())
        if demo_id not in files:
            raise ValueError(f"{self.root} has no demonstration {demo_id} (ids: {sorted(files)})")
        files[demo_id].unlink()
        with contextlib.suppress(ValueError):  # another damaged file
            self.write_index(self.load())
