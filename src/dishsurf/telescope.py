"""Telescope descriptions: one TOML file per telescope, loaded into frozen, validated objects.

A file holds the optics, the frame, the panel rings (actuators are derived at the
shared corners), the measurement units, the targets, optional reference targets on
stable structure, the cameras and the measurement budget. Field names carry their
units (``focal_length_m``, ``lens_focal_length_mm``, ``azimuth_offset_deg``); the
derived geometry is SI (metres, radians). Cameras are written once per kind in the
frame of measurement unit 1 and repeated around the dish for every unit
(DESIGN.md s4: unit ``k`` is unit 1 turned by ``k * 360 / n_units`` about the axis).

Presets ship in ``dishsurf/data/telescopes`` (:data:`PRESETS`); ``load_telescope``
takes a preset name or a path. A bad file raises :class:`~dishsurf.errors.InputError`
naming the file, the field, the value and what was expected.

Examples
--------
>>> tel = load_telescope("qtt-paper")
>>> counts = tel.summary()
>>> counts["panels"], counts["actuators"], counts["targets"], counts["cameras"]
(1920, 2048, 320, 32)
"""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass as std_dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError, model_validator
from pydantic.dataclasses import dataclass

from dishsurf.camera.model import Camera, Intrinsics, pose_from_aim, pose_from_angles
from dishsurf.errors import InputError
from dishsurf.geometry.layout import PanelLayout
from dishsurf.geometry.paraboloid import normals, sag

__all__ = [
    "PRESETS",
    "CameraSpec",
    "MountedCamera",
    "ReferenceTable",
    "TargetTable",
    "Telescope",
    "load_telescope",
    "preset_names",
]

_CONFIG = ConfigDict(extra="forbid")
Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vector3 = tuple[float, float, float]


def preset_names():
    """Names of the telescope descriptions that ship with dishsurf."""
    folder = resources.files("dishsurf") / "data" / "telescopes"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


PRESETS = tuple(preset_names())


# --------------------------------------------------------------------------------------
# The file's sections.


@dataclass(frozen=True, config=_CONFIG)
class Secondary:
    """The subreflector."""

    radius_m: Positive
    effective_focal_length_m: Positive


@dataclass(frozen=True, config=_CONFIG)
class FeedLegs:
    """Feed legs (quadripod) that shadow the aperture."""

    count: Annotated[int, Field(ge=0)] = 0
    width_m: NonNegative = 0.0
    azimuth_deg: tuple[float, ...] = ()

    @model_validator(mode="after")
    def _one_azimuth_per_leg(self):
        if len(self.azimuth_deg) != self.count:
            raise ValueError(
                f"{self.count} feed legs need {self.count} azimuths, got {len(self.azimuth_deg)}"
            )
        return self


@dataclass(frozen=True, config=_CONFIG)
class Optics:
    """Primary optics."""

    focal_length_m: Positive
    diameter_m: Positive
    hub_radius_m: NonNegative = 0.0
    edge_taper_db: NonNegative = 10.0
    secondary: Secondary | None = None
    feed_legs: FeedLegs = FeedLegs()

    @model_validator(mode="after")
    def _hub_inside_dish(self):
        if self.hub_radius_m >= self.diameter_m / 2:
            raise ValueError(
                f"hub_radius_m {self.hub_radius_m} must be less than the radius of the dish"
            )
        return self


@dataclass(frozen=True, config=_CONFIG)
class Frame:
    """How the dish frame sits on the mount."""

    # The elevation at which the panels were set (gravity deformation is zero there).
    rigging_elevation_deg: Annotated[float, Field(ge=0, le=90)] = 45.0
    # +x lies along the elevation axis; true: it is the end about which a right-handed
    # rotation raises the elevation.
    x_axis_raises_elevation: bool = True


@dataclass(frozen=True, config=_CONFIG)
class PanelRings:
    """Panel rings; actuators are derived at the shared corners."""

    boundaries_m: tuple[float, ...]
    panels_per_ring: tuple[int, ...]
    azimuth_offset_deg: float = 0.0


@dataclass(frozen=True, config=_CONFIG)
class Actuators:
    """Actuator axes and stroke limits."""

    axis: Literal["normal", "axial"] = "normal"
    stroke_min_mm: float = -15.0
    stroke_max_mm: float = 15.0

    @model_validator(mode="after")
    def _ordered(self):
        if not self.stroke_min_mm < self.stroke_max_mm:
            raise ValueError("stroke_min_mm must be below stroke_max_mm")
        return self


@dataclass(frozen=True, config=_CONFIG)
class Units:
    """Measurement units: equal sectors around the axis."""

    count: Annotated[int, Field(ge=1)]
    azimuth_offset_deg: float = 0.0


@dataclass(frozen=True, config=_CONFIG)
class TargetRow:
    """One target of an explicit table; z is on the design surface."""

    id: str
    x_m: float
    y_m: float


@dataclass(frozen=True, config=_CONFIG)
class Targets:
    """Targets on the surface: a rule (radial lines x radii) or a table."""

    diameter_m: Positive = 0.1
    # The direction the target faces: the surface normal, or tilted from it toward
    # the hub (retro-reflective sheeting returns little beyond ~60 deg incidence).
    orientation: Literal["normal", "tilted"] = "normal"
    tilt_toward_hub_deg: tuple[float, ...] | float = 0.0
    lines: Annotated[int, Field(ge=1)] | None = None
    line_azimuth_offset_deg: float = 0.0
    radii_m: tuple[Positive, ...] = ()
    table: tuple[TargetRow, ...] = ()

    @model_validator(mode="after")
    def _rule_or_table(self):
        rule = self.lines is not None or bool(self.radii_m)
        if rule == bool(self.table):
            raise ValueError("give either lines and radii_m (a rule) or a table of targets")
        if rule and (self.lines is None or not self.radii_m):
            raise ValueError("a target rule needs both lines and radii_m")
        tilts = self.tilt_toward_hub_deg
        if isinstance(tilts, tuple) and (not rule or len(tilts) != len(self.radii_m)):
            raise ValueError("a list of tilts needs one value per radius of a target rule")
        return self


@dataclass(frozen=True, config=_CONFIG)
class ReferenceTarget:
    """A target on stable structure (not on the panels), for camera drift."""

    id: str
    position_m: Vector3
    diameter_m: Positive = 0.1


@dataclass(frozen=True, config=_CONFIG)
class CameraSpec:
    """One kind of camera, written in the frame of unit 1 and repeated per unit.

    Pointing: ``aim_m`` (a point), ``aim_surface_radius_m`` (the surface point at that
    radius in the unit's plane) or ``azimuth_deg`` + ``elevation_deg``; then ``roll_deg``.
    """

    name: str
    centre_m: Vector3
    lens_focal_length_mm: Positive
    pixel_size_um: Positive
    sensor_px: tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]]
    radius_range_m: tuple[NonNegative, Positive]
    units: Literal["all"] | tuple[int, ...] = "all"
    # Azimuth range (unit frame, deg) of the targets it is responsible for; by default
    # the unit's whole sector.
    sector_deg: tuple[float, float] | None = None
    aim_m: Vector3 | None = None
    aim_surface_radius_m: Positive | None = None
    aim_surface_azimuth_deg: float = 0.0
    azimuth_deg: float | None = None
    elevation_deg: float | None = None
    roll_deg: float = 0.0
    distortion: tuple[float, ...] = ()
    gain_e_per_dn: Positive = 1.0
    read_noise_e: NonNegative = 5.0
    full_well_e: Positive = 10_000.0
    exposures: Annotated[int, Field(ge=1)] = 1
    # Reference targets on the hub structure in this camera's view, for its drift:
    # where they appear (fractions of the sensor width and height) and how far away.
    reference_targets_uv: tuple[tuple[float, float], ...] = ()
    reference_distance_m: Positive = 8.0
    reference_diameter_m: Positive = 0.02

    @model_validator(mode="after")
    def _one_pointing(self):
        ways = [
            self.aim_m is not None,
            self.aim_surface_radius_m is not None,
            self.azimuth_deg is not None or self.elevation_deg is not None,
        ]
        if sum(ways) != 1:
            raise ValueError(
                "give exactly one pointing: aim_m, aim_surface_radius_m, or azimuth_deg "
                "with elevation_deg"
            )
        if ways[2] and (self.azimuth_deg is None or self.elevation_deg is None):
            raise ValueError("pointing by angles needs both azimuth_deg and elevation_deg")
        if len(self.distortion) not in (0, 4, 5, 8):
            raise ValueError(
                f"distortion takes 0, 4, 5 or 8 OpenCV coefficients, got {len(self.distortion)}"
            )
        if not self.radius_range_m[0] < self.radius_range_m[1]:
            raise ValueError("radius_range_m must be [inner, outer] with inner < outer")
        if self.sector_deg is not None and not self.sector_deg[0] <= self.sector_deg[1]:
            raise ValueError("sector_deg must be [start, end] with start <= end")
        if any(not (0 <= a <= 1 and 0 <= b <= 1) for a, b in self.reference_targets_uv):
            raise ValueError("reference_targets_uv are fractions of the sensor, within 0-1")
        return self


@dataclass(frozen=True, config=_CONFIG)
class Measurement:
    """Centroiding, target visibility and the accuracy budget."""

    # One image axis, one exposure, 1 sigma.
    centroid_precision_px: Positive = 1.0 / 30.0
    max_incidence_deg: Annotated[float, Field(gt=0, lt=90)] = 60.0
    edge_margin_px: NonNegative = 20.0
    exposure_interval_s: Positive = 1.0
    epoch_budget_s: Positive = 120.0
    camera_accuracy_mm: Positive = 0.05
    normal_rms_budget_mm: Positive = 0.015
    surface_rms_mm: Positive = 0.2


# --------------------------------------------------------------------------------------
# What is derived from a description.


@std_dataclass(frozen=True)
class TargetTable:
    """Every target on the dish.

    Attributes
    ----------
    ids : tuple of str
    xyz_m : (T, 3) ndarray
        On the design surface, dish frame.
    normals : (T, 3) ndarray
        Surface normals (the direction the method measures along).
    facing : (T, 3) ndarray
        The direction each target's face points (normal, or tilted toward the hub).
    line : (T,) int ndarray
        Radial line (rule) or -1 (table).
    radius_index : (T,) int ndarray
        Index into the rule's radii, or -1.
    """

    ids: tuple
    xyz_m: np.ndarray
    normals: np.ndarray
    facing: np.ndarray
    line: np.ndarray
    radius_index: np.ndarray

    def __len__(self):
        return len(self.ids)

    @property
    def radius_m(self):
        """Radius of each target, m."""
        return np.hypot(self.xyz_m[:, 0], self.xyz_m[:, 1])

    @property
    def azimuth_rad(self):
        """Azimuth of each target in [0, 2 pi)."""
        return np.mod(np.arctan2(self.xyz_m[:, 1], self.xyz_m[:, 0]), 2 * np.pi)

    def index(self, target_id):
        """Row of a target id."""
        try:
            return self.ids.index(target_id)
        except ValueError:
            raise InputError(f"no target {target_id!r}") from None


@std_dataclass(frozen=True)
class ReferenceTable:
    """Reference targets on stable structure (dish frame), for camera drift.

    Attributes
    ----------
    ids : tuple of str
    xyz_m : (R, 3) ndarray
    facing : (R, 3) ndarray
    diameter_m : (R,) ndarray
    """

    ids: tuple
    xyz_m: np.ndarray
    facing: np.ndarray
    diameter_m: np.ndarray

    def __len__(self):
        return len(self.ids)


@std_dataclass(frozen=True)
class MountedCamera:
    """A camera of one unit with the targets it is responsible for.

    Attributes
    ----------
    id : str
        ``U<unit>`` + the kind's name, e.g. ``U01C1``.
    unit : int
        1-based.
    spec : CameraSpec
    camera : dishsurf.camera.model.Camera
        Intrinsics and pose in the dish frame.
    targets : (K,) int ndarray
        Rows of the telescope's TargetTable it is assigned.
    """

    id: str
    unit: int
    spec: CameraSpec
    camera: Camera
    targets: np.ndarray


@dataclass(frozen=True, config=_CONFIG)
class Telescope:
    """A validated telescope description (see the module docstring)."""

    name: str
    optics: Optics
    panels: PanelRings
    units: Units
    targets: Targets
    cameras: tuple[CameraSpec, ...] = ()
    title: str = ""
    frame: Frame = Frame()
    actuators: Actuators = Actuators()
    reference_targets: tuple[ReferenceTarget, ...] = ()
    measurement: Measurement = Measurement()
    notes: str = ""

    @model_validator(mode="after")
    def _consistent(self):
        # Building the derived geometry here makes every inconsistency a load error.
        b = self.panels.boundaries_m
        if b and (
            b[0] < self.optics.hub_radius_m - 1e-9 or b[-1] > self.optics.diameter_m / 2 + 1e-9
        ):
            raise ValueError(
                f"panel boundaries span {b[0]}-{b[-1]} m, outside the surface "
                f"({self.optics.hub_radius_m}-{self.optics.diameter_m / 2} m)"
            )
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        for c in self.cameras:
            if c.units != "all" and not all(1 <= u <= self.units.count for u in c.units):
                raise ValueError(f"camera {c.name}: units must be within 1-{self.units.count}")
        return self

    # ---- geometry -------------------------------------------------------------------

    @property
    def focal_length_m(self):
        """Focal length of the design paraboloid, m."""
        return self.optics.focal_length_m

    @cached_property
    def layout(self):
        """The panel layout (panels and actuators)."""
        return PanelLayout(
            tuple(self.panels.boundaries_m),
            tuple(self.panels.panels_per_ring),
            np.radians(self.panels.azimuth_offset_deg),
        )

    def unit_azimuth_rad(self, unit):
        """Azimuth of the centre plane of a (1-based) unit."""
        return np.radians(self.units.azimuth_offset_deg) + 2 * np.pi * (unit - 1) / self.units.count

    @property
    def unit_half_width_rad(self):
        """Half the azimuth width of a unit's sector."""
        return np.pi / self.units.count

    @cached_property
    def target_table(self):
        """Every target (rule expanded), with normals and facing directions."""
        t = self.targets
        f = self.focal_length_m
        if t.table:
            ids = tuple(row.id for row in t.table)
            x = np.array([row.x_m for row in t.table])
            y = np.array([row.y_m for row in t.table])
            line = radius_index = np.full(len(ids), -1)
            tilt = np.full(len(ids), float(np.atleast_1d(t.tilt_toward_hub_deg)[0]))
        else:
            radii = np.asarray(t.radii_m, dtype=float)
            line, radius_index = np.divmod(np.arange(t.lines * len(radii)), len(radii))
            phi = np.radians(t.line_azimuth_offset_deg) + 2 * np.pi * line / t.lines
            x = radii[radius_index] * np.cos(phi)
            y = radii[radius_index] * np.sin(phi)
            ids = tuple(
                f"L{a + 1:02d}T{b + 1:02d}" for a, b in zip(line, radius_index, strict=True)
            )
            tilts = np.broadcast_to(np.asarray(t.tilt_toward_hub_deg, dtype=float), radii.shape)
            tilt = tilts[radius_index]
        if len(set(ids)) != len(ids):
            raise InputError(f"{self.name}: target ids must be unique")
        xyz = np.column_stack([x, y, sag(x, y, f)])
        n = normals(x, y, f)
        facing = _tilted_toward_hub(n, xyz, np.radians(tilt) if t.orientation == "tilted" else 0.0)
        return TargetTable(ids, xyz, n, facing, line, radius_index)

    @cached_property
    def cameras_mounted(self):
        """Every camera of every unit, with its pose in the dish frame."""
        out = []
        for unit in range(1, self.units.count + 1):
            for spec in self.cameras:
                if spec.units == "all" or unit in spec.units:
                    out.append(self._mount(spec, unit))
        return tuple(out)

    def camera(self, camera_id):
        """The mounted camera with this id."""
        for cam in self.cameras_mounted:
            if cam.id == camera_id:
                return cam
        raise InputError(
            f"no camera {camera_id!r}; cameras are {', '.join(c.id for c in self.cameras_mounted)}"
        )

    def _mount(self, spec, unit):
        turn = self.unit_azimuth_rad(unit)
        c, s = np.cos(turn), np.sin(turn)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        centre = rot @ np.asarray(spec.centre_m, dtype=float)
        intrinsics = Intrinsics(
            focal_length_m=spec.lens_focal_length_mm * 1e-3,
            pixel_size_m=spec.pixel_size_um * 1e-6,
            width_px=spec.sensor_px[0],
            height_px=spec.sensor_px[1],
            distortion=tuple(spec.distortion),
        )
        roll = np.radians(spec.roll_deg)
        if spec.azimuth_deg is not None:
            pose = pose_from_angles(
                centre,
                azimuth_rad=turn + np.radians(spec.azimuth_deg),
                elevation_rad=np.radians(spec.elevation_deg),
                roll_rad=roll,
            )
        else:
            if spec.aim_m is not None:
                aim_unit = np.asarray(spec.aim_m, dtype=float)
            else:
                r, phi = spec.aim_surface_radius_m, np.radians(spec.aim_surface_azimuth_deg)
                x, y = r * np.cos(phi), r * np.sin(phi)
                aim_unit = np.array([x, y, sag(x, y, self.focal_length_m)])
            pose = pose_from_aim(centre, rot @ aim_unit, roll_rad=roll)
        camera_id = f"U{unit:02d}{spec.name}"
        return MountedCamera(
            camera_id,
            unit,
            spec,
            Camera(intrinsics, pose, id=camera_id),
            self._assigned(spec, unit),
        )

    @cached_property
    def reference_table(self):
        """Reference targets: the file's explicit ones, then each camera's own.

        A camera's own reference targets sit where its ``reference_targets_uv`` say, at
        ``reference_distance_m`` along those rays, facing the camera.
        """
        ids, xyz, diameter, facing = [], [], [], []
        for ref in self.reference_targets:
            ids.append(ref.id)
            xyz.append(np.asarray(ref.position_m, dtype=float))
            diameter.append(ref.diameter_m)
            facing.append(np.array([0.0, 0.0, 1.0]))
        for mc in self.cameras_mounted:
            spec, cam = mc.spec, mc.camera
            if not spec.reference_targets_uv:
                continue
            w, h = cam.intrinsics.width_px, cam.intrinsics.height_px
            uv = np.array([(a * (w - 1), b * (h - 1)) for a, b in spec.reference_targets_uv])
            for k, ray in enumerate(cam.unproject(uv)):
                ids.append(f"{mc.id}R{k + 1}")
                xyz.append(cam.pose.centre_m + spec.reference_distance_m * ray)
                diameter.append(spec.reference_diameter_m)
                facing.append(-ray)
        n = len(ids)
        return ReferenceTable(
            tuple(ids),
            np.array(xyz, dtype=float).reshape(n, 3),
            np.array(facing, dtype=float).reshape(n, 3),
            np.array(diameter, dtype=float),
        )

    def references_seen(self, mounted):
        """Rows of the reference table that land on this camera's sensor (with margin)."""
        table = self.reference_table
        if not len(table):
            return np.zeros(0, dtype=int)
        uv = mounted.camera.project(table.xyz_m)
        margin = self.measurement.edge_margin_px
        return np.flatnonzero(mounted.camera.in_sensor(uv, margin_px=margin))

    def _assigned(self, spec, unit):
        """Targets in the camera's radius range and azimuth sector (edges included)."""
        tt = self.target_table
        lo, hi = spec.radius_range_m
        r = tt.radius_m
        offset = np.angle(np.exp(1j * (tt.azimuth_rad - self.unit_azimuth_rad(unit))))
        if spec.sector_deg is None:
            in_sector = np.abs(offset) <= self.unit_half_width_rad + 1e-9
        else:
            a, b = np.radians(spec.sector_deg)
            in_sector = (offset >= a - 1e-9) & (offset <= b + 1e-9)
        return np.flatnonzero((r >= lo - 1e-9) & (r <= hi + 1e-9) & in_sector)

    def summary(self):
        """Counts for people: panels, actuators, targets, cameras, reference targets."""
        return {
            "panels": len(self.layout.panels),
            "actuators": len(self.layout.actuators),
            "targets": len(self.target_table),
            "cameras": len(self.cameras_mounted),
            "reference_targets": len(self.reference_targets),
            "units": self.units.count,
        }


def _tilted_toward_hub(n, xyz, tilt_rad):
    """Normals turned in their meridian plane toward the axis by ``tilt_rad``."""
    tilt = np.broadcast_to(np.asarray(tilt_rad, dtype=float), (len(n),))
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    radial = np.zeros_like(n)
    ok = r > 0
    radial[ok, 0] = xyz[ok, 0] / r[ok]
    radial[ok, 1] = xyz[ok, 1] / r[ok]
    # The in-meridian direction perpendicular to n, pointing toward the axis.
    inward = -radial + (radial * n).sum(axis=1)[:, None] * n
    norm = np.linalg.norm(inward, axis=1)
    inward[norm > 0] /= norm[norm > 0, None]
    return np.cos(tilt)[:, None] * n + np.sin(tilt)[:, None] * inward


# --------------------------------------------------------------------------------------
# Loading.


def load_telescope(name_or_path):
    """Load a telescope description by preset name or file path.

    Parameters
    ----------
    name_or_path : str or Path
        A preset (:data:`PRESETS`) or a TOML file.

    Returns
    -------
    Telescope

    Raises
    ------
    InputError
        Unknown preset, missing or unparseable file, or a field that fails validation
        (the message names the file, the field, the value and what was expected).
    """
    path = Path(name_or_path)
    if not path.suffix and str(name_or_path) in PRESETS:
        path = Path(
            str(resources.files("dishsurf") / "data" / "telescopes" / f"{name_or_path}.toml")
        )
    elif not path.exists():
        if path.suffix:
            raise InputError(f"no such file: {path}")
        raise InputError(
            f"no telescope {str(name_or_path)!r}: give a file or one of {', '.join(PRESETS)}"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path.name}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    return telescope_from_dict(data, source=path.name)


def telescope_from_dict(data, *, source="<dict>"):
    """Validate a parsed description (a dict as from TOML) into a :class:`Telescope`.

    ``camera_defaults``, if present, fills fields missing from each ``cameras`` entry.
    """
    data = dict(data)
    defaults = data.pop("camera_defaults", {})
    if not isinstance(defaults, dict):
        raise InputError(f"{source}: camera_defaults must be a table")
    data["cameras"] = [
        {**defaults, **c} if isinstance(c, dict) else c for c in data.get("cameras", [])
    ]
    try:
        tel = TypeAdapter(Telescope).validate_python(data)
        # Derived geometry is validated on load, not on first use.
        _ = tel.layout, tel.target_table, tel.cameras_mounted
    except ValidationError as exc:
        raise InputError(f"{source}: {_first_error(exc)}") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    return tel


# pydantic's error types for a field the schema does not know.
_UNKNOWN = ("extra_forbidden", "unexpected_keyword_argument")


def _first_error(exc):
    """One line from pydantic's error: field path, value, what was expected.

    A misspelt field shows as two errors (the unknown name, the missing one); the
    unknown name explains both, so it is reported first, with the closest known name.
    """
    errors = sorted(exc.errors(include_url=False), key=lambda e: e["type"] not in _UNKNOWN)
    err = errors[0]
    loc = ""
    for part in err["loc"]:
        loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
    value = err.get("input")
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] in _UNKNOWN:
        missing = [str(e["loc"][-1]) for e in errors if e["type"] == "missing"]
        close = difflib.get_close_matches(str(err["loc"][-1]), missing, n=1)
        msg = "unknown field" + (f" (did you mean {close[0]}?)" if close else "")
    shown = "" if isinstance(value, dict) else f" = {value!r}"
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    return f"{loc or 'file'}{shown}: {msg}{more}"
