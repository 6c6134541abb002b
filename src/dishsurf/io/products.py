"""The products of a measurement, under one versioned schema, with their provenance.

``dishsurf measure`` writes a folder (whole, through
:class:`~dishsurf.io.atomic.FolderWriter`) of format ``dishsurf-measurement/1``:

``targets.csv``
    One row per (target, camera) reading: ``TARGET_COLUMNS``, per-axis image offsets
    with their sigmas, the normal reading and its flags, every number at full
    precision (shortest round-trip repr), so that the surface can be solved again
    from the products without the frames (:func:`solve_again`).
``actuators.csv``
    The stroke table (:data:`dishsurf.actuators.corrections.CSV_COLUMNS`, then
    :data:`SIGMA_PART_COLUMNS`: the parts of ``sigma_mm``, the cameras' change and the
    reference map's, ``nan`` for a part not included) after ``# elevation_deg=``,
    ``# time_utc=`` and ``# source=`` lines: it reads back as a ``--reference-map``.
``fit.json``
    The best-fit paraboloid of the solved surface (a fixed-focal fit at the design
    focal length, as for any measured points).
``measure.png``
    The figure, when drawn.
``summary.json``
    Written last, the completion marker: ``format``, the measurement's figures
    (:meth:`dishsurf.pipeline.EpochMeasurement.summary`), ``cameras`` (what happened
    to each) and ``provenance`` (:data:`PROVENANCE_KEYS`: telescope and geometry
    digest, the epochs' content ids and times, elevation, temperature, the structure
    model, the reference map and actuator positions with their SHA-256, the options
    that resolve the solve exactly, software versions).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import platform
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dishsurf.errors import InputError
from dishsurf.io.atomic import FolderWriter, require_complete, write_text
from dishsurf.io.strict_json import json_text

__all__ = [
    "ACTUATORS_CSV",
    "CAMERA_KEYS",
    "FIGURE_PNG",
    "FIT_JSON",
    "MEASUREMENT_FORMAT",
    "OPTION_KEYS",
    "PROVENANCE_KEYS",
    "SIGMA_PART_COLUMNS",
    "SUMMARY_JSON",
    "TARGETS_CSV",
    "TARGET_COLUMNS",
    "MeasurementProducts",
    "file_record",
    "measurement_provenance",
    "read_measurement",
    "read_targets_csv",
    "solve_again",
    "targets_csv_text",
    "write_measurement",
    "write_targets_csv",
]

MEASUREMENT_FORMAT = "dishsurf-measurement/1"
SUMMARY_JSON = "summary.json"
TARGETS_CSV = "targets.csv"
ACTUATORS_CSV = "actuators.csv"
FIT_JSON = "fit.json"
FIGURE_PNG = "measure.png"

TARGET_COLUMNS = (
    "id",
    "camera",
    "du_px",
    "dv_px",
    "sigma_u_px",
    "sigma_v_px",
    "dn_mm",
    "sigma_mm",
    "perp_px",
    "flags",
)
# The parts of actuators.csv's sigma_mm (the deviation's, like it): sigma_mm is their hypot.
SIGMA_PART_COLUMNS = ("sigma_change_mm", "sigma_reference_map_mm")
CAMERA_KEYS = (
    "id",
    "ok",
    "reason",
    "drift_rot_arcsec",
    "drift_scale_ppm",
    "n_references",
    "drift_sigma_rot_arcsec",
    "drift_sigma_scale_ppm",
    "drift_covariance",
)
_ARCSEC = math.pi / 180 / 3600
PROVENANCE_KEYS = (
    "telescope",
    "geometry_digest",
    "reference_epoch",
    "epoch",
    "elevation_deg",
    "temperature_c",
    "structure_model",
    "reference_map",
    "actuators_now",
    "options",
    "software",
    "created_utc",
)
# What measure_epoch needs to repeat a solve exactly (motion_prior in SI, resolved).
OPTION_KEYS = (
    "zernike_order",
    "tangential_order",
    "prior_mm",
    "motion_prior",
    "free_focal",
    "samples_per_side",
    "drift",
    "structure_prior",
    "conditions",
    # How the reference epoch was searched (the targets' reading, recorded).
    "pose_uncertainty_deg",
    "centre_uncertainty_m",
)


def _number(value):
    """A float at full precision for a CSV cell: the shortest repr that round-trips."""
    v = float(value)
    return repr(v) if math.isfinite(v) else "nan"


def targets_csv_text(targets):
    """The text of ``targets.csv`` for an :class:`~dishsurf.photogrammetry.epoch.EpochTargets`.

    Lengths in mm, image offsets in px, full precision, flags joined by ``|``.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TARGET_COLUMNS)
    for r in targets.rows:
        w.writerow(
            [
                r.id,
                r.camera,
                _number(r.offset_px[0]),
                _number(r.offset_px[1]),
                _number(r.sigma_px[0]),
                _number(r.sigma_px[1]),
                _number(r.dn_m * 1e3),
                _number(r.sigma_m * 1e3),
                _number(r.perp_px),
                "|".join(r.flags),
            ]
        )
    return buf.getvalue()


def write_targets_csv(path, targets, *, option="--out"):
    """Write ``targets.csv`` atomically (see :func:`targets_csv_text`)."""
    return write_text(path, targets_csv_text(targets), option=option)


def _float(cell, path, line, column):
    try:
        return float(cell)
    except ValueError:
        raise InputError(f"{path}:{line}: {column} = {cell!r}, expected a number") from None


def read_targets_csv(path, *, cameras=()):
    """Read ``targets.csv`` back into an :class:`~dishsurf.photogrammetry.epoch.EpochTargets`.

    Parameters
    ----------
    path : str or Path
        The file.
    cameras : sequence of dict, optional
        The ``cameras`` entries of ``summary.json`` (:data:`CAMERA_KEYS`).

    Returns
    -------
    EpochTargets

    Raises
    ------
    InputError
        A missing column or a cell that is not a number, naming file and line.
    """
    from dishsurf.photogrammetry.epoch import CameraResult, EpochTargets, TargetRow

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in TARGET_COLUMNS if c not in (reader.fieldnames or ())]
    if missing:
        raise InputError(f"{path}: no column {', '.join(missing)}; expected {TARGET_COLUMNS}")
    rows = []
    for line, rec in enumerate(reader, start=2):
        num = {c: _float(rec[c], path, line, c) for c in TARGET_COLUMNS[2:-1]}
        rows.append(
            TargetRow(
                id=rec["id"],
                camera=rec["camera"],
                offset_px=np.array([num["du_px"], num["dv_px"]]),
                dn_m=num["dn_mm"] * 1e-3,
                sigma_m=num["sigma_mm"] * 1e-3,
                perp_px=num["perp_px"],
                flags=tuple(f for f in rec["flags"].split("|") if f),
                sigma_px=np.array([num["sigma_u_px"], num["sigma_v_px"]]),
            )
        )
    cams = tuple(
        CameraResult(
            id=c["id"],
            ok=bool(c["ok"]),
            reason=c.get("reason") or "",
            drift_rot_arcsec=tuple(np.nan if v is None else v for v in c["drift_rot_arcsec"]),
            drift_scale_ppm=np.nan if c["drift_scale_ppm"] is None else c["drift_scale_ppm"],
            n_references=int(c["n_references"]),
            drift_covariance=_drift_covariance(c),
        )
        for c in cameras
    )
    return EpochTargets(rows=tuple(rows), cameras=cams)


def file_record(path):
    """``{"path", "sha256"}`` of an input file (None for none)."""
    if path is None:
        return None
    data = Path(path).read_bytes()
    return {"path": str(path), "sha256": hashlib.sha256(data).hexdigest()}


def _software():
    import scipy

    import dishsurf

    return {
        "dishsurf": dishsurf.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }


def _epoch_record(epoch):
    meta = epoch.meta
    return {
        "path": None if epoch.path is None else str(epoch.path),
        "content_id": meta.get("content_id"),
        "time_utc": meta.get("time_utc"),
        "format": meta.get("format"),
    }


def measurement_provenance(
    tel, reference, epoch, m, *, options, reference_map=None, actuators_now=None
):
    """Where a measurement came from: everything needed to trust it or repeat it.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description used.
    reference, epoch : dishsurf.io.epoch.Epoch
        The two epochs.
    m : dishsurf.pipeline.EpochMeasurement
        The measurement (its resolved Zernike order and motion prior are recorded).
    options : dict
        The options of :func:`dishsurf.pipeline.measure_epoch` as called (keys of
        :data:`OPTION_KEYS`; missing ones take measure_epoch's defaults).
    reference_map, actuators_now : str or Path, optional
        The files they were read from.

    Returns
    -------
    dict
        Keys :data:`PROVENANCE_KEYS`.
    """
    from dishsurf.io.epoch import geometry_digest
    from dishsurf.photogrammetry.find import (
        DEFAULT_CENTRE_UNCERTAINTY_M,
        DEFAULT_POSE_UNCERTAINTY_DEG,
    )

    defaults = {
        "tangential_order": -1,
        "prior_mm": (1.0, 0.3),
        "free_focal": False,
        "samples_per_side": 2,
        "drift": True,
        "structure_prior": False,
        "pose_uncertainty_deg": DEFAULT_POSE_UNCERTAINTY_DEG,
        "centre_uncertainty_m": DEFAULT_CENTRE_UNCERTAINTY_M,
    }
    resolved = {**defaults, **{k: v for k, v in options.items() if k in OPTION_KEYS}}
    summary = m.summary()
    resolved["zernike_order"] = summary["zernike_order"]
    kriged = m.solution.kriged
    resolved["motion_prior"] = None if kriged is None else asdict(kriged.prior)
    resolved["prior_mm"] = list(resolved["prior_mm"])
    # The observing conditions the structure prior took from the epochs (the repeat
    # has no epochs to take them from).
    shape = m.structure_prior
    resolved["conditions"] = None if shape is None else shape["conditions"]
    resolved["structure_prior"] = shape is not None
    return {
        "telescope": tel.name,
        "geometry_digest": geometry_digest(tel),
        "reference_epoch": _epoch_record(reference),
        "epoch": _epoch_record(epoch),
        "elevation_deg": epoch.meta.get("elevation_deg"),
        "temperature_c": epoch.meta.get("temperature_c"),
        # The structure model behind the load modes (path, SHA-256, the cases used),
        # or None when the solve had none.
        "structure_model": m.structure,
        "reference_map": file_record(reference_map),
        "actuators_now": file_record(actuators_now),
        "options": resolved,
        "software": _software(),
        "created_utc": datetime.now(UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
    }


def _camera_entries(targets):
    out = []
    for c in targets.cameras:
        cov = np.asarray(c.drift_covariance, dtype=float)
        sig = np.sqrt(np.diag(cov))
        out.append(
            {
                "id": c.id,
                "ok": bool(c.ok),
                "reason": c.reason,
                "drift_rot_arcsec": [float(v) for v in c.drift_rot_arcsec],
                "drift_scale_ppm": float(c.drift_scale_ppm),
                "n_references": int(c.n_references),
                "drift_sigma_rot_arcsec": [float(v) / _ARCSEC for v in sig[:3]],
                "drift_sigma_scale_ppm": float(sig[3]) * 1e6,
                # (rx, ry, rz, scale[, tx, ty, tz]) in rad, 1, m (SI), as the solve reads it.
                "drift_covariance": cov.tolist(),
            }
        )
    return out


def _drift_covariance(entry):
    """A camera entry's (4, 4) drift covariance; NaN when absent (older products)."""
    cov = entry.get("drift_covariance")
    if cov is None:
        return np.full((4, 4), np.nan)
    try:
        out = np.array([[np.nan if v is None else v for v in row] for row in cov], dtype=float)
    except (TypeError, ValueError):
        out = None
    if out is None or out.shape not in ((4, 4), (7, 7)):
        raise InputError(
            f"camera {entry.get('id', '?')!r}: drift_covariance must be a 4 x 4 (or 7 x 7, "
            "with the translation) table of numbers (or null), got something else"
        )
    return out


def _solved_surface_fit(tel, m):
    """The solved surface as a point cloud, fitted like any measured points."""
    from dishsurf.geometry.paraboloid import normals, sag
    from dishsurf.surface.fit import fit_paraboloid

    f = tel.focal_length_m
    xy = m.sample_xy_m
    xyz = np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])
    surface = xyz + m.solution.normal(xyz)[:, None] * normals(xy[:, 0], xy[:, 1], f)
    return fit_paraboloid(surface, method="fixed-focal", focal_length=f)


def write_measurement(out, tel, m, *, provenance, draw_figure=None, progress=None):
    """Write the products of a measurement as one folder, whole or not at all.

    Parameters
    ----------
    out : str or Path
        The folder; an existing one is replaced whole (refusing that is the
        caller's choice: :func:`dishsurf.io.atomic.check_output_folder`).
    tel : dishsurf.telescope.Telescope
        The description.
    m : dishsurf.pipeline.EpochMeasurement
        The measurement.
    provenance : dict
        From :func:`measurement_provenance`.
    draw_figure : callable, optional
        ``draw_figure(path)`` draws ``measure.png`` at ``path`` (inside the folder
        being written); none is drawn without it.
    progress : callable, optional
        ``progress(step)`` before each step ("tables", "figure").

    Returns
    -------
    Path
        ``out``.
    """
    from dishsurf.actuators.corrections import write_stroke_csv
    from dishsurf.io.fit_json import fit_summary

    report = progress or (lambda step: None)
    with FolderWriter(out, marker=SUMMARY_JSON, option="--out") as w:
        report("tables")
        w.write_text(TARGETS_CSV, targets_csv_text(m.targets))
        header = {
            "elevation_deg": provenance.get("elevation_deg"),
            "time_utc": provenance["epoch"]["time_utc"],
            "source": f"dishsurf measure, epoch {provenance['epoch']['content_id']}",
        }
        write_stroke_csv(w.path(ACTUATORS_CSV), m.strokes, header=header, extra=_sigma_parts(m))
        w.write_text(FIT_JSON, json_text(fit_summary(_solved_surface_fit(tel, m))) + "\n")
        if draw_figure is not None:
            report("figure")
            draw_figure(w.path(FIGURE_PNG))
        doc = {
            "format": MEASUREMENT_FORMAT,
            **m.summary(),
            "cameras": _camera_entries(m.targets),
            "provenance": provenance,
        }
        w.write_text(SUMMARY_JSON, json_text(doc) + "\n")
    return Path(out)


def _sigma_parts(m):
    """:data:`SIGMA_PART_COLUMNS` of a measurement's stroke table (mm, ``nan``: not in it)."""
    # The file's sigma_mm is the deviation's (m.sigma_m): its parts alike.
    change = m.sigma_m if m.sigma_change_m is None else m.sigma_change_m
    ref = m.sigma_reference_map_m
    return {
        "sigma_change_mm": np.asarray(change, dtype=float) * 1e3,
        "sigma_reference_map_mm": np.nan if ref is None else np.asarray(ref, dtype=float) * 1e3,
    }


@dataclass(frozen=True)
class MeasurementProducts:
    """A measurement folder as read.

    Attributes
    ----------
    path : Path
    summary : dict
        ``summary.json``.
    targets : EpochTargets
        ``targets.csv`` with the cameras of ``summary.json``.
    """

    path: Path
    summary: dict
    targets: object

    @property
    def provenance(self):
        """``summary["provenance"]``."""
        return self.summary["provenance"]


def read_measurement(folder):
    """Read a measurement folder written by :func:`write_measurement`.

    Raises
    ------
    InputError
        An incomplete folder (no ``summary.json``), another format, or bad files.
    """
    folder = Path(folder)
    require_complete(folder, SUMMARY_JSON, what="measurement")
    path = folder / SUMMARY_JSON
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != MEASUREMENT_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else None
        raise InputError(f"{path}: format is {got!r}, expected {MEASUREMENT_FORMAT!r}")
    targets = read_targets_csv(folder / TARGETS_CSV, cameras=doc.get("cameras", ()))
    air = doc.get("air")
    if air is not None and not isinstance(air, dict):
        raise InputError(f"{path}: air is {type(air).__name__}, expected an object or null")
    # What the readings took of the air (the turbulence's correlation above all) is
    # part of the solve: a repeat from the products needs it.
    return MeasurementProducts(folder, doc, replace(targets, weather=dict(air or {})))


def _input_again(record, what):
    """Re-read an input file named in the provenance, refusing one that changed."""
    if record is None:
        return None
    path = Path(record["path"])
    if not path.is_file():
        raise InputError(f"the {what} {path} named in the provenance is gone")
    if file_record(path)["sha256"] != record["sha256"]:
        raise InputError(f"the {what} {path} changed since the measurement (SHA-256 differs)")
    return path


def _structure_again(record):
    """The structure model named in the provenance, refusing one that changed."""
    from dishsurf.structure.model_files import read_structure

    if record is None:
        return "none"
    if record.get("kind") == "built-in synthetic gravity modes":
        raise InputError(
            "the measurement was made with the built-in synthetic gravity modes of an "
            "earlier dishsurf, which a solve no longer uses: measure the epochs again"
        )
    if record.get("path") is None:
        raise InputError(
            "the measurement's structure model was built in memory, not read from a file: "
            "it cannot be solved again"
        )
    path = Path(record["path"])
    if not path.exists():
        raise InputError(f"the structure model {path} named in the provenance is gone")
    model = read_structure(path)
    if model.sha256 != record["sha256"]:
        raise InputError(
            f"the structure model {path} changed since the measurement (SHA-256 differs)"
        )
    return model


def solve_again(products, tel):
    """Solve a measurement again from its products, without the frames.

    Parameters
    ----------
    products : MeasurementProducts
        From :func:`read_measurement`.
    tel : dishsurf.telescope.Telescope
        The description; its geometry digest must be the one recorded.

    Returns
    -------
    dishsurf.pipeline.EpochMeasurement
    """
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.epoch import geometry_digest
    from dishsurf.io.reference_map import read_map_sigma
    from dishsurf.pipeline import measure_epoch
    from dishsurf.surface.random_motion import MotionPrior

    prov = products.provenance
    if prov["geometry_digest"] != geometry_digest(tel):
        raise InputError(
            f"{products.path}: measured with another geometry than telescope {tel.name!r}"
        )
    opts = dict(prov["options"])
    prior = opts.pop("motion_prior")
    opts["prior_mm"] = tuple(opts["prior_mm"])
    ids = actuator_ids(tel.layout)
    ref_map = ref_sigma = now = None
    path = _input_again(prov["reference_map"], "reference map")
    if path is not None:
        ref_map, _ = read_actuator_values(path, ids, column="deviation_mm")
        ref_sigma = read_map_sigma(path, ids)
    path = _input_again(prov["actuators_now"], "actuator positions")
    if path is not None:
        now, _ = read_actuator_values(path, ids, column="position_mm")
    return measure_epoch(
        tel,
        None,
        None,
        targets=products.targets,
        structure=_structure_again(prov.get("structure_model")),
        motion_prior=None if prior is None else MotionPrior(**prior),
        reference_map=ref_map,
        reference_map_sigma_m=ref_sigma,
        actuators_now_m=now,
        **opts,
    )
