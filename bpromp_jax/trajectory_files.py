"""Trajectory files a teacher hands to a session and the prediction files it writes.

* :func:`load_trajectory_file` -- one demonstration from a CSV (optional header naming the
  dimensions, in any order) or an NPY file.
* :func:`write_prediction_csv` -- a predicted trajectory distribution as CSV, atomically.
"""

from __future__ import annotations

import csv
import io as _io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bpromp_jax import io

if TYPE_CHECKING:
    from bpromp_jax.session import Prediction


def load_trajectory_file(path: str | os.PathLike, dim_names: Sequence[str]) -> np.ndarray:
    """Read one demonstration from a CSV or NPY file; (T_i, D) float64.

    CSV: comma-separated, one row per time step. A first row that holds exactly ``dim_names``
    (in any order: columns are reordered by name) is a header, even where the names are
    numbers (dimensions named ``1``, ``2``: a first row ``1,2`` is their header, not a
    sample); any other first row that is not all numbers is a header that does not name the
    dimensions, an error. Without a header the columns are taken in the order of
    ``dim_names``. NPY: a (T_i, D)
    array, or (T_i,) when D = 1. Shape and value checks are :meth:`TeachingSession.add`'s.

    Raises:
        ValueError: the file cannot be read or parsed, or its header does not name the
            dimensions.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npy"):
        raise ValueError(f"{path}: unsupported file type {suffix!r} (use .csv or .npy)")
    try:
        if suffix == ".npy":
            data = np.load(path, allow_pickle=False)
        else:
            text = path.read_text(encoding="utf-8-sig")  # spreadsheet programs write a BOM
    except (OSError, ValueError, TypeError) as err:  # missing, unreadable, not an .npy
        raise ValueError(f"cannot read {path}: {err}") from err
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
