"""Panel and actuator tables: a layout of any shape, read from two CSV files.

``[panels] table = "panels.csv"`` and ``[actuators] table = "actuators.csv"`` (paths
relative to the description's folder) replace the ring rule. docs/layouts-any.md
gives the formats; in short:

* panels: ``id``, ``adjusters`` (the actuator ids, separated by spaces, k >= 3), and
  the outline, either a ring sector (``r_inner_m``, ``r_outer_m``,
  ``azimuth_start_deg``, ``azimuth_end_deg``) or a polygon (``outline_xy_m``:
  ``"x y; x y; ..."``, at least three corners, m);
* actuators: ``id``, the position as ``x_m, y_m`` or ``radius_m, azimuth_deg``
  (aperture plane), and optionally ``axis`` (``normal`` or ``axial``),
  ``stroke_min_mm`` and ``stroke_max_mm`` (blank: the ``[actuators]`` values).

A bad table raises :class:`~dishsurf.errors.InputError` in one line naming the file,
the row and the column. :func:`ring_tables` writes a ring layout as the two tables.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.layout import TableActuators, TableLayout, TablePanels

__all__ = ["ACTUATOR_COLUMNS", "PANEL_COLUMNS", "read_layout_tables", "ring_tables"]

PANEL_COLUMNS = (
    "id",
    "adjusters",
    "r_inner_m",
    "r_outer_m",
    "azimuth_start_deg",
    "azimuth_end_deg",
    "outline_xy_m",
)
ACTUATOR_COLUMNS = (
    "id",
    "x_m",
    "y_m",
    "radius_m",
    "azimuth_deg",
    "axis",
    "stroke_min_mm",
    "stroke_max_mm",
)
_SECTOR = ("r_inner_m", "r_outer_m", "azimuth_start_deg", "azimuth_end_deg")
# A bilinear panel's adjusters must sit this close to its sector corners.
_CORNER_TOL_M = 1e-6
# A panel's outline may leave the aperture's circle by this much (rounding of the
# table's coordinates, a sector's arc sampled between corners on the rim).
_OUTLINE_TOL_M = 1e-3
# Points along each arc of a sector's outline (the outline is for people and plots;
# locating points on a sector uses its radii and azimuths).
_ARC_POINTS = 8


def _rows(path, columns, what):
    """The CSV's rows as dicts, refused when a column is unknown or ``id`` is missing."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"cannot read the {what} table {path}: {exc.strerror or exc}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(io.StringIO("\n".join(lines)), skipinitialspace=True)
    header = [h.strip() for h in (reader.fieldnames or [])]
    unknown = [h for h in header if h not in columns]
    if unknown or "id" not in header:
        bad = f"column {unknown[0]!r}" if unknown else "no id column"
        raise InputError(
            f"{path.name}: {bad}, expected columns among {', '.join(columns)} "
            "(units in the names: m, deg, mm)"
        )
    rows = [{k.strip(): (v or "").strip() for k, v in r.items() if k} for r in reader]
    if not rows:
        raise InputError(f"{path.name}: no {what}, expected one row per {what[:-1]}")
    seen = {}
    for i, r in enumerate(rows):
        if not r["id"]:
            raise InputError(f"{path.name} row {i + 1}: an empty id, expected one per row")
        if r["id"] in seen:
            raise InputError(
                f"{path.name} row {i + 1}: id {r['id']!r} is row {seen[r['id']] + 1}'s too, "
                "expected unique ids"
            )
        seen[r["id"]] = i
    return path.name, rows


def _number(name, i, row, key):
    """A finite float from a cell, or an InputError naming it."""
    try:
        value = float(row[key])
    except (KeyError, ValueError):
        raise InputError(
            f"{name} row {i + 1} ({row['id']}): {key} = {row.get(key, '')!r}, expected a number"
        ) from None
    if not np.isfinite(value):
        raise InputError(
            f"{name} row {i + 1} ({row['id']}): {key} = {row[key]!r}, expected a finite number"
        )
    return value


def _given(row, keys):
    return [bool(row.get(k, "")) for k in keys]


def _actuators(name, rows, *, axis_default, stroke_limits_mm, rim_m, centre_m):
    xy = np.empty((len(rows), 2))
    kinds, lo, hi = [], [], []
    for i, r in enumerate(rows):
        cart, polar = _given(r, ("x_m", "y_m")), _given(r, ("radius_m", "azimuth_deg"))
        if all(cart) and not any(polar):
            xy[i] = _number(name, i, r, "x_m"), _number(name, i, r, "y_m")
        elif all(polar) and not any(cart):
            rad, az = (
                _number(name, i, r, "radius_m"),
                np.radians(_number(name, i, r, "azimuth_deg")),
            )
            xy[i] = rad * np.cos(az), rad * np.sin(az)
        else:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): expected a position as x_m and y_m or as "
                "radius_m and azimuth_deg (one pair)"
            )
        axis = r.get("axis", "") or axis_default
        if axis not in ("normal", "axial"):
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): axis = {axis!r}, expected normal or axial"
            )
        kinds.append(axis)
        low = _number(name, i, r, "stroke_min_mm") if r.get("stroke_min_mm") else None
        high = _number(name, i, r, "stroke_max_mm") if r.get("stroke_max_mm") else None
        low = stroke_limits_mm[0] if low is None else low
        high = stroke_limits_mm[1] if high is None else high
        if not low <= 0.0 <= high or low == high or max(abs(low), abs(high)) > 100:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): stroke limits {low:g}, {high:g} mm, expected "
                "stroke_min_mm <= 0 <= stroke_max_mm within +-100 mm (in mm)"
            )
        lo.append(low * 1e-3)
        hi.append(high * 1e-3)
    radius = np.hypot(xy[:, 0], xy[:, 1])
    off = _from_centre(xy, centre_m)
    if rim_m is not None and np.any(off > rim_m * (1 + 1e-9)):
        k = int(np.argmax(off))
        about = "" if not np.any(centre_m) else f" from the aperture centre {list(centre_m)} m"
        raise InputError(
            f"{name} row {k + 1} ({rows[k]['id']}): at r = {off[k]:g} m{about}, beyond the "
            f"rim ({rim_m:g} m), expected positions in m on the dish"
        )
    azimuth = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * np.pi)
    ids = tuple(r["id"] for r in rows)
    act = TableActuators(ids, radius, azimuth, np.full(len(rows), -1))
    return act, tuple(kinds), (np.array(lo), np.array(hi))


def _from_centre(xy, centre_m):
    """Distance of (N, 2) points from the aperture centre; exactly ``hypot`` on axis."""
    if not np.any(centre_m):
        return np.hypot(xy[:, 0], xy[:, 1])
    return np.hypot(xy[:, 0] - centre_m[0], xy[:, 1] - centre_m[1])


def _outlines_inside(name, panels, rim_m, centre_m):
    """Refuse a panel whose outline leaves the aperture's circle by more than the
    tolerance."""
    for i, outline in enumerate(panels.outline_m):
        off = _from_centre(outline, centre_m)
        if np.any(off > rim_m + _OUTLINE_TOL_M):
            raise InputError(
                f"{name} row {i + 1} ({panels.ids[i]}): its outline reaches {off.max():g} m "
                f"from the aperture centre {list(centre_m)} m, expected within the rim "
                f"({rim_m:g} m, tolerance {_OUTLINE_TOL_M * 1e3:g} mm)"
            )


def _polygon(name, i, row):
    """``"x y; x y; ..."`` -> (m, 2) counter-clockwise, refused when degenerate."""
    try:
        pts = np.array([[float(v) for v in p.split()] for p in row["outline_xy_m"].split(";")])
    except ValueError:
        pts = np.zeros((0, 0))
    if pts.ndim != 2 or pts.shape[1:] != (2,) or len(pts) < 3 or not np.all(np.isfinite(pts)):
        raise InputError(
            f"{name} row {i + 1} ({row['id']}): outline_xy_m = {row['outline_xy_m']!r}, "
            "expected at least three finite corners 'x y; x y; x y' in m"
        )
    x, y = pts.T
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if abs(area) < 1e-12:
        raise InputError(f"{name} row {i + 1} ({row['id']}): the outline has no area")
    return pts if area > 0 else pts[::-1]


def _sector_outline(r_in, r_out, a, b):
    t = np.linspace(a, b, _ARC_POINTS)
    inner = np.column_stack([r_in * np.cos(t), r_in * np.sin(t)])
    outer = np.column_stack([r_out * np.cos(t[::-1]), r_out * np.sin(t[::-1])])
    return np.vstack([inner, outer])


def _bilinear_order(adj, act_xy, r_in, r_out, a, b):
    """The four adjusters as inner-start, inner-end, outer-end, outer-start, or None."""
    if len(adj) != 4:
        return None
    corners = np.array(
        [[r * np.cos(t), r * np.sin(t)] for r, t in ((r_in, a), (r_in, b), (r_out, b), (r_out, a))]
    )
    d = np.hypot(*(corners[:, None, :] - act_xy[adj][None, :, :]).transpose(2, 0, 1))
    order = np.argmin(d, axis=1)
    if len(set(order)) != 4 or np.any(d[np.arange(4), order] > _CORNER_TOL_M):
        return None
    return adj[order]


def _panels(name, rows, act_ids, act_xy):
    index = {a: k for k, a in enumerate(act_ids)}
    n = len(rows)
    sector = np.zeros(n, dtype=bool)
    bilinear = np.zeros(n, dtype=bool)
    span = np.full((n, 4), np.nan)
    adjusters, outlines = [], []
    for i, r in enumerate(rows):
        names = r.get("adjusters", "").split()
        if len(names) < 3:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): {len(names)} adjusters, expected at least 3 "
                "actuator ids separated by spaces"
            )
        unknown = [a for a in names if a not in index]
        if unknown:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): adjuster {unknown[0]!r} is not in the "
                "actuator table, expected actuator ids"
            )
        if len(set(names)) != len(names):
            raise InputError(f"{name} row {i + 1} ({r['id']}): an adjuster listed twice")
        adj = np.array([index[a] for a in names])
        if np.linalg.matrix_rank(np.column_stack([np.ones(len(adj)), act_xy[adj]]), 1e-9) < 3:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): the adjusters lie on one line, expected "
                "at least three not in line (a panel has three degrees of freedom)"
            )
        given = _given(r, _SECTOR)
        if all(given) and not r.get("outline_xy_m"):
            r_in, r_out, a_deg, b_deg = (_number(name, i, r, k) for k in _SECTOR)
            if not (0 <= r_in < r_out and a_deg < b_deg <= a_deg + 360):
                raise InputError(
                    f"{name} row {i + 1} ({r['id']}): sector {r_in:g}-{r_out:g} m, "
                    f"{a_deg:g}-{b_deg:g} deg, expected 0 <= r_inner_m < r_outer_m and "
                    "azimuth_start_deg < azimuth_end_deg <= start + 360"
                )
            a, b = np.radians(a_deg), np.radians(b_deg)
            sector[i] = True
            span[i] = r_in, r_out, a, b
            outlines.append(_sector_outline(r_in, r_out, a, b))
            ordered = _bilinear_order(adj, act_xy, r_in, r_out, a, b)
            if ordered is not None:
                adj, bilinear[i] = ordered, True
        elif r.get("outline_xy_m") and not any(given):
            outlines.append(_polygon(name, i, r))
        else:
            raise InputError(
                f"{name} row {i + 1} ({r['id']}): expected an outline as the four sector "
                "columns (r_inner_m, r_outer_m, azimuth_start_deg, azimuth_end_deg) or as "
                "outline_xy_m, one of the two"
            )
        adjusters.append(adj)
    used = np.zeros(len(act_ids), dtype=bool)
    used[np.concatenate(adjusters)] = True
    if not used.all():
        k = int(np.flatnonzero(~used)[0])
        raise InputError(
            f"actuator {act_ids[k]!r} adjusts no panel of {name}, expected every actuator "
            "among some panel's adjusters"
        )
    return TablePanels(
        ids=tuple(r["id"] for r in rows),
        adjusters=tuple(adjusters),
        sector=sector,
        r_inner_m=span[:, 0],
        r_outer_m=span[:, 1],
        phi_start_rad=span[:, 2],
        phi_end_rad=span[:, 3],
        outline_m=tuple(outlines),
        bilinear=bilinear,
    )


def read_layout_tables(
    panels_path,
    actuators_path,
    *,
    axis_default="normal",
    stroke_limits_mm=(-15, 15),
    rim_m=None,
    centre_m=(0.0, 0.0),
):
    """Read and check a panel table and an actuator table.

    Parameters
    ----------
    panels_path, actuators_path : str or os.PathLike
        The two CSV files (formats in the module docstring).
    axis_default : {"normal", "axial"}
        Axis of actuators whose ``axis`` cell is blank.
    stroke_limits_mm : (float, float)
        Travel of actuators whose limit cells are blank, mm.
    rim_m : float, optional
        Radius of the rim: actuators and panel outlines beyond it are refused (a unit
        mistake, mm for m).
    centre_m : (float, float)
        Centre of the aperture's circle in the table's frame (the parent's dish
        frame), m: off the axis for an off-axis aperture.

    Returns
    -------
    dishsurf.geometry.layout.TableLayout
    """
    a_name, a_rows = _rows(actuators_path, ACTUATOR_COLUMNS, "actuators")
    act, kinds, limits = _actuators(
        a_name,
        a_rows,
        axis_default=axis_default,
        stroke_limits_mm=stroke_limits_mm,
        rim_m=rim_m,
        centre_m=tuple(float(v) for v in centre_m),
    )
    xy = np.column_stack(
        [act.radius_m * np.cos(act.azimuth_rad), act.radius_m * np.sin(act.azimuth_rad)]
    )
    p_name, p_rows = _rows(panels_path, PANEL_COLUMNS, "panels")
    panels = _panels(p_name, p_rows, act.ids, xy)
    if rim_m is not None:
        _outlines_inside(p_name, panels, rim_m, tuple(float(v) for v in centre_m))
    return TableLayout(panels, act, kinds, limits)


def ring_tables(layout, *, actuator_ids=None, panel_prefix="P"):
    """A ring layout written as a panel table and an actuator table (CSV text).

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout
        The rings.
    actuator_ids : sequence of str, optional
        One id per actuator; by default the ring rule's ``B<boundary>-<index>``.
    panel_prefix : str
        Panel ids are ``<prefix><ring:02d>-<index:03d>``.

    Returns
    -------
    (str, str)
        The panels' and the actuators' CSV text; read back with
        :func:`read_layout_tables`, they give the same panel model as the rings.
    """
    from dishsurf.geometry.layout import actuator_ids as ring_ids

    ids = tuple(actuator_ids) if actuator_ids is not None else ring_ids(layout)
    act, p = layout.actuators, layout.panels
    a_buf, p_buf = io.StringIO(), io.StringIO()
    out = csv.writer(a_buf, lineterminator="\n")
    out.writerow(("id", "radius_m", "azimuth_deg"))
    for k in range(len(act)):
        out.writerow(
            (ids[k], repr(float(act.radius_m[k])), repr(float(np.degrees(act.azimuth_rad[k]))))
        )
    out = csv.writer(p_buf, lineterminator="\n")
    out.writerow(("id",) + PANEL_COLUMNS[1:6])
    for i in range(len(p)):
        out.writerow(
            (
                f"{panel_prefix}{p.ring[i]:02d}-{p.index_in_ring[i]:03d}",
                " ".join(ids[c] for c in p.corners[i]),
                repr(float(p.r_inner_m[i])),
                repr(float(p.r_outer_m[i])),
                repr(float(np.degrees(p.phi_start_rad[i]))),
                repr(float(np.degrees(p.phi_end_rad[i]))),
            )
        )
    return p_buf.getvalue(), a_buf.getvalue()
