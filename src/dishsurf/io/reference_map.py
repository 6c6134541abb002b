"""A reference map with its sigma, and the lineage record of a renewed one.

A reference map is the CSV that ``dishsurf measure --reference-map`` reads
(:mod:`dishsurf.io.actuator_maps`): ``id,deviation_mm`` per actuator, here with a
``sigma_mm`` column beside it and ``# key=value`` lines: ``elevation_deg`` and
``time_utc`` of the reference epoch it describes, its ``reference_content_id`` and,
for a renewed map, ``renewed_from`` (the old reference epoch's content id). The
renewal's record (:func:`renewal_record`) goes beside it as ``<name>.renewal.json``,
written first, so that a renewed map never exists without its lineage.

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> _ = write_reference_map(d / "m.csv", ["A", "B"], np.array([1e-4, -2e-4]),
...                         np.array([1e-5, 1e-5]), meta={"elevation_deg": 50.0})
>>> read_map_sigma(d / "m.csv", ["A", "B"]).round(9).tolist()
[1e-05, 1e-05]
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.io.actuator_maps import read_actuator_values
from dishsurf.io.atomic import write_json, write_text

__all__ = [
    "RENEWAL_FORMAT",
    "lineage_path",
    "read_map_sigma",
    "renewal_record",
    "write_lineage",
    "write_reference_map",
]

RENEWAL_FORMAT = "dishsurf-renewal/1"


def lineage_path(map_path):
    """Where the lineage record of a map goes: ``<stem>.renewal.json`` beside it."""
    p = Path(map_path)
    return p.with_name(p.stem + ".renewal.json")


def _table(path):
    """The non-comment lines' fields, the header first (empty when none or unreadable)."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace", newline="") as fh:
            lines = [x for x in fh if x.strip() and not x.lstrip().startswith("#")]
        return [[f.strip() for f in row] for row in csv.reader(lines)]
    except (OSError, csv.Error):
        return []


def _sigma_column(path):
    """Whether the map has a sigma column with a value (a stroke table's may be all nan)."""
    rows = _table(path)
    cols = [i for i, h in enumerate(rows[0] if rows else []) if h.rpartition("_")[0] == "sigma"]
    if not cols:
        return False
    # An unknown sigma: what a stroke table of a solve without sigmas writes.
    return not all(len(r) > cols[0] and r[cols[0]].lower() == "nan" for r in rows[1:])


def _check_not_old_stroke_table(path):
    """Refuse a stroke table written before ``stroke_sigma_mm`` on axes off the normals.

    Its ``sigma_mm`` was the stroke's, ``1 / |a . n|`` times the deviation's; the
    table itself tells ``a . n`` (``deviation = -stroke (a . n)``), and where that is 1
    (axes along the normals) the two sigmas agree and the file is read as it is.
    """
    rows = _table(path)
    head = rows[0] if rows else []
    if not {"deviation_mm", "stroke_mm"} <= set(head) or "stroke_sigma_mm" in head:
        return
    i, j = head.index("deviation_mm"), head.index("stroke_mm")
    for row in rows[1:]:
        try:
            dev, stroke = float(row[i]), float(row[j])
        except (IndexError, ValueError):
            continue  # the full read names the bad cell
        if stroke != 0 and abs(-dev / stroke - 1.0) > 1e-9:
            where = f" at {row[head.index('id')]}" if "id" in head else ""
            raise InputError(
                f"{Path(path).name}: a stroke table without stroke_sigma_mm, on axes off the "
                f"normals (a . n = {-dev / stroke:.4f}{where}): its sigma_mm is the stroke's, "
                "not the deviation's; write it again with this version"
            )


def read_map_sigma(path, ids, *, accept_units=False):
    """The ``sigma_mm`` (or ``_um``, ``_m``) column of a reference map, m; None without one.

    A stroke table (``actuators.csv``, ``--strokes``) holds the deviation's sigma in
    ``sigma_mm`` and the stroke's in ``stroke_sigma_mm``; one written before that
    column, whose ``sigma_mm`` is the stroke's, is refused where the two differ (axes
    off the normals) and read where they agree.

    Parameters
    ----------
    path : str or Path
        The map (read in full by :func:`~dishsurf.io.actuator_maps.read_actuator_values`).
    ids : sequence of str
        Every actuator id of the telescope, in order.
    accept_units : bool, optional
        As :func:`~dishsurf.io.actuator_maps.read_actuator_values` takes it.

    Returns
    -------
    (A,) ndarray or None
        None also for a column of ``nan`` only (a stroke table without sigmas).

    Raises
    ------
    InputError
        A sigma that is not a finite number >= 0, an old stroke table on axes off the
        normals, or anything the reader refuses.
    """
    if not _sigma_column(path):
        return None
    _check_not_old_stroke_table(path)
    sigma, _ = read_actuator_values(path, ids, column="sigma_mm", accept_units=accept_units)
    if np.any(sigma < 0):
        k = int(np.argmin(sigma))
        raise InputError(
            f"{Path(path).name}: sigma of {ids[k]} is {sigma[k] * 1e3:g} mm, expected >= 0"
        )
    return sigma


def write_reference_map(path, ids, deviation_m, sigma_m, *, meta, option=None):
    """Write a reference map atomically: ``# key=value`` lines, ``id,deviation_mm,sigma_mm``.

    Parameters
    ----------
    path : str or Path
        The CSV.
    ids : sequence of str
        Actuator ids.
    deviation_m, sigma_m : (A,) ndarray, m
        Normal deviation per actuator and its 1-sigma.
    meta : dict
        Metadata lines (keys ending in a unit hold numbers in it, as the reader wants).
    option : str, optional
        The option that named ``path``, for messages.

    Returns
    -------
    Path
    """
    lines = [f"# {k}={v}" for k, v in meta.items() if v is not None]
    lines.append("id,deviation_mm,sigma_mm")
    lines += [
        f"{i},{d * 1e3:.6f},{s * 1e3:.6f}"
        for i, d, s in zip(ids, np.asarray(deviation_m), np.asarray(sigma_m), strict=True)
    ]
    return write_text(path, "\n".join(lines) + "\n", option=option)


def _epoch(epoch):
    meta = epoch.meta
    return {
        "path": None if epoch.path is None else str(epoch.path),
        "content_id": meta.get("content_id"),
        "geometry_digest": meta.get("geometry_digest"),
        "time_utc": meta.get("time_utc"),
        "elevation_deg": meta.get("elevation_deg"),
    }


def renewal_record(tel, old, new, renewal, *, tie, old_map=None, options=None):
    """The lineage of a renewed map: which epochs, which map, what the tie found.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description used.
    old, new : dishsurf.io.epoch.Epoch
        The old and the new reference epoch.
    renewal : dishsurf.renewal.Renewal
        The result.
    tie : tuple
        ``(elevation difference deg, hours)`` of :func:`dishsurf.renewal.check_tie`.
    old_map : dict, optional
        ``{"path", "sha256"}`` of the old map (None: a perfect surface was assumed).
    options : dict, optional
        The measurement options the tie was solved with.

    Returns
    -------
    dict
    """
    calibration = getattr(tel, "calibration", None)
    return {
        "format": RENEWAL_FORMAT,
        "telescope": tel.name,
        "calibration_id": getattr(calibration, "id", None),
        "old_reference": _epoch(old),
        "new_reference": _epoch(new),
        "old_map": old_map,
        "tie": {
            "elevation_difference_deg": tie[0],
            "hours": tie[1] if np.isfinite(tie[1]) else None,
            **renewal.summary(),
        },
        "options": options or {},
    }


def write_lineage(map_path, record, *, option=None):
    """Write the lineage record beside its map (before the map itself)."""
    return write_json(lineage_path(map_path), record, option=option)
