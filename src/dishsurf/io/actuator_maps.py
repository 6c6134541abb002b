"""Per-actuator input files: the reference map (absolute state) and current positions.

Both are CSV with a header: ``id`` and one value column in mm (``deviation_mm`` for a
reference map, ``position_mm`` for positions), ids as in ``actuators.csv``
(``B<boundary>-<index>``). Comment lines ``# key=value`` carry metadata; a reference
map should give ``elevation_deg`` and ``time_utc`` of its measurement.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError

__all__ = ["read_actuator_values"]


def read_actuator_values(path, ids, *, column):
    """Read one value per actuator (mm in the file, m returned) and the file's metadata.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    ids : sequence of str
        Every actuator id of the telescope, in order.
    column : str
        The value column, e.g. ``"deviation_mm"``.

    Returns
    -------
    values_m : (A,) ndarray
        In the order of ``ids``.
    meta : dict
        ``key: value`` strings from ``# key=value`` comment lines.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such file: {p}")
    meta, lines = {}, []
    for line in p.read_text(encoding="utf-8").splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition("=")
            if value:
                meta[key.strip()] = value.strip()
        elif line.strip():
            lines.append(line)
    reader = csv.DictReader(lines)
    if (
        reader.fieldnames is None
        or "id" not in reader.fieldnames
        or column not in reader.fieldnames
    ):
        raise InputError(f"{p.name}: expected a header with 'id' and '{column}'")
    index = {k: i for i, k in enumerate(ids)}
    values = np.full(len(ids), np.nan)
    for n, row in enumerate(reader, start=2):
        if row["id"] not in index:
            raise InputError(f"{p.name} row {n}: unknown actuator id {row['id']!r}")
        try:
            values[index[row["id"]]] = float(row[column]) * 1e-3
        except (TypeError, ValueError):
            raise InputError(
                f"{p.name} row {n}: {column} is {row[column]!r}, expected a number"
            ) from None
    missing = int(np.isnan(values).sum())
    if missing:
        raise InputError(f"{p.name}: {missing} of {len(ids)} actuators have no {column}")
    return values, meta
