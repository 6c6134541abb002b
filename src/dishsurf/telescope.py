"""Telescope descriptions: one TOML file per telescope, loaded into frozen, validated objects.

A file holds the optics, the frame, the panel rings (actuators are derived at the
shared corners), the measurement units, the targets, optional reference targets on
stable structure, the cameras and the measurement budget. Field names carry their
units (``focal_length_m``, ``lens_focal_length_mm``, ``azimuth_offset_deg``); the
derived geometry is SI (metres, radians). Cameras are written once per kind in the
frame of measurement unit 1 and repeated around the dish for every unit
(DESIGN.md s4: unit ``k`` is unit 1 turned by ``k * 360 / n_units`` about the axis).

Presets ship in ``dishsurf/data/telescopes`` (:data:`PRESETS`); ``load_telescope``
takes a preset name or a path (:func:`resolve_telescope` says which it is: a path
always wins, ``preset:NAME`` always means the preset, and a bare name that is both
a preset and a file here is refused). A file whose ``name`` is a preset's but whose
content differs from it is refused: epochs record the name, and a later command
finding the telescope from an epoch would load the preset.

A description is checked as data (types, signs, finite numbers) and physically
(:func:`check_physics`): plausible F (0.1 m to 1 km) and D (0.3 m to 1 km), cameras
in front of the surface whose axes meet the dish, targets on the dish, plausible
lenses, pixels and actuator travel, unique ids. A bad file raises
:class:`~dishsurf.errors.InputError` with one line naming the file, the key (such
as ``cameras[3].centre_m``), the value and what was expected.

An optional ``[aperture]`` block (:class:`Aperture`) makes the dish an off-axis
section of the ``[optics]`` paraboloid: a circle of ``diameter_m`` about
``centre_m`` in the parent's frame, which the tables must lie in.

An optional ``[calibration]`` block (:mod:`dishsurf.telescope_calibration`) holds a
survey's result: per mounted camera its calibrated pose and lens, and the surveyed
places of targets and reference targets, which then replace the design's. A
description is written back to TOML by :func:`dishsurf.io.telescope_toml.write_telescope`.

Examples
--------
>>> tel = load_telescope("qtt-paper")
>>> counts = tel.summary()
>>> counts["panels"], counts["actuators"], counts["targets"], counts["cameras"]
(1920, 2048, 320, 32)
"""

from __future__ import annotations

import dataclasses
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
from dishsurf.geometry.layout_tables import read_layout_tables
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.telescope_calibration import Calibration, CameraCalibration

__all__ = [
    "PANEL_CORNERS",
    "PRESETS",
    "Aperture",
    "CameraSpec",
    "MotionPriorData",
    "MountedCamera",
    "ReferenceTable",
    "Structure",
    "TargetTable",
    "Telescope",
    "TelescopeSource",
    "check_physics",
    "load_telescope",
    "package_data_dir",
    "preset_names",
    "resolve_telescope",
]

# Every float of a description is finite: an inf or NaN is a mistake, never a setting.
_CONFIG = ConfigDict(extra="forbid", allow_inf_nan=False)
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
    """The subreflector: a convex hyperboloid inside the prime focus (Cassegrain) or a
    concave ellipsoid beyond it (Gregorian). ``radius_m`` is its rim, which blocks the
    centre of the aperture; ``effective_focal_length_m`` the focal length of the
    equivalent paraboloid (magnification times F)."""

    radius_m: Positive
    effective_focal_length_m: Positive
    kind: Literal["cassegrain", "gregorian"] = "cassegrain"


@dataclass(frozen=True, config=_CONFIG)
class FeedLegs:
    """Feed legs (quadripod) that shadow the aperture.

    Each leg is a straight strut of ``width_m`` from its foot on the surface at
    ``foot_radius_m`` (default: the rim) and azimuth ``azimuth_deg[k]`` to the apex
    on the axis at ``apex_height_m`` above the vertex (default: the focal length).
    A plane wave along the axis sees the strip the leg covers in projection; the
    converging wave between the dish and the focus a wedge beyond the foot
    (:mod:`dishsurf.simulate.beams`).
    """

    count: Annotated[int, Field(ge=0)] = 0
    width_m: NonNegative = 0.0
    azimuth_deg: tuple[float, ...] = ()
    foot_radius_m: Positive | None = None
    apex_height_m: Positive | None = None

    @model_validator(mode="after")
    def _one_azimuth_per_leg(self):
        if len(self.azimuth_deg) != self.count:
            raise ValueError(
                f"{self.count} feed legs need {self.count} azimuths, got {len(self.azimuth_deg)}"
            )
        if self.count and not self.width_m > 0:
            raise ValueError(f"{self.count} feed legs need width_m > 0, got {self.width_m}")
        return self


@dataclass(frozen=True, config=_CONFIG)
class Illumination:
    """The feed's amplitude over the aperture, falling to ``optics.edge_taper_db`` at the rim.

    * ``"pedestal"``: ``C + (1 - C) (1 - (r / R)^2)^power`` (a parabola on a
      pedestal), ``C = 10^(-taper / 20)`` the rim's amplitude;
    * ``"gaussian"``: ``exp(-ln(1 / C) (r / R)^2)``, the same rim amplitude.
    """

    kind: Literal["pedestal", "gaussian"] = "pedestal"
    power: Positive = 2.0

    def amplitude(self, radius_m, *, radius_rim_m, edge_taper_db):
        """Relative amplitude (1 on the axis) at ``radius_m`` (array_like, m); 0 beyond
        the rim."""
        r = np.asarray(radius_m, dtype=float) / radius_rim_m
        edge = 10.0 ** (-edge_taper_db / 20.0)
        if self.kind == "gaussian":
            a = np.exp(np.log(edge) * r**2)
        else:
            a = edge + (1.0 - edge) * np.clip(1.0 - r**2, 0.0, None) ** self.power
        return np.where(r <= 1.0, a, 0.0)


@dataclass(frozen=True, config=_CONFIG)
class Optics:
    """Primary optics, the subreflector, the feed legs, the hub and the illumination.

    ``system`` is the optics type: ``"prime_focus"`` (feed at the focus),
    ``"cassegrain"`` or ``"gregorian"`` (which need ``[optics.secondary]`` of that
    kind). Left out, it follows the description: the secondary's kind, else prime
    focus (:attr:`optics_type`). ``hub`` says whether the hub (r < ``hub_radius_m``,
    no panels) ``"blocks"`` the aperture (a cabin, the default) or ``"reflects"``
    (a fixed reflecting centre).
    """

    focal_length_m: Positive
    diameter_m: Positive
    hub_radius_m: NonNegative = 0.0
    edge_taper_db: NonNegative = 10.0
    system: Literal["prime_focus", "cassegrain", "gregorian"] | None = None
    hub: Literal["blocks", "reflects"] = "blocks"
    secondary: Secondary | None = None
    feed_legs: FeedLegs = FeedLegs()
    illumination: Illumination = Illumination()

    @model_validator(mode="after")
    def _hub_inside_dish(self):
        rim = self.diameter_m / 2
        if self.hub_radius_m >= rim:
            raise ValueError(
                f"hub_radius_m {self.hub_radius_m} must be less than the radius of the dish"
            )
        s = self.secondary
        if self.system == "prime_focus" and s is not None:
            raise ValueError(
                'system = "prime_focus" with an [optics.secondary]: expected no secondary, '
                'or system = "cassegrain" / "gregorian"'
            )
        if self.system in ("cassegrain", "gregorian"):
            if s is None:
                raise ValueError(f'system = "{self.system}" needs an [optics.secondary]')
            if s.kind != self.system:
                raise ValueError(
                    f'system = "{self.system}" but secondary.kind = "{s.kind}", expected '
                    "the same kind"
                )
        if s is not None and s.radius_m >= rim:
            raise ValueError(
                f"secondary.radius_m {s.radius_m} blocks the whole dish, expected less than "
                f"the radius {rim:g} m"
            )
        legs = self.feed_legs
        if legs.foot_radius_m is not None and not legs.foot_radius_m <= rim:
            raise ValueError(
                f"feed_legs.foot_radius_m {legs.foot_radius_m} lies beyond the rim, expected "
                f"at most {rim:g} m"
            )
        return self

    @property
    def optics_type(self):
        """``"prime_focus"``, ``"cassegrain"`` or ``"gregorian"``."""
        if self.system is not None:
            return self.system
        return "prime_focus" if self.secondary is None else self.secondary.kind

    def illumination_amplitude(self, radius_m):
        """The feed's relative amplitude at ``radius_m`` (array_like, m), 1 on the axis,
        ``edge_taper_db`` down at the rim, 0 beyond (no blockage)."""
        return self.illumination.amplitude(
            radius_m, radius_rim_m=self.diameter_m / 2.0, edge_taper_db=self.edge_taper_db
        )


@dataclass(frozen=True, config=_CONFIG)
class Aperture:
    """An off-axis aperture: a section of the parent paraboloid.

    The parent is the ``[optics]`` paraboloid (vertex at the origin, focal length
    ``optics.focal_length_m``); the aperture is the circle of diameter
    ``optics.diameter_m`` centred at ``centre_m = (x, y)`` in the parent's dish frame
    (aperture plane, m). Only a circular outline is supported (``outline =
    "circle"``); an elliptical or polygonal rim is not. Without ``[aperture]`` the
    centre is the parent's axis (an on-axis dish). Illumination weights, Ruze and
    Zernike terms are taken about the centre; the best-fit paraboloid stays the
    parent's.
    """

    centre_m: tuple[float, float] = (0.0, 0.0)
    outline: Literal["circle"] = "circle"


@dataclass(frozen=True, config=_CONFIG)
class Frame:
    """How the dish frame sits on the mount."""

    # The elevation at which the panels were set (gravity deformation is zero there).
    rigging_elevation_deg: Annotated[float, Field(ge=0, le=90)] = 45.0
    # +x lies along the elevation axis; true: it is the end about which a right-handed
    # rotation raises the elevation.
    x_axis_raises_elevation: bool = True


# Plausibility bounds of the counts a description expands: the largest dishes have a
# few thousand panels and targets (QTT about 2000 of each); ten times that leaves room;
# a value typed 10-1000 times too large is refused instead of taking minutes and GiB.
MAX_PANELS = 20_000
MAX_TARGETS = 20_000


@dataclass(frozen=True, config=_CONFIG)
class PanelRings:
    """Panel rings (actuators derived at the shared corners), or a panel table.

    Either the ring rule (``boundaries_m``, ``panels_per_ring``, ``azimuth_offset_deg``)
    or ``table``: a CSV of panels with their adjusters and outlines, beside the
    description (:mod:`dishsurf.geometry.layout_tables`), with ``[actuators] table``.
    """

    boundaries_m: tuple[float, ...] = ()
    panels_per_ring: tuple[int, ...] = ()
    azimuth_offset_deg: float = 0.0
    table: str | None = None

    @model_validator(mode="after")
    def _one_rule(self):
        if sum(self.panels_per_ring) > MAX_PANELS:
            raise ValueError(
                f"panels_per_ring sums to {sum(self.panels_per_ring)} panels, expected at "
                f"most {MAX_PANELS} (a count this large is a typo, and would not fit in memory)"
            )
        # Without a table the ring rule is checked when the layout is built.
        rings = bool(self.boundaries_m or self.panels_per_ring) or self.azimuth_offset_deg
        if self.table is not None and rings:
            raise ValueError(
                "give either the ring rule (boundaries_m, panels_per_ring, "
                "azimuth_offset_deg) or a panel table (table = a CSV file), not both"
            )
        return self


@dataclass(frozen=True, config=_CONFIG)
class Actuators:
    """Actuator axes and stroke limits (defaults of a table's blank cells), and the
    actuator table that goes with a ``[panels] table``."""

    axis: Literal["normal", "axial"] = "normal"
    stroke_min_mm: float = -15.0
    stroke_max_mm: float = 15.0
    table: str | None = None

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


# Which corner of a panel a ``placement = "panel_corners"`` target sits on, as the
# column of ``Panels.corners`` (inner-start, inner-end, outer-end, outer-start).
PANEL_CORNERS = {"inner_start": 0, "inner_end": 1, "outer_end": 2, "outer_start": 3}


@dataclass(frozen=True, config=_CONFIG)
class Targets:
    """Targets on the surface: a rule (radial lines x radii), a placement or a table.

    Four ways to say where the targets are, exactly one per description:

    * ``lines`` x ``radii_m``: targets on equally spaced radial lines, ids
      ``L<line:02d>T<radius:02d>`` (1-based);
    * ``placement = "actuators"``: one target at every actuator (shared panel corner)
      of the boundaries listed in ``boundaries`` (indices into ``panels.boundaries_m``,
      0 = innermost; all by default), id ``T`` + the actuator's id,
      ``TB<boundary:02d>-<index:03d>`` (the index counts that boundary's actuators
      in azimuth order from the panels' azimuth offset);
    * ``placement = "panel_corners"``: one target at one corner of every panel of the
      rings listed in ``rings`` (all by default); ``corner`` says which, one of
      :data:`PANEL_CORNERS` (default ``outer_start``, the paper's "upper-left"
      adjustment point), id ``TP<ring:02d>-<index:03d>``;
    * ``table``: explicit rows of id, x_m, y_m.

    A placed target sits exactly at its actuator's (x, y) on the design surface.

    Tilt toward the hub (``orientation = "tilted"``): ``tilt_toward_hub_deg`` is one
    value for all, one per radius of a lines rule, or, with ``tilt_radii_m`` (the
    same length, increasing), a table interpolated linearly over each target's radius
    (held constant beyond its ends), for any of the four ways.
    """

    diameter_m: Positive = 0.1
    # The direction the target faces: the surface normal, or tilted from it toward
    # the hub (retro-reflective sheeting returns little beyond ~60 deg incidence).
    orientation: Literal["normal", "tilted"] = "normal"
    tilt_toward_hub_deg: tuple[float, ...] | float = 0.0
    tilt_radii_m: tuple[NonNegative, ...] = ()
    lines: Annotated[int, Field(ge=1)] | None = None
    line_azimuth_offset_deg: float = 0.0
    radii_m: tuple[Positive, ...] = ()
    placement: Literal["actuators", "panel_corners"] | None = None
    boundaries: tuple[Annotated[int, Field(ge=0)], ...] = ()
    rings: tuple[Annotated[int, Field(ge=0)], ...] = ()
    corner: Literal["inner_start", "inner_end", "outer_end", "outer_start"] | None = None
    table: tuple[TargetRow, ...] = ()

    @model_validator(mode="after")
    def _one_way(self):
        rule = self.lines is not None or bool(self.radii_m)
        ways = [rule, self.placement is not None, bool(self.table)]
        if sum(ways) != 1:
            raise ValueError(
                "give exactly one of: lines and radii_m (a rule), placement "
                '("actuators" or "panel_corners") or a table of targets'
            )
        if rule and (self.lines is None or not self.radii_m):
            raise ValueError("a target rule needs both lines and radii_m")
        if rule and self.lines * len(self.radii_m) > MAX_TARGETS:
            raise ValueError(
                f"lines x radii_m = {self.lines} x {len(self.radii_m)} targets, expected at "
                f"most {MAX_TARGETS} (a count this large is a typo, and would not fit in memory)"
            )
        self._placement_options()
        self._tilts(rule)
        return self

    def _placement_options(self):
        """``boundaries``, ``rings`` and ``corner`` only with the placement they serve."""
        if self.boundaries and self.placement != "actuators":
            raise ValueError('boundaries chooses ring boundaries of placement = "actuators" only')
        if (self.rings or self.corner is not None) and self.placement != "panel_corners":
            raise ValueError('rings and corner belong to placement = "panel_corners" only')
        for key in ("boundaries", "rings"):
            values = getattr(self, key)
            if len(set(values)) != len(values):
                raise ValueError(
                    f"{key} = {list(values)} names one twice, expected distinct indices"
                )

    def _tilts(self, rule):
        tilts = np.atleast_1d(np.asarray(self.tilt_toward_hub_deg, dtype=float))
        if np.any(np.abs(tilts) >= 90):
            raise ValueError("tilt_toward_hub_deg must lie within -90 to 90 deg")
        if self.tilt_radii_m:
            radii = np.asarray(self.tilt_radii_m, dtype=float)
            if not isinstance(self.tilt_toward_hub_deg, tuple) or len(tilts) != len(radii):
                raise ValueError(
                    f"tilt_radii_m has {len(radii)} radii, expected a list tilt_toward_hub_deg "
                    "of the same length (one tilt per radius)"
                )
            if np.any(np.diff(radii) <= 0):
                raise ValueError("tilt_radii_m must increase")
        elif isinstance(self.tilt_toward_hub_deg, tuple) and (
            not rule or len(tilts) != len(self.radii_m)
        ):
            raise ValueError(
                "a list of tilts needs one value per radius of a target rule, or tilt_radii_m "
                "(the radii it is given at)"
            )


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
    # Depth of field (dishsurf.camera.defocus): the lens's f-number and the distance it
    # is focused at, m; None (either): sharp at every distance.
    f_number: Positive | None = None
    focus_distance_m: Positive | None = None
    # One distance per reference_targets_uv entry (m), for references at two or more
    # depths, which tell a shift of the camera from a turn; empty: all at
    # reference_distance_m.
    reference_distances_m: tuple[Positive, ...] = ()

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
class Structure:
    """The telescope's structural response: a ``dishsurf-structure/1`` folder.

    ``file`` is relative to the description's folder, or ``dishsurf:PATH`` for a model
    shipped in the package's data folder (the presets'); it is absolute once loaded. None
    means the dish is measured with rigid, focal and Zernike modes and the motion
    prior only. See docs/structure.md.
    """

    file: str | None = None


@dataclass(frozen=True, config=_CONFIG)
class MotionPriorData:
    """Motion beyond the modes the solve expects, as random fields (1 sigma).

    What :class:`dishsurf.surface.random_motion.MotionPrior` takes, with units in the
    names: normal motion beyond the modes and its correlation length, in-surface
    motion and its length, and independent per-point normal motion (panel setting).
    """

    # Bounded: beyond these a number is in another unit, and the solve's covariance
    # would overflow or be singular.
    normal_rms_mm: Annotated[float, Field(ge=0, le=100)]
    normal_length_m: Annotated[float, Field(ge=1e-3, le=1e4)]
    inplane_rms_mm: Annotated[float, Field(ge=0, le=100)]
    inplane_length_m: Annotated[float, Field(ge=1e-3, le=1e4)]
    setting_rms_mm: Annotated[float, Field(ge=0, le=100)] = 0.0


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
        Radial line (lines rule) or -1 (placement, table).
    radius_index : (T,) int ndarray
        Index into the rule's radii, the ring boundary a placed target sits on, or -1
        (table).
    sigma_m : (T,) ndarray or None
        The survey's 1-sigma of each surveyed target (NaN for the others); None
        without surveyed targets.
    """

    ids: tuple
    xyz_m: np.ndarray
    normals: np.ndarray
    facing: np.ndarray
    line: np.ndarray
    radius_index: np.ndarray
    sigma_m: np.ndarray | None = None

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
    sigma_m : (R,) ndarray or None
        The survey's 1-sigma of each surveyed reference (NaN for the others); None
        without surveyed references.
    """

    ids: tuple
    xyz_m: np.ndarray
    facing: np.ndarray
    diameter_m: np.ndarray
    sigma_m: np.ndarray | None = None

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
        Intrinsics and pose in the dish frame: the calibration's when it has this
        camera, else the design's.
    targets : (K,) int ndarray
        Rows of the telescope's TargetTable it is assigned.
    calibration : dishsurf.telescope_calibration.CameraCalibration or None
        The calibration's row of this camera (its pose covariance with it), or None.
    """

    id: str
    unit: int
    spec: CameraSpec
    camera: Camera
    targets: np.ndarray
    calibration: CameraCalibration | None = None


@dataclass(frozen=True, config=_CONFIG)
class Telescope:
    """A validated telescope description (see the module docstring)."""

    name: str
    optics: Optics
    panels: PanelRings
    # A telescope measured without hub cameras (laser scanner, holography) has no
    # units, targets or cameras.
    units: Units | None = None
    targets: Targets | None = None
    cameras: tuple[CameraSpec, ...] = ()
    title: str = ""
    frame: Frame = Frame()
    actuators: Actuators = Actuators()
    reference_targets: tuple[ReferenceTarget, ...] = ()
    measurement: Measurement = Measurement()
    structure: Structure = Structure()
    motion_prior: MotionPriorData | None = None
    notes: str = ""
    calibration: Calibration | None = None
    aperture: Aperture | None = None

    @model_validator(mode="after")
    def _consistent(self):
        _off_axis_supported(self)
        # Building the derived geometry here makes every inconsistency a load error.
        b = self.panels.boundaries_m
        if b and (
            b[0] < self.optics.hub_radius_m - 1e-9 or b[-1] > self.optics.diameter_m / 2 + 1e-9
        ):
            raise ValueError(
                f"panels.boundaries_m: the panel boundaries span {b[0]}-{b[-1]} m, outside the "
                f"surface, expected them within {self.optics.hub_radius_m}-"
                f"{self.optics.diameter_m / 2} m (optics.hub_radius_m to the rim)"
            )
        if (self.panels.table is None) != (self.actuators.table is None):
            raise ValueError(
                "panels.table and actuators.table: a panel table needs an actuator table "
                "and the other way round, expected both or neither"
            )
        if self.cameras and (self.units is None or self.targets is None):
            raise ValueError("cameras need [units] and [targets], expected both sections")
        for i, c in enumerate(self.cameras):
            if c.units != "all" and not all(1 <= u <= self.units.count for u in c.units):
                raise ValueError(
                    f"cameras[{i}].units = {list(c.units)}: expected units within "
                    f"1-{self.units.count} (units.count)"
                )
        return self

    # ---- geometry -------------------------------------------------------------------

    @property
    def aperture_centre_m(self):
        """Centre of the aperture in the dish frame, (2,) m: ``(0, 0)`` on axis."""
        if self.aperture is None:
            return np.zeros(2)
        return np.asarray(self.aperture.centre_m, dtype=float)

    @property
    def off_axis(self):
        """True when the aperture's centre is off the parent's axis."""
        return bool(np.any(self.aperture_centre_m != 0.0))

    def aperture_radius_m(self, xy_m):
        """Distance of aperture-plane points from the aperture's centre, m.

        Parameters
        ----------
        xy_m : (N, 2) array_like, m
            Dish-frame x, y (further columns, such as z, are ignored).

        Returns
        -------
        (N,) ndarray, m
            ``hypot(x - cx, y - cy)``: the radius Ruze, the taper and Zernike
            terms use; on axis exactly ``hypot(x, y)``.
        """
        xy = np.asarray(xy_m, dtype=float)
        if not self.off_axis:
            return np.hypot(xy[..., 0], xy[..., 1])
        c = self.aperture_centre_m
        return np.hypot(xy[..., 0] - c[0], xy[..., 1] - c[1])

    @property
    def structure_model(self):
        """The structure model named by ``[structure] file``, or None.

        Read once per process and content (:func:`dishsurf.structure.model_files.read_structure`
        caches it under its path and SHA-256), so an edited file is read again.

        Returns
        -------
        dishsurf.structure.model.StructureModel or None
        """
        if self.structure.file is None:
            return None
        from dishsurf.structure.model_files import read_structure

        return read_structure(self.structure.file)

    @property
    def focal_length_m(self):
        """Focal length of the design paraboloid, m."""
        return self.optics.focal_length_m

    def zernike(self, n, m):
        """The Zernike term ``(n, m)`` of this aperture: unit RMS on the disc of radius
        ``optics.diameter_m / 2`` about the aperture's centre.

        Returns
        -------
        dishsurf.structure.zernike.ZernikePattern
        """
        from dishsurf.structure.zernike import ZernikePattern

        centre = tuple(float(v) for v in self.aperture_centre_m)
        return ZernikePattern(n, m, self.optics.diameter_m / 2.0, centre_m=centre)

    @cached_property
    def layout(self):
        """The panel layout (panels and actuators): the rings, or the two tables."""
        if self.panels.table is not None:
            a = self.actuators
            return read_layout_tables(
                self.panels.table,
                a.table,
                axis_default=a.axis,
                stroke_limits_mm=(a.stroke_min_mm, a.stroke_max_mm),
                rim_m=self.optics.diameter_m / 2,
                centre_m=tuple(self.aperture_centre_m),
            )
        return PanelLayout(
            tuple(self.panels.boundaries_m),
            tuple(self.panels.panels_per_ring),
            np.radians(self.panels.azimuth_offset_deg),
        )

    @property
    def stroke_limits_m(self):
        """``(low, high)`` travel of the actuators, m: per actuator for a table layout."""
        limits = self.layout.stroke_limits_m
        if limits is not None:
            return limits
        return (self.actuators.stroke_min_mm * 1e-3, self.actuators.stroke_max_mm * 1e-3)

    def _units_needed(self):
        if self.units is None:
            raise InputError(f"{self.name} has no measurement units ([units] is not given)")

    def unit_azimuth_rad(self, unit):
        """Azimuth of the centre plane of a (1-based) unit."""
        self._units_needed()
        return np.radians(self.units.azimuth_offset_deg) + 2 * np.pi * (unit - 1) / self.units.count

    @property
    def unit_half_width_rad(self):
        """Half the azimuth width of a unit's sector."""
        self._units_needed()
        return np.pi / self.units.count

    @property
    def geometry_lineage(self):
        """Geometry digests this description's calibration descends from (parent
        first), or ``()`` without a calibration."""
        return () if self.calibration is None else self.calibration.lineage

    @cached_property
    def target_table(self):
        """Every target, with normals and facing directions: where the calibration's
        survey put it, else on the design surface (:attr:`designed_target_table`)."""
        design = self.designed_target_table
        surveyed = () if self.calibration is None else self.calibration.targets
        if not surveyed:
            return design
        xyz = design.xyz_m.copy()
        sigma = np.full(len(design), np.nan)
        for row in surveyed:
            k = design.index(row.id)
            xyz[k] = row.xyz_m
            sigma[k] = row.sigma_m
        # The method measures along the design normal at the target's (x, y).
        n = normals(xyz[:, 0], xyz[:, 1], self.focal_length_m)
        t = self.targets
        tilt = _tilt_deg(t, np.hypot(xyz[:, 0], xyz[:, 1]), design.radius_index)
        facing = _tilted_toward_hub(n, xyz, np.radians(tilt) if t.orientation == "tilted" else 0.0)
        return dataclasses.replace(design, xyz_m=xyz, normals=n, facing=facing, sigma_m=sigma)

    @cached_property
    def designed_target_table(self):
        """Every target (rule or placement expanded) on the design surface, with normals
        and facing directions."""
        t = self.targets
        f = self.focal_length_m
        if t is None:
            empty = np.zeros((0, 3))
            none = np.zeros(0, dtype=int)
            return TargetTable((), empty, empty, empty, none, none)
        if t.table:
            ids = tuple(row.id for row in t.table)
            x = np.array([row.x_m for row in t.table])
            y = np.array([row.y_m for row in t.table])
            line = radius_index = np.full(len(ids), -1)
        elif t.placement is not None:
            ids, x, y, radius_index = _placed_targets(t, self.layout)
            line = np.full(len(ids), -1)
        else:
            radii = np.asarray(t.radii_m, dtype=float)
            line, radius_index = np.divmod(np.arange(t.lines * len(radii)), len(radii))
            phi = np.radians(t.line_azimuth_offset_deg) + 2 * np.pi * line / t.lines
            x = radii[radius_index] * np.cos(phi)
            y = radii[radius_index] * np.sin(phi)
            ids = tuple(
                f"L{a + 1:02d}T{b + 1:02d}" for a, b in zip(line, radius_index, strict=True)
            )
        if len(set(ids)) != len(ids):
            raise InputError(f"{self.name}: target ids must be unique")
        xyz = np.column_stack([x, y, sag(x, y, f)])
        n = normals(x, y, f)
        tilt = _tilt_deg(t, np.hypot(x, y), radius_index)
        facing = _tilted_toward_hub(n, xyz, np.radians(tilt) if t.orientation == "tilted" else 0.0)
        return TargetTable(ids, xyz, n, facing, line, radius_index)

    @cached_property
    def cameras_mounted(self):
        """Every camera of every unit, with its pose in the dish frame: the
        calibration's pose and lens where it has the camera, else the design's."""
        if self.calibration is None or not self.calibration.cameras:
            return self.cameras_designed
        out = []
        for mc in self.cameras_designed:
            row = self.calibration.camera_row(mc.id)
            if row is not None:
                mc = dataclasses.replace(mc, camera=row.camera(mc.camera), calibration=row)
            out.append(mc)
        return tuple(out)

    @cached_property
    def cameras_designed(self):
        """Every camera of every unit with its designed pose and lens."""
        out = []
        for unit in range(1, 0 if self.units is None else self.units.count + 1):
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
        """Reference targets: the file's explicit ones, then each camera's own; where
        the calibration's survey put them, else as designed
        (:attr:`designed_reference_table`)."""
        design = self.designed_reference_table
        surveyed = () if self.calibration is None else self.calibration.references
        if not surveyed:
            return design
        xyz = design.xyz_m.copy()
        sigma = np.full(len(design), np.nan)
        for row in surveyed:
            k = design.ids.index(row.id)  # ids are checked on load
            xyz[k] = row.xyz_m
            sigma[k] = row.sigma_m
        return dataclasses.replace(design, xyz_m=xyz, sigma_m=sigma)

    @cached_property
    def designed_reference_table(self):
        """Reference targets as designed: the file's explicit ones, then each camera's own.

        A camera's own reference targets sit where its ``reference_targets_uv`` say in
        the designed camera, at ``reference_distance_m`` along those rays (or each at its
        ``reference_distances_m`` entry), facing the camera. They are on the
        structure, so a calibrated pose does not move them.
        """
        ids, xyz, diameter, facing = [], [], [], []
        for ref in self.reference_targets:
            ids.append(ref.id)
            xyz.append(np.asarray(ref.position_m, dtype=float))
            diameter.append(ref.diameter_m)
            facing.append(np.array([0.0, 0.0, 1.0]))
        for mc in self.cameras_designed:
            spec, cam = mc.spec, mc.camera
            if not spec.reference_targets_uv:
                continue
            w, h = cam.intrinsics.width_px, cam.intrinsics.height_px
            uv = np.array([(a * (w - 1), b * (h - 1)) for a, b in spec.reference_targets_uv])
            distances = spec.reference_distances_m or (spec.reference_distance_m,) * len(uv)
            if len(distances) != len(uv):
                raise InputError(
                    f"cameras {spec.name}: reference_distances_m gives {len(distances)} "
                    f"distances for {len(uv)} reference_targets_uv, expected one per entry"
                )
            for k, ray in enumerate(cam.unproject(uv)):
                ids.append(f"{mc.id}R{k + 1}")
                xyz.append(cam.pose.centre_m + distances[k] * ray)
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
            "units": 0 if self.units is None else self.units.count,
        }


# The farthest an aperture may reach from the parent's axis, in focal lengths: there
# the parent's surface is at 63 deg to the aperture plane and the focus sees it 127 deg
# off the axis; a section beyond is no reflector (a centre in mm read as m).
_PARENT_EXTENT_F = 4.0


def _off_axis_supported(tel):
    """Refuse what an off-axis description cannot (yet) hold, in one line."""
    if tel.aperture is None:
        return
    c = np.asarray(tel.aperture.centre_m, dtype=float)
    o = tel.optics
    reach = float(np.hypot(*c)) + o.diameter_m / 2
    if reach > _PARENT_EXTENT_F * o.focal_length_m:
        raise ValueError(
            f"aperture.centre_m = {list(tel.aperture.centre_m)}: the outline reaches "
            f"{reach:g} m from the parent's axis, expected at most {_PARENT_EXTENT_F:g} F = "
            f"{_PARENT_EXTENT_F * o.focal_length_m:g} m (the centre in m, on the parent)"
        )
    if not np.any(c != 0.0):
        return
    refused = (
        (o.hub_radius_m > 0, "optics.hub_radius_m > 0 (an off-axis aperture has no hub)"),
        (tel.panels.table is None, "the ring rule (expected [panels] table and [actuators] table)"),
        (o.secondary is not None, "[optics.secondary] (not modelled off axis)"),
        (o.feed_legs.count > 0, "[optics.feed_legs] (not modelled off axis)"),
        (tel.units is not None or tel.targets is not None, "[units] or [targets] (hub cameras)"),
    )
    for bad, what in refused:
        if bad:
            raise ValueError(f"an off-axis aperture (aperture.centre_m) cannot take {what}")


def _tilt_deg(targets, radius_m, radius_index):
    """Each target's tilt toward the hub, deg (see :class:`Targets`)."""
    tilts = np.asarray(targets.tilt_toward_hub_deg, dtype=float)
    if targets.tilt_radii_m:
        return np.interp(radius_m, np.asarray(targets.tilt_radii_m, dtype=float), tilts)
    if tilts.ndim:  # one per radius of a lines rule
        return tilts[radius_index]
    return np.full(len(radius_m), float(tilts))


def _chosen(key, wanted, available):
    """``wanted`` indices (all of ``available`` when empty), refused when out of range."""
    if not wanted:
        return np.arange(available)
    bad = [k for k in wanted if k >= available]
    if bad:
        raise InputError(
            f"{key} = {list(wanted)}: {bad[0]} is out of range, expected indices "
            f"0-{available - 1} ({available} {key} in [panels])"
        )
    return np.asarray(sorted(wanted))


def _placed_targets(targets, layout):
    """Ids, x, y and ring-boundary index of the targets of a placement rule.

    ``actuators``: every actuator of the chosen boundaries, id ``TB<b>-<k>`` after the
    actuator ``B<b>-<k>``; ``panel_corners``: the chosen corner of every panel of the
    chosen rings, id ``TP<ring>-<index>``, its boundary the corner's.
    """
    act = layout.actuators
    if layout.kind == "tables":
        if targets.placement != "actuators" or targets.boundaries:
            raise InputError(
                "a table layout has no rings or boundaries: expected placement = "
                '"actuators" without boundaries (one target per actuator)'
            )
        rows = np.arange(len(act))
        ids = tuple(f"T{a}" for a in act.ids)
    elif targets.placement == "actuators":
        boundary = np.asarray(act.boundary)
        keep = _chosen("boundaries", targets.boundaries, len(layout.boundaries_m))
        first = np.searchsorted(boundary, boundary)  # stored boundary by boundary
        index = np.arange(len(boundary)) - first
        rows = np.flatnonzero(np.isin(boundary, keep))
        ids = tuple(f"TB{boundary[i]:02d}-{index[i]:03d}" for i in rows)
    else:
        panels = layout.panels
        keep = _chosen("rings", targets.rings, layout.n_rings)
        which = np.flatnonzero(np.isin(panels.ring, keep))
        rows = panels.corners[which, PANEL_CORNERS[targets.corner or "outer_start"]]
        ids = tuple(f"TP{panels.ring[i]:02d}-{panels.index_in_ring[i]:03d}" for i in which)
    r, phi = act.radius_m[rows], act.azimuth_rad[rows]
    return ids, r * np.cos(phi), r * np.sin(phi), np.asarray(act.boundary)[rows]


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


@std_dataclass(frozen=True)
class TelescopeSource:
    """Where a description comes from.

    Attributes
    ----------
    path : pathlib.Path
        The TOML file read.
    preset : str or None
        The preset's name when a preset was asked for, else None (a file).
    """

    path: Path
    preset: str | None = None

    def __str__(self):
        return f"preset {self.preset}" if self.preset else f"file {self.path}"


_PRESET_PREFIX = "preset:"


def _preset_path(name):
    return Path(str(resources.files("dishsurf") / "data" / "telescopes" / f"{name}.toml"))


def resolve_telescope(name_or_path):
    """Decide whether a name means a preset or a file, and which file.

    A path (anything with a suffix or a folder, or an existing file) is a file; a
    bare preset name is the preset; ``preset:NAME`` is always the preset. A bare name
    that is a preset and also a file here is ambiguous and refused (a folder of that
    name is not a description, so the preset is meant).

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A preset name, ``preset:NAME`` or a TOML file.

    Returns
    -------
    TelescopeSource

    Raises
    ------
    InputError
        Unknown preset, missing file, or an ambiguous name.

    Examples
    --------
    >>> str(resolve_telescope("preset:generic-small"))
    'preset generic-small'
    """
    text = str(name_or_path)
    if text.startswith(_PRESET_PREFIX):
        name = text[len(_PRESET_PREFIX) :]
        if name not in PRESETS:
            raise InputError(f"no preset {name!r}, expected one of {', '.join(PRESETS)}")
        return TelescopeSource(_preset_path(name), name)
    path = Path(text)
    bare = not path.suffix and len(path.parts) == 1 and "/" not in text and "\\" not in text
    if bare and text in PRESETS:
        # A folder of that name (an output named after the telescope) is no rival.
        if path.is_file():
            raise InputError(
                f"{text!r} is both a preset and the file {path.resolve()}, expected one: "
                f"write ./{text} for the file or {_PRESET_PREFIX}{text} for the preset"
            )
        return TelescopeSource(_preset_path(text), text)
    if not path.exists():
        if bare:
            raise InputError(f"no telescope {text!r}: give a file or one of {', '.join(PRESETS)}")
        raise InputError(f"no such file: {path}")
    if not path.is_file():
        raise InputError(f"{path} is not a file, expected a telescope description (TOML)")
    return TelescopeSource(path)


def load_telescope(name_or_path, *, structure_must_exist=True):
    """Load a telescope description by preset name or file path.

    Parameters
    ----------
    name_or_path : str or Path
        A preset (:data:`PRESETS`, or ``preset:NAME``) or a TOML file; see
        :func:`resolve_telescope`.
    structure_must_exist : bool
        Refuse a ``[structure] file`` that does not exist (False only for the command
        that writes it, ``dishsurf structure generate``).

    Returns
    -------
    Telescope

    Raises
    ------
    InputError
        Unknown preset, missing or unparseable file, a field that fails validation
        or a physical check (the message names the file, the field, the value and
        what was expected), or a file named like a preset but differing from it.
    """
    where = resolve_telescope(name_or_path)
    data = _read_toml(where.path)
    name = data.get("name")
    if where.preset is None and isinstance(name, str) and name in PRESETS:
        preset = _read_toml(_preset_path(name))
        same = data == preset or _same_description(data, where, preset, structure_must_exist)
        if not same:
            raise InputError(
                f"{where.path.name}: name = {name!r} is the name of a preset, but this file "
                f"differs from the preset, expected a name of its own (epochs record the "
                f"name, and a command that finds the telescope from an epoch would load the "
                f"preset)"
            )
        if isinstance(same, Telescope):
            return same
    return telescope_from_dict(
        data,
        source=where.path.name,
        base_dir=where.path.parent,
        structure_must_exist=structure_must_exist,
    )


def _same_description(data, where, preset, structure_must_exist):
    """The file's description if it validates to the preset's (a preset written back
    by :func:`dishsurf.io.telescope_toml.write_telescope`: same model, other text) or
    to the preset with a ``[calibration]`` added, else None."""
    adapter = TypeAdapter(Telescope)
    path, name = where.path, data["name"]
    mine = telescope_from_dict(
        data, source=path.name, base_dir=path.parent, structure_must_exist=structure_must_exist
    )
    theirs = telescope_from_dict(preset, source=f"{name}.toml", base_dir=_preset_path(name).parent)
    if mine.calibration is not None:
        # The preset calibrated (``dishsurf calibrate``): its design, with a survey's
        # calibration (the epoch reader checks the calibration's lineage).
        design = dataclasses.replace(mine, calibration=None)
        if adapter.dump_python(design) == adapter.dump_python(theirs):
            return mine
    return mine if adapter.dump_python(mine) == adapter.dump_python(theirs) else None


def _read_toml(path):
    """A TOML file as a dict, or an InputError in one line."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(
            f"{path.name} line {line}: byte {data[exc.start]:#04x} is not UTF-8, expected a "
            f"UTF-8 file (TOML is UTF-8; was it saved as Latin-1?)"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path.name}: not valid TOML: {_one_line(exc)}") from None


_PACKAGE_PREFIX = "dishsurf:"


def _structure_resolved(data, source, base_dir, must_exist=True):
    """``data`` with ``[structure] file`` made absolute, refused when it is missing."""
    section = data.get("structure")
    if not isinstance(section, dict) or not isinstance(section.get("file"), str):
        return data  # absent, or a type error the validation names
    text = section["file"]
    if not text.strip() or text.strip() == _PACKAGE_PREFIX:
        raise InputError(
            f"{source}: structure.file = {text!r} names no folder, expected the path of a "
            "dishsurf-structure/1 folder (or leave [structure] out)"
        )
    path = _described_path(text, base_dir)
    if must_exist and not path.exists():
        raise InputError(
            f"{source}: structure.file = {section['file']!r}: no such file or folder "
            f"({path}), expected a dishsurf-structure/1 folder (dishsurf structure "
            f"generate writes one)"
        )
    return {**data, "structure": {**section, "file": str(path.resolve())}}


def package_data_dir():
    """The package's data folder, which ``dishsurf:PATH`` names in a description."""
    return Path(str(resources.files("dishsurf") / "data"))


def _described_path(text, base_dir):
    """A file a description names: ``dishsurf:PATH`` in the package's data folder
    (found wherever the description, or a copy of it, lives), else relative to
    ``base_dir`` (the working directory when None)."""
    if text.startswith(_PACKAGE_PREFIX):
        path = package_data_dir() / text[len(_PACKAGE_PREFIX) :]
    else:
        path = Path(text).expanduser()
    if not path.is_absolute():
        path = (Path.cwd() if base_dir is None else Path(base_dir)) / path
    return path


def _tables_resolved(data, source, base_dir):
    """``data`` with ``[panels] table`` and ``[actuators] table`` made absolute paths
    (``dishsurf:PATH`` as for the structure)."""
    out = dict(data)
    for key in ("panels", "actuators"):
        section = data.get(key)
        if not isinstance(section, dict) or not isinstance(section.get("table"), str):
            continue
        path = _described_path(section["table"], base_dir)
        if not path.is_file():
            raise InputError(
                f"{source}: {key}.table = {section['table']!r}: no such file ({path}), "
                "expected a CSV file beside the description"
            )
        out[key] = {**section, "table": str(path.resolve())}
    return out


def _one_line(exc):
    return " ".join(str(exc).split())


def telescope_from_dict(data, *, source="<dict>", base_dir=None, structure_must_exist=True):
    """Validate a parsed description (a dict as from TOML) into a :class:`Telescope`.

    ``camera_defaults``, if present, fills fields missing from each ``cameras`` entry.
    A relative ``[structure] file`` is taken relative to ``base_dir`` (the
    description's folder; the working directory when None) and must exist (unless
    ``structure_must_exist`` is False: the command that writes it). The description is
    then checked physically (:func:`check_physics`).
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a table of sections, got {type(data).__name__}")
    data = dict(data)
    data = _structure_resolved(data, source, base_dir, structure_must_exist)
    data = _tables_resolved(data, source, base_dir)
    defaults = data.pop("camera_defaults", {})
    if not isinstance(defaults, dict):
        raise InputError(f"{source}: camera_defaults must be a table")
    cameras = data.get("cameras", [])
    if not isinstance(cameras, list):
        raise InputError(f"{source}: cameras must be an array of tables ([[cameras]])")
    data["cameras"] = [{**defaults, **c} if isinstance(c, dict) else c for c in cameras]
    try:
        tel = TypeAdapter(Telescope).validate_python(data)
    except ValidationError as exc:
        raise InputError(f"{source}: {_first_error(exc)}") from None
    check_physics(tel, source=source)
    return tel


# --------------------------------------------------------------------------------------
# Physical checks.

# Plausible sizes of a reflector (DESIGN.md s3 and issue 9): below or above these, a
# number is in the wrong unit or the description is of something else.
_FOCAL_LENGTH_M = (0.1, 1000.0)
_DIAMETER_M = (0.3, 1000.0)
_LENS_MM = (1.0, 3000.0)
_PIXEL_UM = (0.5, 100.0)
# No reflector actuator travels further than this (QTT: +-15 mm).
_TRAVEL_MM = 100.0


def _plausible(source, key, value, bounds, unit, *, smaller, larger):
    """Refuse a value outside ``bounds``, naming the likely unit mistake."""
    lo, hi = bounds
    if lo <= value <= hi:
        return
    mistake = larger if value > hi else smaller
    hint = f"; was it in {mistake}?" if mistake else ""
    raise InputError(
        f"{source}: {key} = {value:g}: implausible for a reflector, expected {lo:g} to "
        f"{hi:g} {unit}{hint}"
    )


def check_physics(tel, *, source="<dict>"):
    """Check that a description is physically possible, not merely well typed.

    * ``optics``: F within 0.1 m to 1 km, D within 0.3 m to 1 km;
    * ``aperture`` (on loading): an outline within 4 F of the parent's axis, the
      tables' actuators and panel outlines inside the circle; off the axis no ring
      rule, hub, secondary, feed legs or hub cameras;
    * ``actuators``: a travel that contains 0 (the position at the reference
      epoch) and stays within +-100 mm;
    * ``targets``: every target on the dish, between the hub and the rim;
    * ``cameras``: plausible lens (1-3000 mm) and pixel (0.5-100 um), the optical
      centre in front of the reflecting surface (not behind the dish or below the
      surface), and the optical axis meeting the dish within its rim;
    * ids: unique camera names and mounted ids, target ids, reference target ids
      (also against the cameras' own reference targets), actuator ids;
    * ``calibration``: every row's id is a mounted camera, target or reference target
      of the description, a surveyed target lies within ``off_surface_tolerance_m``
      of the design surface (along its normal), and each calibrated camera is in front
      of the surface with its axis on the dish.

    Parameters
    ----------
    tel : Telescope
        A description that passed the schema.
    source : str, optional
        The file's name, for messages.

    Raises
    ------
    InputError
        The first failed check, in one line: the file, the key, the value and what
        was expected.
    """
    o = tel.optics
    _plausible(
        source,
        "optics.focal_length_m",
        o.focal_length_m,
        _FOCAL_LENGTH_M,
        "m",
        smaller=None,
        larger="mm",
    )
    _plausible(
        source, "optics.diameter_m", o.diameter_m, _DIAMETER_M, "m", smaller=None, larger="mm"
    )
    a = tel.actuators
    for key, value in (("stroke_min_mm", a.stroke_min_mm), ("stroke_max_mm", a.stroke_max_mm)):
        _plausible(
            source,
            f"actuators.{key}",
            value,
            (-_TRAVEL_MM, _TRAVEL_MM),
            "mm",
            smaller="um",
            larger="um",
        )
    if not a.stroke_min_mm <= 0.0 <= a.stroke_max_mm:
        raise InputError(
            f"{source}: actuators.stroke_min_mm, stroke_max_mm = {a.stroke_min_mm:g}, "
            f"{a.stroke_max_mm:g}: a travel without 0, expected stroke_min_mm <= 0 <= "
            f"stroke_max_mm (positions are counted from the reference epoch's)"
        )
    names = {}
    for i, cam in enumerate(tel.cameras):
        if cam.name in names:
            raise InputError(
                f"{source}: cameras[{i}].name = {cam.name!r}: the name of cameras"
                f"[{names[cam.name]}] too, expected unique camera names"
            )
        names[cam.name] = i
        _plausible(
            source,
            f"cameras[{i}].lens_focal_length_mm",
            cam.lens_focal_length_mm,
            _LENS_MM,
            "mm",
            smaller="m",
            larger="um",
        )
        _plausible(
            source,
            f"cameras[{i}].pixel_size_um",
            cam.pixel_size_um,
            _PIXEL_UM,
            "um",
            smaller="mm",
            larger="nm",
        )
    seen = {}
    if tel.targets is not None and tel.targets.table:
        for k, row in enumerate(tel.targets.table):
            if row.id in seen:
                raise InputError(
                    f"{source}: targets.table[{k}].id = {row.id!r}: the id of targets.table"
                    f"[{seen[row.id]}] too, expected unique target ids"
                )
            seen[row.id] = k
    # Derived geometry is built, and so validated, on load, not on first use; an error
    # there is named by the section it comes from.
    layout = _derived(source, "panels", lambda: tel.layout)
    _check_calibration(tel, source)
    targets = _derived(source, "targets", lambda: tel.target_table)
    for i, spec in enumerate(tel.cameras):
        # Every unit's camera is the first one's turned about the axis.
        units = (1,) if spec.units == "all" else spec.units[:1]
        for unit in units:
            _derived(source, f"cameras[{i}]", lambda spec=spec, unit=unit: tel._mount(spec, unit))
    mounted = _derived(source, "cameras", lambda: tel.cameras_mounted)
    references = _derived(source, "reference_targets", lambda: tel.reference_table)
    _targets_on_dish(tel, targets, source)
    _unique_ids(tel, layout, targets, mounted, references, source)
    for i, spec in enumerate(tel.cameras):
        mc = next((m for m in mounted if m.spec is spec and m.calibration is None), None)
        if mc is not None:
            _camera_sees_dish(tel, i, spec, mc, source)
    # A calibrated camera is its own: each is checked.
    for mc in mounted:
        if mc.calibration is not None:
            _camera_sees_dish(tel, tel.cameras.index(mc.spec), mc.spec, mc, source)


def _check_calibration(tel, source):
    """The calibration's ids name the description's cameras, targets and references,
    and its surveyed targets lie within its tolerance of the design surface."""
    cal = tel.calibration
    if cal is None:
        return
    # Targets first: mounting a camera assigns it the (surveyed) targets.
    targets = _derived(source, "targets", lambda: tel.designed_target_table)
    _known_ids(source, "targets", cal.targets, targets.ids, "target")
    designed = _derived(source, "cameras", lambda: tel.cameras_designed)
    _known_ids(source, "cameras", cal.cameras, [m.id for m in designed], "mounted camera")
    references = _derived(source, "reference_targets", lambda: tel.designed_reference_table)
    _known_ids(source, "references", cal.references, references.ids, "reference target")
    f, tol = tel.focal_length_m, cal.off_surface_tolerance_m
    for k, row in enumerate(cal.targets):
        x, y, z = row.xyz_m
        # Distance along the normal, to first order in the offset (the offsets allowed
        # are millimetres on a surface curved over metres).
        off = (z - float(sag(x, y, f))) * float(normals(np.array([x]), np.array([y]), f)[0, 2])
        if abs(off) > tol:
            raise InputError(
                f"{source}: calibration.targets[{k}].xyz_m = {list(row.xyz_m)}: target "
                f"{row.id} lies {off:+.4g} m off the design surface, expected within "
                f"calibration.off_surface_tolerance_m = {tol:g} m"
            )


def _known_ids(source, key, rows, ids, what):
    """Every row's id among ``ids``, else a one-line refusal."""
    known = set(ids)
    for k, row in enumerate(rows):
        if row.id not in known:
            shown = ", ".join(list(ids)[:4]) + (", ..." if len(ids) > 4 else "")
            raise InputError(
                f"{source}: calibration.{key}[{k}].id = {row.id!r}: no such {what}, expected "
                f"an id of the description ({shown or 'it has none'})"
            )


def _derived(source, key, build):
    """``build()``, with an InputError from it named by file and key."""
    try:
        return build()
    except InputError as exc:
        raise InputError(f"{source}: {key}: {exc}") from None


def _targets_on_dish(tel, targets, source):
    """Every target between the hub and the rim (a surveyed one within the calibration's
    off-surface tolerance of them: a rim target's survey noise may put it just beyond)."""
    hub, rim = tel.optics.hub_radius_m, tel.optics.diameter_m / 2
    r = targets.radius_m
    slack = np.full(len(r), 1e-9)
    if tel.calibration is not None:
        surveyed = {p.id for p in tel.calibration.targets}
        tol = tel.calibration.off_surface_tolerance_m
        slack[[k for k, i in enumerate(targets.ids) if i in surveyed]] = tol
    bad = np.flatnonzero((r > rim + slack) | (r < hub - slack))
    if not bad.size:
        return
    k = int(bad[0])
    t = tel.targets
    surveyed = [] if tel.calibration is None else [p.id for p in tel.calibration.targets]
    if targets.ids[k] in surveyed:
        key = f"calibration.targets[{surveyed.index(targets.ids[k])}].xyz_m"
    elif t.table:
        key = f"targets.table[{k}] (x_m, y_m) = ({t.table[k].x_m:g}, {t.table[k].y_m:g})"
    elif t.placement is not None:
        key = f"targets.placement = {t.placement!r}"
    else:
        j = int(targets.radius_index[k])
        key = f"targets.radii_m[{j}] = {t.radii_m[j]:g}"
    where = "beyond the rim" if r[k] > rim else "inside the hub"
    raise InputError(
        f"{source}: {key}: target {targets.ids[k]} at r = {r[k]:g} m is {where}, expected a "
        f"target on the dish ({hub:g} m <= r <= {rim:g} m)"
    )


def _unique_ids(tel, layout, targets, mounted, references, source):
    """Unique mounted camera ids, target ids, reference ids and actuator ids."""
    ids = [m.id for m in mounted]
    if len(set(ids)) != len(ids):
        twice = sorted({i for i in ids if ids.count(i) > 1})
        raise InputError(
            f"{source}: cameras: the mounted camera id {twice[0]} comes twice (unit number + "
            f"name), expected names that keep the ids unique"
        )
    seen = {}
    own = len(tel.reference_targets)
    target_ids = set(targets.ids)
    for k, ref_id in enumerate(references.ids):
        clash = seen.get(ref_id)
        if clash is None and ref_id in target_ids:
            clash = f"target {ref_id}"
        elif clash is not None:
            clash = f"reference_targets[{clash}]" if clash < own else "a camera's own reference"
        if clash is not None:
            key = f"reference_targets[{k}].id" if k < own else "cameras.reference_targets_uv"
            raise InputError(
                f"{source}: {key} = {ref_id!r}: the id of {clash} too, expected unique "
                f"reference target ids"
            )
        seen[ref_id] = k
    # Actuator ids (B<boundary>-<index>) follow from the layout; two actuators at one
    # place would be one actuator under two ids.
    act = layout.actuators
    if layout.kind == "tables":  # ids are checked by the table reader
        key = np.round(act.xyz(tel.focal_length_m)[:, :2], 9)
    else:
        key = np.column_stack([act.boundary, np.round(np.mod(act.azimuth_rad, 2 * np.pi), 9)])
    if len(np.unique(key, axis=0)) != len(key):
        raise InputError(
            f"{source}: panels: two actuators at one place, expected one actuator (and id) "
            f"per shared panel corner"
        )


def _pointing_key(spec):
    if spec.aim_m is not None:
        return "aim_m", spec.aim_m
    if spec.aim_surface_radius_m is not None:
        return "aim_surface_radius_m", spec.aim_surface_radius_m
    return "azimuth_deg, elevation_deg", (spec.azimuth_deg, spec.elevation_deg)


def _camera_sees_dish(tel, i, spec, mc, source):
    """The camera in front of the reflecting surface, its axis meeting the dish."""
    f, rim = tel.focal_length_m, tel.optics.diameter_m / 2
    c = np.asarray(mc.camera.pose.centre_m, dtype=float)
    r_c = float(np.hypot(c[0], c[1]))
    surface = float(sag(min(r_c, rim), 0.0, f))
    name = f"cameras[{i}]"
    if mc.calibration is not None:
        j = [r.id for r in tel.calibration.cameras].index(mc.id)
        name = f"calibration.cameras[{j}]"
    if not c[2] > surface:
        where = "behind the dish" if c[2] < 0 or r_c > rim else "below the surface"
        centre = spec.centre_m if mc.calibration is None else mc.calibration.centre_m
        shown = ", ".join(f"{v:g}" for v in centre)
        raise InputError(
            f"{source}: {name}.centre_m = [{shown}]: the camera is {where} (z = "
            f"{c[2]:g} m at r = {r_c:g} m), expected a point in front of the reflecting surface "
            f"(z > {surface:g} m there)"
        )
    hit = _axis_hit_radius(c, np.asarray(mc.camera.pose.optical_axis, dtype=float), f, rim)
    if hit is None or hit > rim + 1e-9:
        key, value = _pointing_key(spec)
        if mc.calibration is not None:
            key, value = "rotation_vector_rad", mc.calibration.rotation_vector_rad
        problem = (
            "points away from the dish"
            if hit is None
            else f"meets the surface at r = {hit:g} m, beyond the rim"
        )
        raise InputError(
            f"{source}: {name}.{key} = {value!r}: the optical axis of {mc.id} {problem}, "
            f"expected an axis that meets the dish within r = {rim:g} m"
        )


def _axis_hit_radius(c, a, f, rim):
    """Radius where the ray ``c + t a`` (t > 0) first meets the design surface within
    the rim (else the first meeting beyond it), None if it never does.

    On the ray, ``x^2 + y^2 - 4 F z = A t^2 + B t + C`` with the coefficients below.
    """
    A = a[0] ** 2 + a[1] ** 2
    B = 2 * (c[0] * a[0] + c[1] * a[1]) - 4 * f * a[2]
    C = c[0] ** 2 + c[1] ** 2 - 4 * f * c[2]
    if A > 1e-12:
        disc = B * B - 4 * A * C
        if disc < 0:
            return None
        roots = sorted(((-B - np.sqrt(disc)) / (2 * A), (-B + np.sqrt(disc)) / (2 * A)))
    elif abs(B) > 1e-12:
        roots = [-C / B]
    else:
        return None
    radii = [float(np.hypot(*(c[:2] + t * a[:2]))) for t in roots if t > 0]
    if not radii:
        return None
    inside = [r for r in radii if r <= rim + 1e-9]
    return inside[0] if inside else radii[0]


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
        if close:
            msg = f"unknown field (did you mean {close[0]}?)"
        else:
            msg = "unknown field" + (f"; missing: {', '.join(missing)}" if missing else "")
    shown = "" if isinstance(value, dict) else f" = {value!r}"
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    if not loc:  # a check of the whole description, which names its keys itself
        return f"{msg}{more}"
    return f"{loc}{shown}: {msg}{more}"
