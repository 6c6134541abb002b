"""The ``dishsurf-structure/1`` files: a structure model read, checked and written.

A folder holds a manifest ``structure.toml`` and one FE-style CSV per load case
(``node_id,x,y,z,dx,dy,dz``, docs/structure.md). :func:`read_structure` reads and checks
one into a :class:`~dishsurf.structure.model.StructureModel` (once per process: cached
under its resolved path and the SHA-256 of its files) and refuses a bad one in one line
naming the file, the line or node, and what was expected; :func:`structure_files` gives
the texts of a model's folder, written by the command line through the atomic writer
(:mod:`dishsurf.cli.structure`).

Examples
--------
>>> import numpy as np
>>> from dishsurf.structure.model import LoadCase, StructureModel
>>> x, y = np.random.default_rng(0).uniform(-5.0, 5.0, (2, 40))
>>> model = StructureModel(
...     node_ids=tuple(f"N{i}" for i in range(40)),
...     nodes_m=np.column_stack([x, y, (x**2 + y**2) / 20.0]),
...     cases=(LoadCase("lift", "thermal_uniform", np.tile([0.0, 0.0, 1e-4], (40, 1))),),
...     rigging_elevation_deg=45.0,
...     focal_length_m=5.0,
... )
>>> sorted(structure_files(model))
['lift.csv', 'structure.toml']
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.structure.model import (
    _SAME_NODE_M,
    DEFAULT_SURFACE_TOLERANCE_M,
    FORMAT,
    LAWS,
    MANIFEST,
    LoadCase,
    StructureModel,
    _check_nodes,
    _number,
)

__all__ = ["read_structure", "structure_files"]

_UNITS = {"m": 1.0, "mm": 1e-3}
_COLUMNS = ("node_id", "x", "y", "z", "dx", "dy", "dz")
_MANIFEST_KEYS = {
    "format",
    "telescope",
    "description",
    "coordinates_unit",
    "rigging_elevation_deg",
    "surface_tolerance_m",
    "focal_length_m",
    "source",
    "cases",
}
_CASE_KEYS = {
    "name",
    "file",
    "displacement_unit",
    "law",
    "wind_direction_deg",
    "uncertainty",
    "uncertainty_length_m",
}


# ---------------------------------------------------------------------------- read


def _manifest_path(path):
    p = Path(path).expanduser()
    if p.is_dir():
        p = p / MANIFEST
    if not p.is_file():
        raise InputError(
            f"{path}: no structure model here; expected a folder holding {MANIFEST} "
            "or the manifest file itself"
        )
    return p.resolve()


def _case_tables(manifest, text):
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{manifest}: not valid TOML: {exc}") from None
    fmt = doc.get("format")
    if fmt != FORMAT:
        got = "no format key" if fmt is None else f"format {fmt!r}"
        raise InputError(f"{manifest}: expected format = {FORMAT!r}, got {got}")
    unknown = sorted(set(doc) - _MANIFEST_KEYS)
    if unknown:
        raise InputError(
            f"{manifest}: unknown key {unknown[0]!r}; expected {', '.join(sorted(_MANIFEST_KEYS))}"
        )
    cases = doc.get("cases")
    if not cases:
        raise InputError(f"{manifest}: no [[cases]]; expected at least one load case")
    if not isinstance(cases, list) or not all(isinstance(c, dict) for c in cases):
        raise InputError(f"{manifest}: cases must be an array of tables ([[cases]])")
    return doc, cases


def _case_file(manifest, k, case):
    f = case.get("file")
    if not isinstance(f, str) or not f:
        raise InputError(f'{manifest}: case {k + 1} has no file; expected file = "NAME.csv"')
    return manifest.parent / f


def _unit(where, key, value):
    if not isinstance(value, str) or value not in _UNITS:
        raise InputError(f'{where}: {key} {value!r} is not a unit; expected "m" or "mm"')
    return _UNITS[value]


def _parse_csv(path, data, coord_scale, disp_scale):
    """(ids, nodes (N, 3) m, displacement (N, 3) m) of one case file."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not UTF-8 text; expected a CSV file") from None
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            rows.append((n, line))
    if not rows:
        raise InputError(f"{path}: no header; expected {','.join(_COLUMNS)}")
    header = [h.strip() for h in next(csv.reader([rows[0][1]]))]
    missing = [c for c in _COLUMNS if c not in header]
    if missing:
        raise InputError(
            f"{path}: line {rows[0][0]}: missing column {missing[0]}; expected the header "
            f"{','.join(_COLUMNS)}, got {','.join(header)}"
        )
    col = [header.index(c) for c in _COLUMNS]
    fast = _parse_plain(rows[1:], col, len(header))
    if fast is not None:
        ids, a = fast
    else:
        ids, a = _parse_checked(path, rows, header, col)
    seen = set()
    for k, i in enumerate(ids):
        if i in seen:
            raise InputError(f"{path}: line {rows[k + 1][0]}: node id {i} appears twice")
        seen.add(i)
    return ids, a[:, :3] * coord_scale, a[:, 3:] * disp_scale


def _parse_plain(rows, col, width):
    """(ids, values) of a plain, clean table at numpy speed, or None to check it cell by cell.

    Plain: no quotes, one field per comma, every value a finite number. Anything else
    goes through :func:`_parse_checked`, which names the line and the cell.
    """
    if not rows or any('"' in line for _, line in rows):
        return None
    cells = [line.split(",") for _, line in rows]
    if any(len(c) != width for c in cells):
        return None
    table = np.array(cells, dtype=object)
    ids = [str(v).strip() for v in table[:, col[0]]]
    if not all(ids):
        return None
    try:
        a = table[:, col[1:]].astype(float)
    except ValueError:
        return None
    if not np.all(np.isfinite(a)):
        return None
    return ids, a


def _parse_checked(path, rows, header, col):
    """(ids, values) of a table read cell by cell, refusing the first bad one."""
    ids, values = [], []
    for (n, _line), cells in zip(rows[1:], csv.reader(r[1] for r in rows[1:]), strict=True):
        if len(cells) != len(header):
            raise InputError(f"{path}: line {n}: {len(cells)} fields; expected {len(header)}")
        node = cells[col[0]].strip()
        if not node:
            raise InputError(f"{path}: line {n}: empty node_id")
        row = []
        for name, j in zip(_COLUMNS[1:], col[1:], strict=True):
            try:
                v = float(cells[j])
            except ValueError:
                raise InputError(
                    f"{path}: line {n} (node {node}): {name} {cells[j].strip()!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise InputError(
                    f"{path}: line {n} (node {node}): {name} is {cells[j].strip()}; "
                    "expected a finite number"
                )
            row.append(v)
        ids.append(node)
        values.append(row)
    if not values:
        raise InputError(f"{path}: no nodes after the header")
    return ids, np.array(values)


def _read_bytes(manifest):
    data = manifest.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{manifest}: not UTF-8 text; expected a TOML manifest") from None
    doc, cases = _case_tables(manifest, text)
    h = hashlib.sha256(data)
    files = []
    for k, case in enumerate(cases):
        p = _case_file(manifest, k, case)
        if not p.is_file():
            raise InputError(f"{manifest}: case file {case['file']} (case {k + 1}) does not exist")
        b = p.read_bytes()
        h.update(b)
        files.append((p, b))
    return doc, cases, files, h.hexdigest()


def read_structure(path):
    """Read and check a ``dishsurf-structure/1`` model.

    A process reads, checks and interpolates a model once: the result is cached
    under the resolved manifest path and the SHA-256 of its files, so an edited file
    is read again.

    Parameters
    ----------
    path : str or Path
        A folder holding ``structure.toml``, or the manifest itself.

    Returns
    -------
    StructureModel

    Raises
    ------
    InputError
        One line naming the file (and line or node) and what was expected: see
        ``docs/structure.md`` for what is refused.

    Examples
    --------
    >>> from importlib.resources import files
    >>> model = read_structure(files("dishsurf.data") / "structures" / "generic-small")
    >>> model.names[:2], len(model.node_ids)
    (('gravity_A', 'gravity_B'), 128)
    """
    manifest = _manifest_path(path)
    _, _, _, sha = _read_bytes(manifest)
    return _read_cached(str(manifest), sha)


@functools.lru_cache(maxsize=8)
def _read_cached(manifest, sha):
    manifest = Path(manifest)
    doc, cases, files, sha_now = _read_bytes(manifest)
    if sha_now != sha:
        # Changed between the hash and this read: what is parsed must be what is named.
        raise InputError(f"{manifest}: the structure model changed while it was read; try again")
    where = str(manifest)
    coord_scale = _unit(where, "coordinates_unit", doc.get("coordinates_unit"))
    for key in ("rigging_elevation_deg", "focal_length_m"):
        if key not in doc:
            raise InputError(f"{where}: missing {key}; expected a number")
    f = _number(where, "focal_length_m", doc["focal_length_m"], positive=True)
    tol = _number(
        where,
        "surface_tolerance_m",
        doc.get("surface_tolerance_m", DEFAULT_SURFACE_TOLERANCE_M),
        positive=True,
    )
    source = doc.get("source", {})
    if not isinstance(source, dict):
        raise InputError(f"{where}: source must be a table ([source])")
    load_cases, first, names = [], None, set()
    for k, (case, (p, data)) in enumerate(zip(cases, files, strict=True)):
        cw = f"{where}: case {k + 1}"
        unknown = sorted(set(case) - _CASE_KEYS)
        if unknown:
            raise InputError(
                f"{cw}: unknown key {unknown[0]!r}; expected {', '.join(sorted(_CASE_KEYS))}"
            )
        name = case.get("name")
        if not isinstance(name, str):
            raise InputError(f"{cw}: name = {name!r}; expected the case's name as text")
        if name in names:
            raise InputError(f"{cw}: the case name {name!r} is used twice")
        names.add(name)
        if not isinstance(case.get("law"), str) or case.get("law") not in LAWS:
            raise InputError(
                f"{cw} ({name}): unknown law {case.get('law')!r}; expected one of {', '.join(LAWS)}"
            )
        if case["law"] == "wind" and "wind_direction_deg" not in case:
            raise InputError(
                f"{cw} ({name}): law wind needs wind_direction_deg (deg from +x to +y)"
            )
        disp_scale = _unit(f"{cw} ({name})", "displacement_unit", case.get("displacement_unit"))
        ids, nodes, disp = _parse_csv(p, data, coord_scale, disp_scale)
        if first is None:
            ids, nodes = _check_nodes(ids, nodes, f, tol, str(p))
            first = (p, ids, nodes, {i: j for j, i in enumerate(ids)})
        else:
            p0, ids0, nodes0, index = first
            extra = [i for i in ids if i not in index]
            if extra or len(ids) != len(ids0):
                lost = sorted(set(ids0) - set(ids))
                what = f"node {extra[0]} is not in" if extra else f"node {lost[0]} of"
                tail = "" if extra else " is missing"
                raise InputError(
                    f"{p}: its node set differs from {p0.name}'s ({what} {p0.name}{tail}); "
                    "expected every case on the same nodes"
                )
            order = np.array([index[i] for i in ids])
            gap = np.linalg.norm(nodes - nodes0[order], axis=1)
            j = int(np.argmax(gap))
            if gap[j] > _SAME_NODE_M:
                raise InputError(
                    f"{p}: node {ids[j]} is {gap[j]:.3g} m from the same node in {p0.name}; "
                    f"expected the same coordinates within {_SAME_NODE_M:g} m"
                )
            aligned = np.empty_like(disp)
            aligned[order] = disp
            disp = aligned
        try:
            load_cases.append(
                LoadCase(
                    name,
                    case["law"],
                    disp,
                    uncertainty=case.get("uncertainty", 0.0),
                    uncertainty_length_m=case.get("uncertainty_length_m"),
                    wind_direction_deg=case.get("wind_direction_deg"),
                )
            )
        except InputError as exc:
            raise InputError(f"{cw}: {exc}") from None
    return StructureModel(
        node_ids=first[1],
        nodes_m=first[2],
        cases=tuple(load_cases),
        rigging_elevation_deg=doc["rigging_elevation_deg"],
        focal_length_m=f,
        description=doc.get("description", ""),
        source=source,
        path=where,
        sha256=sha_now,
        telescope=doc.get("telescope", ""),
        surface_tolerance_m=tol,
    )


# --------------------------------------------------------------------------- write


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    return json.dumps(str(v), ensure_ascii=False)


def _toml_key(k):
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def structure_files(model):
    """The texts of a model's files, ``{relative name: text}``.

    ``structure.toml`` (the manifest, to be written last: the completion marker) and
    one ``<case>.csv`` per case, metres, every float in full precision (``repr``).
    The command line writes them atomically (:class:`dishsurf.io.atomic.FolderWriter`).

    Parameters
    ----------
    model : StructureModel
        The model to write.

    Returns
    -------
    dict of str to str
        Case files first, the manifest last.

    Examples
    --------
    >>> from importlib.resources import files
    >>> model = read_structure(files("dishsurf.data") / "structures" / "generic-small")
    >>> list(structure_files(model))[-1]
    'structure.toml'
    """
    if not isinstance(model, StructureModel):
        raise InputError(f"structure_files: expected a StructureModel, got {type(model).__name__}")
    out = {}
    lines = [
        f"format = {_toml_value(FORMAT)}",
        f"telescope = {_toml_value(model.telescope)}",
        f"description = {_toml_value(model.description)}",
        'coordinates_unit = "m"',
        f"rigging_elevation_deg = {_toml_value(float(model.rigging_elevation_deg))}",
        f"focal_length_m = {_toml_value(float(model.focal_length_m))}",
        f"surface_tolerance_m = {_toml_value(float(model.surface_tolerance_m))}",
    ]
    if model.source:
        lines += ["", "[source]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in model.source.items()]
    nodes = [
        (i, repr(float(x)), repr(float(y)), repr(float(z)))
        for i, (x, y, z) in zip(model.node_ids, model.nodes_m, strict=True)
    ]
    for c in model.cases:
        name = f"{c.name}.csv"
        buf = io.StringIO()
        buf.write(f"# {FORMAT} case {c.name}: law {c.law}, per {LAWS[c.law]}; dish frame, m\n")
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(_COLUMNS)
        for node, d in zip(nodes, c.displacement_m, strict=True):
            w.writerow((*node, *(repr(float(v)) for v in d)))
        out[name] = buf.getvalue()
        lines += ["", "[[cases]]", f"name = {_toml_value(c.name)}", f"file = {_toml_value(name)}"]
        lines += ['displacement_unit = "m"', f"law = {_toml_value(c.law)}"]
        if c.wind_direction_deg is not None:
            lines.append(f"wind_direction_deg = {_toml_value(c.wind_direction_deg)}")
        lines.append(f"uncertainty = {_toml_value(c.uncertainty)}")
        if c.uncertainty_length_m is not None:
            lines.append(f"uncertainty_length_m = {_toml_value(c.uncertainty_length_m)}")
    out[MANIFEST] = "\n".join(lines) + "\n"
    return out
