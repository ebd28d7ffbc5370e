"""A stall watchdog: run a command in a child process, restart it when its progress file stops
changing.

:func:`bpromp_jax.experiment.run` with ``stall_timeout`` runs the experiment this way: the child
checkpoints after every evaluation, and a restarted child resumes from the checkpoint, so the
results are those of an uninterrupted run. The safety net is for the XLA:CPU batched-LAPACK
deadlock (:mod:`bpromp_jax.runtime`), where a process sleeps forever without an error.
"""

from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

#: the default allowance per pour of one evaluation: 4x what a pour takes on 2 MuJoCo C threads
#: (benchmarks/RESULTS.md), so that only a hang, never a large evaluation, trips it
STALL_S_PER_POUR = 2.0
#: the least default allowance, s
STALL_MIN_S = 900.0


def allowance(pours: int) -> float:
    """The default stall timeout (s) of a run whose evaluations pour ``pours`` times each."""
    return max(STALL_MIN_S, STALL_S_PER_POUR * pours)


def check_stall_timeout(stall_timeout: float | None) -> float | None:
    """``stall_timeout`` as a float, None kept; ValueError unless a finite number >= 0 (0 and
    None: no watchdog)."""
    if stall_timeout is None:
        return None
    try:
        value = float(stall_timeout)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(stall_timeout, bool) or not (math.isfinite(value) and value >= 0):
        raise ValueError(
            f"stall_timeout must be a finite number >= 0 (0: none), got {stall_timeout!r}"
        )
    return value


def _mtime(path: Path) -> int | None:
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return None


def _die_with_parent() -> Callable[[], object] | None:
    """A ``preexec_fn`` that has Linux kill the child when its parent dies (a kill -9 of the
    watchdog must not leave its child writing the run's folder), or None where ``prctl`` is
    missing; elsewhere the folder lock of ``experiment.run`` keeps a second run out. libc is
    loaded here, in the parent: the forked child only calls it before its exec."""
    import ctypes
    import signal

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # not Linux
        return None
    kill = int(signal.SIGKILL)
    return lambda: prctl(1, kill)  # PR_SET_PDEATHSIG


def supervise(
    cmd: Sequence[str],
    checkpoint: str | Path,
    stall_s: float,
    max_restarts: int = 5,
    poll_s: float = 2.0,
    env: Mapping[str, str] | None = None,
) -> int:
    """Run ``cmd`` (with environment ``env``; None: this process's); when ``checkpoint`` has not
    changed for ``stall_s`` seconds, kill it and run it again (a command that resumes from the
    checkpoint then ends as an uninterrupted one would). Returns the command's exit status (1
    after ``max_restarts`` restarts)."""
    checkpoint = Path(checkpoint)
    for attempt in range(max_restarts + 1):
        proc = subprocess.Popen(list(cmd), preexec_fn=_die_with_parent(), env=env)
        stamp, last = _mtime(checkpoint), time.monotonic()
        while proc.poll() is None:
            time.sleep(poll_s)
            now = _mtime(checkpoint)
            if now != stamp:
                stamp, last = now, time.monotonic()
            elif time.monotonic() - last > stall_s:
                proc.kill()
                proc.wait()
                break
        else:
            return proc.returncode
        print(
            f"no evaluation finished in {stall_s:.0f} s (the XLA CPU hang of the README): "
            f"restarting from the checkpoint ({attempt + 1}/{max_restarts})",
            file=sys.stderr,
        )
    return 1


class ChildError(RuntimeError):
    """The traceback of an exception the child raised: the cause of its re-raise in the
    parent (:func:`raise_recorded`)."""


def record_exception(path: str | Path, error: BaseException) -> None:
    """In the child: write ``error`` (its class, message and traceback) to ``path`` as JSON,
    for the parent's :func:`raise_recorded`."""
    cls = type(error)
    record = {
        "module": cls.__module__,
        "name": cls.__qualname__,
        "message": str(error),
        "traceback": "".join(traceback.format_exception(error)),
    }
    Path(path).write_text(json.dumps(record))


def raise_recorded(path: str | Path) -> None:
    """In the parent: raise the exception the child recorded at ``path`` (nothing if none),
    as its own class where that class can be imported and built from the message, else as a
    RuntimeError; the child's traceback is its cause (:class:`ChildError`)."""
    path = Path(path)
    if not path.exists():
        return
    record = json.loads(path.read_text())
    message = record["message"]
    try:
        cls = getattr(importlib.import_module(record["module"]), record["name"])
        error = cls(message) if issubclass(cls, Exception) else None
    except Exception:  # a class that cannot be rebuilt here
        error = None
    if error is None:
        error = RuntimeError(f"{record['module']}.{record['name']}: {message}")
    raise error from ChildError(record["traceback"])
