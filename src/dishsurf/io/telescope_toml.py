"""Writing a telescope description back to TOML, e.g. with a calibration added.

:func:`write_telescope` writes a :class:`~dishsurf.telescope.Telescope` (every field,
defaults included, so the file says everything the model holds) or a plain dict (as
given, after validating it) through the atomic writer: the file appears whole or not
at all. Loading what it wrote gives the same validated model and the same
:func:`~dishsurf.io.epoch.geometry_digest`.

Files a description names are written so that the copy finds them: a file in the
package's data folder as ``dishsurf:PATH`` (the presets' tables and structure
models), a file in or below the output's folder relative to it, any other by its
absolute path.

The TOML is written by ``tomli-w`` (the reader is the standard library's
``tomllib``): the writer works from the validated model, not from the source's
text, so there are no comments to keep; a description written back has none.

Examples
--------
>>> import tempfile, pathlib
>>> from dishsurf.telescope import load_telescope
>>> tel = load_telescope("generic-small")
>>> out = pathlib.Path(tempfile.mkdtemp()) / "copy.toml"
>>> _ = write_telescope(tel, out)
>>> load_telescope(out) == tel
True
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path

import tomli_w
from pydantic import TypeAdapter, ValidationError

from dishsurf.camera.model import Camera
from dishsurf.errors import InputError
from dishsurf.io.atomic import write_text
from dishsurf.telescope import Telescope, _first_error, package_data_dir, telescope_from_dict
from dishsurf.telescope_calibration import Calibration, CameraCalibration, SurveyedPoint

__all__ = ["calibrated_dict", "telescope_dict", "write_telescope"]

# The sections whose ``file`` or ``table`` names a file.
_FILE_KEYS = (("structure", "file"), ("panels", "table"), ("actuators", "table"))
# tomli-w writes every array one item a line; an array whose items are all on single
# lines is joined onto one line when it fits in this many characters.
_INLINE_CHARS = 88
_ARRAY = re.compile(r"\[\n((?:[ ]+[^\s\]][^\n]*,\n)+)[ ]*\]")


def _compact(text):
    """``text`` with short arrays on one line, as people write them; ``text`` itself
    if joining changed what it parses to (a string that looked like an array)."""

    def join(match):
        items = [line.strip()[:-1] for line in match.group(1).splitlines()]
        inline = "[" + ", ".join(items) + "]"
        return inline if len(inline) <= _INLINE_CHARS else match.group(0)

    out = text
    while (joined := _ARRAY.sub(join, out)) != out:  # innermost arrays first
        out = joined
    return out if tomllib.loads(out) == tomllib.loads(text) else text


def _portable(path, folder):
    """How a description in ``folder`` names the absolute ``path``."""
    path = Path(path)
    data = package_data_dir().resolve()
    if path.is_relative_to(data):
        return "dishsurf:" + path.relative_to(data).as_posix()
    if path.is_relative_to(folder):
        return path.relative_to(folder).as_posix()
    return str(path)


def telescope_dict(tel, folder="."):
    """A validated description as the dict a TOML file of it holds.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    folder : str or Path
        Where the file will be: the files it names are written relative to it.

    Returns
    -------
    dict
        Every field (None ones left out: TOML has no null), tuples as lists.
    """
    if not isinstance(tel, Telescope):
        raise InputError(f"expected a Telescope, got {type(tel).__name__}")
    doc = TypeAdapter(Telescope).dump_python(tel, exclude_none=True)
    folder = Path(folder).resolve()
    for section, key in _FILE_KEYS:
        if key in doc.get(section, {}):
            doc[section][key] = _portable(doc[section][key], folder)
    return _lists(doc)


def calibrated_dict(
    tel,
    *,
    calibration_id,
    date,
    survey_sha256,
    cameras=(),
    targets=None,
    references=None,
    folder=".",
):
    """A description's dict with a new ``[calibration]``, its lineage filled in.

    The parent is ``tel``'s own :func:`~dishsurf.io.epoch.geometry_digest` and the
    ancestors ``tel``'s lineage, so epochs of every earlier geometry stay readable. The
    new calibration replaces any calibration ``tel`` has (a camera, target or reference
    it leaves out is back to the design).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description calibrated.
    calibration_id : str
        The calibration's id.
    date : datetime.date or str
        The survey's date (ISO 8601).
    survey_sha256 : str
        SHA-256 (hex) of the survey file adjusted.
    cameras : iterable of Camera or CameraCalibration
        Calibrated cameras, their ids the mounted cameras' (a Camera's pose covariance,
        if wanted, comes through :meth:`CameraCalibration.from_camera`).
    targets, references : dict, optional
        Id -> ``(xyz_m, sigma_m)``: surveyed targets and reference targets, dish frame.
    folder : str or Path
        Where the file will be (see :func:`telescope_dict`).

    Returns
    -------
    dict
        For :func:`write_telescope`.
    """
    from dishsurf.io.epoch import geometry_digest

    cameras = tuple(cameras)
    if any(not isinstance(c, CameraCalibration | Camera) for c in cameras):
        raise InputError("cameras: expected dishsurf Camera or CameraCalibration objects")
    rows = [
        c if isinstance(c, CameraCalibration) else CameraCalibration.from_camera(c) for c in cameras
    ]

    def points(table):
        return tuple(
            SurveyedPoint(id=k, xyz_m=tuple(map(float, xyz)), sigma_m=float(sig))
            for k, (xyz, sig) in (table or {}).items()
        )

    try:
        cal = Calibration(
            id=calibration_id,
            date=date,
            survey_sha256=survey_sha256,
            parent_geometry_digest=geometry_digest(tel),
            ancestor_geometry_digests=tel.geometry_lineage,
            cameras=tuple(rows),
            targets=points(targets),
            references=points(references),
        )
    except ValidationError as exc:
        raise InputError(f"calibration: {_first_error(exc)}") from None
    doc = telescope_dict(tel, folder)
    doc["calibration"] = _lists(TypeAdapter(Calibration).dump_python(cal, exclude_none=True))
    return doc


def _lists(value):
    """``value`` with every tuple a list, as TOML reads arrays back."""
    if isinstance(value, dict):
        return {k: _lists(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_lists(v) for v in value]
    return value


def write_telescope(tel_or_dict, path, *, option=None):
    """Write a telescope description to a TOML file, atomically.

    Parameters
    ----------
    tel_or_dict : dishsurf.telescope.Telescope or dict
        A validated description, or a dict as from TOML (for instance a preset's
        with a ``[calibration]`` added); a dict is validated first, its relative
        file names taken relative to ``path``'s folder, and written as given.
    path : str or Path
        The TOML file to write.
    option : str, optional
        The command-line option that named ``path``, for messages.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    InputError
        A dict that is not a valid description (one line, as on loading).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if isinstance(tel_or_dict, Telescope):
        doc = telescope_dict(tel_or_dict, folder)
    elif isinstance(tel_or_dict, dict):
        telescope_from_dict(tel_or_dict, source=path.name, base_dir=folder)
        doc = tel_or_dict
    else:
        raise InputError(
            f"{path.name}: expected a Telescope or a dict, got {type(tel_or_dict).__name__}"
        )
    text = _compact(tomli_w.dumps(doc, multiline_strings=True))
    write_text(path, text, option=option)
    return Path(os.path.abspath(path))
