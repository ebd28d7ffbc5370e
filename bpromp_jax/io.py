"""Atomic file writes: a crash leaves either the old file or the new one, never half of one.

Every file bpromp-jax writes (experiment checkpoints and results, session demonstrations,
databases) goes through :func:`atomic_write`: the bytes go to a temporary file in the same
folder, are flushed and fsynced, then ``os.replace`` (atomic on POSIX and Windows) puts it in
place and the folder is fsynced (on POSIX), so that an acknowledged write survives a power loss.
The file gets the mode an ``open`` would give it (0666 less the process's umask). Temporary
files a killed write left behind (``.NAME.<random>.tmp``, older than :data:`STALE_TEMP_SECONDS`)
are removed by the next write of the same target.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

#: age (seconds) beyond which a target's temporary file is taken for one a killed write left:
#: a live writer's is younger (its time stamp moves with each write, and it is renamed once its
#: bytes are fsynced)
STALE_TEMP_SECONDS = 60.0


def _read_umask() -> int:
    """The process's umask, changing nothing: Linux reports it in /proc/self/status."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return -1


def _umask_by_setting() -> int:
    """The umask read by setting it and putting it back (not thread-safe: other threads'
    files made in between would get the umask 0); used once, at import, where /proc is
    missing."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: the umask at import, for systems without /proc/self/status (there a later os.umask call is
#: not followed)
_IMPORT_UMASK = _read_umask()
if _IMPORT_UMASK < 0:  # pragma: no cover (not Linux)
    _IMPORT_UMASK = _umask_by_setting()


def file_mode() -> int:
    """The mode of a new file: 0666 less the umask (read at each call on Linux, at import
    elsewhere)."""
    mask = _read_umask()
    return 0o666 & ~(_IMPORT_UMASK if mask < 0 else mask)


def _remove_stale_temporaries(path: Path) -> None:
    """Delete the temporary files of ``path`` (``.NAME.<random>.tmp``, :func:`atomic_write`'s)
    last modified more than :data:`STALE_TEMP_SECONDS` ago; other files are left alone."""
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.[A-Za-z0-9_]+\.tmp$")
    cutoff = time.time() - STALE_TEMP_SECONDS
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    for entry in entries:
        if not pattern.match(entry.name):
            continue
        with contextlib.suppress(OSError):  # gone already, or not ours to remove
            if entry.is_file(follow_symlinks=False) and entry.stat().st_mtime < cutoff:
                os.unlink(entry.path)


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on success it replaces ``path`` atomically,
    with the mode 0666 less the umask (:func:`file_mode`).

    On an exception the temporary file is removed and ``path`` is untouched. Stale temporary
    files of ``path`` (:func:`_remove_stale_temporaries`) are removed first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())  # mkstemp makes it private
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_folder(path.parent)


def _fsync_folder(folder: Path) -> None:
    """Flush the folder's entry for the renamed file, so that the write survives a power loss
    (POSIX; Windows has no directory handles to flush)."""
    if os.name != "posix":  # pragma: no cover
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_npz(path: str | os.PathLike, arrays: Mapping[str, Any], compressed: bool = True) -> None:
    """Write ``arrays`` as one ``.npz`` file, atomically."""
    buffer = io.BytesIO()
    save = np.savez_compressed if compressed else np.savez
    save(buffer, **{k: np.asarray(v) for k, v in arrays.items()})
    with atomic_write(path) as f:
        f.write(buffer.getvalue())


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (no pickles)."""
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def save_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_write(path, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True)
        f.write("\n")


def load_json(path: str | os.PathLike) -> Any:
    """The object a JSON file holds (what :func:`save_json` wrote)."""
    with open(path) as f:
        return json.load(f)


class FolderInUse(RuntimeError):
    """Another process holds the folder's lock (:func:`folder_lock`)."""


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, name: str = ".lock") -> Iterator[None]:
    """Hold an exclusive, non-blocking lock (POSIX ``flock``) on ``folder``/``name`` while the
    block runs: a second process that asks for it raises :class:`FolderInUse` at once instead
    of writing the same files. The lock goes with the process, however it ends (kill -9
    included); the lock file stays and is reused. Where ``flock`` is missing, nothing is
    locked."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover (not POSIX)
        yield
        return
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / name, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            message = f"{folder} is in use by another process (a run still writing it)"
            raise FolderInUse(message) from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
