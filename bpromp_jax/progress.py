"""Progress of the work inside a run, reported where it is done and shown where it is watched.

A simulator calls :func:`report` with the number of pours (or any units of work) it has just
finished; :func:`experiment.run <bpromp_jax.experiment.run>` installs a sink for the duration
of a run (:func:`reporting`), its progress bar of pours. Without a sink a report does nothing,
so a simulator reports unconditionally and costs nothing outside a run.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator

_sink: contextvars.ContextVar[Callable[[int], object] | None] = contextvars.ContextVar(
    "bpromp_jax_progress_sink", default=None
)


def report(n: int) -> None:
    """``n`` more units of work are finished (no-op without a sink)."""
    sink = _sink.get()
    if sink is not None:
        sink(int(n))


def active() -> bool:
    """Whether a sink listens (a simulator may then cut its batches finer to report)."""
    return _sink.get() is not None


@contextlib.contextmanager
def reporting(sink: Callable[[int], object]) -> Iterator[None]:
    """Send the reports made inside the block to ``sink`` (e.g. ``tqdm.update``)."""
    token = _sink.set(sink)
    try:
        yield
    finally:
        _sink.reset(token)
