"""Trajectory files a teacher hands to a session and the prediction files it writes.

* :func:`load_trajectory_file` -- one demonstration from a CSV (optional header naming the
  dimensions, in any order) or an NPY file: a regular file (after symbolic links) of at most
  :data:`MAX_FILE_BYTES`.
* :func:`write_prediction_csv` -- a predicted trajectory distribution as CSV, atomically.
"""

from __future__ import annotations

import csv
import io as _io
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bpromp_jax import io

if TYPE_CHECKING:
    from bpromp_jax.predictive import Prediction

#: the largest demonstration file :func:`load_trajectory_file` reads (256 MiB, some 33 million
#: float64 values in an NPY file); a larger file is refused before it is opened
MAX_FILE_BYTES = 256 * 2**20


def _file_kind(mode: int) -> str:
    """What a file that is not a regular one is, in words (for messages)."""
    for test, kind in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a named pipe (FIFO)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return "not a regular file"


def _check_regular(path: Path, st: os.stat_result) -> None:
    """ValueError unless ``st`` is a regular file of at most :data:`MAX_FILE_BYTES`."""
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(
            f"{path} is {_file_kind(st.st_mode)}, not a regular file: save the demonstration "
            "to a .csv or .npy file and add that"
        )
    if st.st_size > MAX_FILE_BYTES:
        raise ValueError(
            f"{path} has {st.st_size} bytes, beyond the limit of {MAX_FILE_BYTES} "
            f"({MAX_FILE_BYTES // 2**20} MiB) for a demonstration file: record it at a lower "
            "rate or in fewer samples"
        )


def _read_bytes(path: Path) -> bytes:
    """The bytes of ``path``, a regular file (symbolic links followed) of at most
    :data:`MAX_FILE_BYTES`: checked by ``os.stat`` before it is opened (a FIFO or a device is
    never opened), and again on the open file, of which at most the limit is read."""
    try:
        _check_regular(path, os.stat(path))
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as err:  # missing, unreadable, a loop of links
        raise ValueError(f"cannot read {path}: {err}") from err
    with os.fdopen(fd, "rb") as f:
        _check_regular(path, os.fstat(f.fileno()))  # replaced between stat and open
        data = f.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:  # grew after the check
        raise ValueError(f"{path} is beyond the limit of {MAX_FILE_BYTES} bytes")
    return data


def _read_npy(path: Path, data: bytes) -> np.ndarray:
    """The array of an NPY file's bytes (no pickles); ValueError naming ``path`` for anything
    else (empty, truncated, an NPZ archive or another file with the .npy suffix)."""
    if data[:4] == b"PK\x03\x04":
        raise ValueError(
            f"cannot read {path}: it is an NPZ archive (several arrays), not an NPY file; "
            "save the trajectory alone with numpy.save"
        )
    if not data.startswith(b"\x93NUMPY"):
        what = "it is empty" if not data else "it does not start with the NPY signature"
        raise ValueError(f"cannot read {path}: {what}, not an NPY file (write it with numpy.save)")
    try:
        return np.lib.format.read_array(_io.BytesIO(data), allow_pickle=False)
    except (ValueError, EOFError, OSError, TypeError) as err:  # truncated, pickled, bad header
        raise ValueError(
            f"cannot read {path}: a damaged NPY file ({' '.join(str(err).split())}); "
            "write it again with numpy.save"
        ) from None


def load_trajectory_file(path: str | os.PathLike, dim_names: Sequence[str]) -> np.ndarray:
    """Read one demonstration from a CSV or NPY file; (T_i, D) float64.

    CSV: comma-separated, one row per time step. A first row that holds exactly ``dim_names``
    (in any order: columns are reordered by name) is a header, even where the names are
    numbers (dimensions named ``1``, ``2``: a first row ``1,2`` is their header, not a
    sample); any other first row that is not all numbers is a header that does not name the
    dimensions, an error. Without a header the columns are taken in the order of
    ``dim_names``. NPY: a (T_i, D)
    array, or (T_i,) when D = 1. Shape and value checks are :meth:`TeachingSession.add`'s.

    Only a regular file (symbolic links followed) of at most :data:`MAX_FILE_BYTES` is read: a
    named pipe, a device or a larger file is refused before it is opened.

    Raises:
        ValueError: the file is missing, not a regular file, too large, cannot be read or
            parsed (an empty, truncated or mislabelled NPY file included), or its header does
            not name the dimensions; the message names the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ValueError(f"{path}: unsupported file type {suffix!r} (use .csv or .npy)")
    raw = _read_bytes(path)
    if suffix == ".npy":
        data = _read_npy(path, raw)
    else:
        try:
            text = raw.decode("utf-8-sig")  # spreadsheet programs write a BOM
        except UnicodeDecodeError as err:
            raise ValueError(f"cannot read {path}: not UTF-8 text ({err})") from err
    if suffix == ".npy":
        if not (np.issubdtype(data.dtype, np.floating) or np.issubdtype(data.dtype, np.integer)):
            raise ValueError(f"{path} holds {data.dtype} values; a trajectory is real numbers")
        return np.asarray(data, dtype=float)
    lines = [line for line in text.splitlines() if line.strip()]  # blank lines carry nothing
    if not lines:
        raise ValueError(f"{path} is empty")
    cells = [c.strip() for c in next(csv.reader(lines[:1]))]  # csv: quoted header names
    names = list(dim_names)
    header = cells if sorted(cells) == sorted(names) else None  # by name, not by parsing
    if header is None:
        try:
            [float(c) for c in cells]
        except ValueError:
            raise ValueError(
                f"{path}: the header {cells} must name the dimensions {names} (in any order)"
            ) from None
    rows = lines[0 if header is None else 1 :]
    if not rows:  # a header alone: no samples (rejected by the length check)
        return np.zeros((0, len(cells)))
    try:
        data = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError as err:
        raise ValueError(f"cannot parse {path}: {err}") from err
    if header is None:
        return data
    return data[:, [header.index(n) for n in names]]


def write_prediction_csv(
    path: str | os.PathLike, pred: Prediction, dim_names: Sequence[str]
) -> None:
    """A prediction as CSV (atomic): ``step`` and per dimension mean, aleatoric and epistemic
    standard deviations, at full float64 precision; ``pred``'s arrays are (T, D), one CSV row
    per time step."""
    columns = [np.arange(len(pred.mean))]
    header = ["step"]
    for j, name in enumerate(dim_names):
        columns += [pred.mean[:, j], pred.aleatoric_std[:, j], pred.epistemic_std[:, j]]
        header += [name, f"{name}_aleatoric_std", f"{name}_epistemic_std"]
    buffer = _io.StringIO()
    fmt = ["%d"] + ["%.17g"] * (len(header) - 1)
    np.savetxt(
        buffer,
        np.column_stack(columns),
        fmt=fmt,
        delimiter=",",
        header=",".join(header),
        comments="",
    )
    with io.atomic_write(path, "w") as f:
        f.write(buffer.getvalue())
