"""Everything a measurement reads, read and checked in one place.

A command, a service or a notebook that measures an epoch reads the same inputs: the
telescope (named, or the one the epoch names), the reference epoch and the epoch
(checked as a pair), and optionally the absolute state at the reference epoch and the
actuator positions now. :func:`read_measurement_inputs` reads them all, refuses what
cannot be used and returns what a person should be told as notes, not as prints.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

__all__ = ["MeasurementInputs", "read_measurement_inputs"]


@dataclass(frozen=True)
class MeasurementInputs:
    """The inputs of one measurement, read.

    Attributes
    ----------
    telescope : dishsurf.telescope.Telescope
    reference, epoch : dishsurf.io.epoch.Epoch
    reference_map_m : (A,) ndarray or None
        Normal deviation at each actuator at the reference epoch, m.
    reference_map_sigma_m : (A,) ndarray or None
        Its 1-sigma, m, from the map's ``sigma_mm`` column (None: no column, or one of
        ``nan`` only).
    actuators_now_m : (A,) ndarray or None
        Actuator positions now relative to the reference epoch, m.
    reference_map_path, actuators_now_path : Path or None
        The files they came from (for the provenance).
    notes : tuple of str
        Warnings for the person measuring (one line each).
    """

    telescope: object
    reference: object
    epoch: object
    reference_map_m: object = None
    actuators_now_m: object = None
    reference_map_sigma_m: object = None
    reference_map_path: Path | None = None
    actuators_now_path: Path | None = None
    notes: tuple = ()


def _elevation_note(meta, reference):
    el_map, el_ref = meta.get("elevation_deg"), reference.meta.get("elevation_deg")
    if el_map is None:
        return "the reference map does not say at which elevation it was measured"
    if el_ref is not None and abs(float(el_map) - float(el_ref)) > 1.0:
        return (
            f"the reference map was measured at {float(el_map):g} deg elevation, the "
            f"reference epoch at {float(el_ref):g} deg: gravity differs between them"
        )
    return None


def _epoch_note(meta, reference):
    # A renewed map names the epoch it describes (dishsurf reference renew).
    named, actual = meta.get("reference_content_id"), reference.meta.get("content_id")
    if named and actual and named != actual:
        return (
            f"the reference map describes epoch {named[:12]}, the reference epoch is "
            f"{actual[:12]}: measure against the epoch the map was renewed for"
        )
    return None


def read_measurement_inputs(
    reference_dir,
    epoch_dir,
    *,
    telescope=None,
    reference_map=None,
    actuators_now=None,
    accept_geometry=False,
    accept_units=False,
):
    """Read and check the inputs of a measurement.

    Parameters
    ----------
    reference_dir, epoch_dir : str or Path
        The two epoch folders.
    telescope : str or Path, optional
        Preset or description file; default: the one the epoch names.
    reference_map : str or Path, optional
        CSV of ``deviation_mm`` per actuator at the reference epoch, optionally with
        its ``sigma_mm`` (a stroke table of an earlier measurement reads as one).
    actuators_now : str or Path, optional
        CSV of ``position_mm`` per actuator, relative to the reference epoch; checked
        against the actuators' travel.
    accept_geometry : bool
        Read epochs of another camera and target geometry than the telescope's.
    accept_units : bool
        Take actuator values implausible in mm (or beyond the travel) as given.

    Returns
    -------
    MeasurementInputs

    Raises
    ------
    InputError
        Any input that cannot be used: an incomplete or edited epoch, a pair that
        does not belong together (same, swapped, other cameras), a bad map.
    """
    from dishsurf.actuators.corrections import actuator_ids
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.epoch import read_epoch, read_epoch_meta
    from dishsurf.io.reference_map import read_map_sigma
    from dishsurf.photogrammetry.epoch import check_pair
    from dishsurf.telescope import load_telescope

    tel = load_telescope(telescope or read_epoch_meta(epoch_dir)["telescope"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reference = read_epoch(reference_dir, telescope=tel, accept_geometry=accept_geometry)
        epoch = read_epoch(epoch_dir, telescope=tel, accept_geometry=accept_geometry)
        check_pair(tel, reference, epoch)
        ids = actuator_ids(tel.layout)
        ref_map = ref_sigma = now = None
        notes = []
        if reference_map is not None:
            ref_map, meta = read_actuator_values(
                reference_map, ids, column="deviation_mm", accept_units=accept_units
            )
            ref_sigma = read_map_sigma(reference_map, ids, accept_units=accept_units)
            notes.append(_elevation_note(meta, reference))
            notes.append(_epoch_note(meta, reference))
        if actuators_now is not None:
            travel = (tel.actuators.stroke_min_mm, tel.actuators.stroke_max_mm)
            now, _ = read_actuator_values(
                actuators_now,
                ids,
                column="position_mm",
                travel_mm=travel,
                accept_units=accept_units,
            )
    # An epoch of the geometry a calibration calibrates is read with a note.
    notes = [str(w.message) for w in caught] + [
        *reference.notes,
        *epoch.notes,
        *filter(None, notes),
    ]
    return MeasurementInputs(
        telescope=tel,
        reference=reference,
        epoch=epoch,
        reference_map_m=ref_map,
        reference_map_sigma_m=ref_sigma,
        actuators_now_m=now,
        reference_map_path=None if reference_map is None else Path(reference_map),
        actuators_now_path=None if actuators_now is None else Path(actuators_now),
        notes=tuple(notes),
    )
