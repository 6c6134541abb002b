"""The stages wired together: an epoch against its reference -> actuator strokes.

:func:`measure_epoch` runs

1. every camera's target offsets, with drift removed
   (:func:`dishsurf.photogrammetry.epoch.target_displacements`);
2. one weighted least-squares solve in image space for the dish's rigid motion
   relative to the hub, a focal change and surface modes (the load cases of the
   telescope's structure model, :mod:`dishsurf.structure.model`, and Zernike terms),
   with the motion beyond them as random fields (the telescope's motion prior), from
   both image axes of every usable reading (:mod:`dishsurf.surface.image_solve`);
3. the solved surface relative to the best-fit paraboloid of the design focal length
   (free focal length as an option), the removed rigid terms reported as a pointing
   offset and a feed correction, plus the absolute state at the reference epoch
   (``reference_map``, default zero);
4. the strokes that cancel it through the panel model, shared corners solved
   together (:mod:`dishsurf.actuators`), and the predicted result: the residual over
   the surface, its illumination-weighted half-path RMS and Ruze efficiencies.

The cameras measure change since the reference epoch; the absolute surface at that
epoch must come from elsewhere (holography, a laser scan, the last setting).
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from dishsurf.actuators.correction import beam_correction, correct_surface, paraboloid_terms
from dishsurf.actuators.panels import actuator_axes, actuator_normals, influence_matrix
from dishsurf.errors import DishsurfWarning, InputError
from dishsurf.geometry.paraboloid import normals, sag
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.find import DEFAULT_CENTRE_UNCERTAINTY_M, DEFAULT_POSE_UNCERTAINTY_DEG
from dishsurf.surface.image_solve import (
    Readings,
    choose_zernike_order,
    design_matrix,
    reading_jacobians,
    solve_image_space,
)
from dishsurf.surface.modes import (
    cases_in_span,
    combine,
    focal_mode,
    rigid_modes,
    structure_modes,
    zernike_normal_modes,
    zernike_tangential_modes,
)
from dishsurf.surface.prior_scale import prior_scale_note
from dishsurf.surface.random_motion import MotionPrior, ReadingGains, fit_motion_prior

__all__ = [
    "USABLE_FLAGS",
    "EpochMeasurement",
    "TruthBestFit",
    "default_motion_prior",
    "measure_epoch",
    "measurement_basis",
    "panel_sample_points",
    "resolve_structure",
    "truth_after_best_fit",
    "truth_best_fit",
]

# Readings with only these flags still carry good image offsets: motion off the normal
# (and two normal readings that therefore disagree) is what the image solve models.
USABLE_FLAGS = frozenset({"not-normal", "inconsistent"})
_PARABOLOID = ("tx", "ty", "tz", "rx", "ry")
# The modes every solve has besides the structure's (rigid motion, focal change).
_FIXED_MODES = ("tx", "ty", "tz", "rx", "ry", "rz", "focal")


@dataclass(frozen=True)
class EpochMeasurement:
    """Everything one epoch measured; SI units.

    Attributes
    ----------
    targets : EpochTargets
        The per-camera readings.
    solution : ImageSolution
        The image-space solve.
    actuator_xyz_m : (A, 3) ndarray
    deviation_m, sigma_m : (A,) ndarray
        Normal deviation at each actuator relative to the best-fit paraboloid (the
        reference map included), and its 1-sigma: ``hypot(sigma_change_m,
        sigma_reference_map_m)``, the cameras' change alone when the map gives no sigma.
    strokes : StrokeTable
    removed : dict
        The best-fit paraboloid's terms, m and rad (and the focal change when free).
    pointing_arcsec : (2,) ndarray
        Turn of the best-fit paraboloid's axis about the dish's x and y axes, in that
        order ``(rx, ry)``; not ``(xel, el)``, which :class:`BeamCorrection` gives
        (``beam.pointing_arcsec``, and the beam with the feed in place).
    feed_correction_m : (3,) ndarray
        Where the best-fit focus moved (move the feed or subreflector by this).
    rms_targets_m, rms_actuators_m : float
        RMS normal deviation after the best fit at the targets and at the actuators.
    residual_half_path_rms_m : float
        Predicted illumination-weighted half-path RMS after the strokes: the panel
        model's misfit and the measurement's own uncertainty (model errors beyond the
        basis are not in it).
    efficiency_after : dict
        ``{"wavelength_mm": [...], "efficiency": [...]}``.
    n_used, n_flagged : int
        Readings used by the solve, readings flagged out.
    focal_length_m : float
        Of the best-fit paraboloid (the design value unless ``free_focal``).
    timings_s : dict
    beam : BeamCorrection
        The pointing in cross-elevation and elevation, the feed correction and (with
        a subreflector) its move, each with its covariance from the solve
        (:meth:`ImageSolution.functional_covariance` of the best fit's least-squares
        projection), inflated by ``sqrt(max(1, reduced chi-square))`` as the
        actuators' sigmas are (:func:`dishsurf.actuators.correction.beam_correction`).
    structure_prior : dict or None
        The structure file's shape errors the solve added beyond its modes
        (:meth:`~dishsurf.surface.structure_prior.StructurePrior.summary`); None: none.
    sigma_change_m : (A,) ndarray or None
        The 1-sigma of the change the cameras measured, at each actuator after the
        best fit (None: ``sigma_m``).
    sigma_reference_map_m : (A,) ndarray or None
        The reference map's 1-sigma at each actuator after the same best fit; None
        when no map or a map without sigma was given (then not in ``sigma_m``).
    """

    targets: object
    solution: object
    actuator_xyz_m: np.ndarray
    deviation_m: np.ndarray
    sigma_m: np.ndarray
    strokes: object
    removed: dict
    pointing_arcsec: np.ndarray
    feed_correction_m: np.ndarray
    rms_targets_m: float
    rms_actuators_m: float
    residual_half_path_rms_m: float
    efficiency_after: dict
    n_used: int
    n_flagged: int
    focal_length_m: float = float("nan")
    timings_s: dict = field(default_factory=dict)
    sample_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    sample_deviation_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    structure: dict | None = None
    notes: tuple = ()
    beam: object = None
    structure_prior: dict | None = None
    sigma_change_m: np.ndarray | None = None
    sigma_reference_map_m: np.ndarray | None = None

    def sigma_parts(self):
        """What ``sigma_m`` holds: its parts' RMS over the actuators, mm (JSON-ready)."""
        change = self.sigma_m if self.sigma_change_m is None else self.sigma_change_m
        ref = self.sigma_reference_map_m

        def rms_mm(x):
            x = np.asarray(x, float)
            x = x[np.isfinite(x)]
            return float(np.sqrt(np.mean(x**2))) * 1e3 if x.size else float("nan")

        return {
            "included": ["change"] + ([] if ref is None else ["reference_map"]),
            "sigma_change_rms_mm": rms_mm(change),
            "sigma_reference_map_rms_mm": None if ref is None else rms_mm(ref),
            "sigma_rms_mm": rms_mm(self.sigma_m),
        }

    def summary(self):
        """The JSON object of ``dishsurf measure --json`` (units in the key names)."""
        cams = self.targets.cameras
        return {
            "rms_normal_targets_mm": self.rms_targets_m * 1e3,
            "rms_normal_actuators_mm": self.rms_actuators_m * 1e3,
            "focal_length_m": self.focal_length_m,
            "focal_length_change_mm": self.removed.get("focal", 0.0) * 1e3,
            "pointing_arcsec": [float(v) for v in self.pointing_arcsec],
            "feed_correction_mm": [float(v) * 1e3 for v in self.feed_correction_m],
            **({} if self.beam is None else self.beam.summary()),
            "n_targets_used": self.n_used,
            "n_targets_flagged": self.n_flagged,
            "cameras_failed": [c.id for c in cams if not c.ok],
            "residual_half_path_rms_mm": self.residual_half_path_rms_m * 1e3,
            "efficiency_after": self.efficiency_after,
            "reduced_chi2": float(self.solution.reduced_chi2),
            # The factor the motion prior's covariance was taken at (1: as stated).
            "prior_scale": float(getattr(self.solution, "prior_scale", 1.0)),
            "zernike_order": max(
                (int(n[1:].split(",")[0]) for n in self.solution.basis.names if n[0] == "Z"),
                default=0,
            ),
            "motion_prior": (
                None if self.solution.kriged is None else self.solution.kriged.prior.as_dict_mm()
            ),
            "structure": self.structure,
            "structure_prior": self.structure_prior,
            "actuator_sigma": self.sigma_parts(),
            # What the readings took of the air: the turbulence estimated, the
            # refraction correction applied (EpochTargets.weather); None: nothing.
            "air": dict(getattr(self.targets, "weather", None) or {}) or None,
            "notes": list(self.notes),
            "timings_s": self.timings_s,
        }


def panel_sample_points(layout, *, per_side=3):
    """Points spread over every panel, ``per_side**2`` each, panel by panel, (P*n, 2) m.

    A ring sector's are the centres of a ``per_side`` x ``per_side`` grid of cells in
    radius and azimuth. A table layout's polygon with four corners takes the same
    grid mapped bilinearly onto it; any other polygon a sunflower (Vogel) spiral
    stretched onto it: point ``k`` of ``n = per_side**2`` lies a fraction
    ``sqrt((k + 0.5) / n)`` of the way from the vertex centroid to the outline, at
    the fraction ``frac(0.618 k)`` of the outline's length round it (equal areas
    per point on a disc, no two on one ray). The points lie inside every convex
    outline (and every outline star-shaped about its vertex centroid).

    Parameters
    ----------
    layout : dishsurf.geometry.layout.PanelLayout or TableLayout
        The panels.
    per_side : int
        Points along each side of a panel's grid.

    Returns
    -------
    (P * per_side**2, 2) ndarray, m
        Points ``i * per_side**2`` to ``(i + 1) * per_side**2 - 1`` lie on panel ``i``.
    """
    p = layout.panels
    f = (np.arange(per_side) + 0.5) / per_side
    u, v = np.meshgrid(f, f, indexing="ij")
    if getattr(layout, "kind", "rings") == "tables" and not np.all(p.sector):
        return np.concatenate(
            [
                _sector_samples(p, [i], u, v) if p.sector[i] else _polygon_samples(o, u, v)
                for i, o in enumerate(p.outline_m)
            ]
        )
    return _sector_samples(p, slice(None), u, v)


# Turn of a sunflower spiral between successive points, as a fraction of a turn.
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _sector_samples(p, rows, u, v):
    """Grid points (u radial, v azimuth fractions) on the ring sectors ``rows``."""
    r_in, r_out = p.r_inner_m[rows], p.r_outer_m[rows]
    a, b = p.phi_start_rad[rows], p.phi_end_rad[rows]
    r = r_in[:, None] + (r_out - r_in)[:, None] * u.ravel()[None]
    phi = a[:, None] + (b - a)[:, None] * v.ravel()[None]
    return np.column_stack([(r * np.cos(phi)).ravel(), (r * np.sin(phi)).ravel()])


def _polygon_samples(outline, u, v):
    """Points on one polygon outline, (n, 2): the grid mapped bilinearly onto a
    quadrilateral, else a sunflower spiral (see :func:`panel_sample_points`)."""
    u, v = u.ravel()[:, None], v.ravel()[:, None]
    if len(outline) == 4:
        c0, c1, c2, c3 = outline
        return (1 - u) * ((1 - v) * c0 + v * c1) + u * ((1 - v) * c3 + v * c2)
    k = np.arange(len(u))
    closed = np.vstack([outline, outline[:1]])
    length = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    along = np.mod(k * _GOLDEN, 1.0) * length[-1]
    rim = np.column_stack([np.interp(along, length, closed[:, c]) for c in (0, 1)])
    centre = outline.mean(axis=0)
    return centre + np.sqrt((k + 0.5) / len(k))[:, None] * (rim - centre)


def measurement_basis(tel, *, structure=None, zernike_order=6, tangential_order=-1):
    """The modes :func:`measure_epoch` fits for a telescope (same arguments).

    Rigid motion, the focal change, the structure model's load cases (those the other
    modes do not already hold, :func:`~dishsurf.surface.modes.cases_in_span`),
    Zernike normal modes up to ``zernike_order`` and in-surface modes up to
    ``tangential_order``: what a simulated truth is projected on to say how much of
    it lies outside the model.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    structure : StructureModel, path or "none", optional
        As :func:`measure_epoch` takes it (default: the telescope's).
    zernike_order, tangential_order : int
        As :func:`measure_epoch` takes them.

    Returns
    -------
    dishsurf.surface.modes.ModalBasis
    """
    model = resolve_structure(tel, structure)
    return _basis(tel, int(zernike_order), int(tangential_order), model).basis


def resolve_structure(tel, structure=None):
    """The structure model a measurement uses, or None for none.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description (its ``[structure] file`` is the default).
    structure : StructureModel, str, os.PathLike or None
        None: the telescope's; ``"none"``: no model (rigid, focal and Zernike modes
        and the motion prior only); a path: a ``dishsurf-structure/1`` folder or
        manifest; or a model already read.

    Returns
    -------
    dishsurf.structure.model.StructureModel or None
    """
    from dishsurf.structure.model import StructureModel
    from dishsurf.structure.model_files import read_structure

    if structure is None:
        model = tel.structure_model
    elif isinstance(structure, StructureModel):
        model = structure
    elif isinstance(structure, str) and structure.strip().lower() == "none":
        return None
    elif isinstance(structure, str | os.PathLike):
        model = read_structure(structure)
    else:
        raise InputError(
            f"structure must be a StructureModel, a path or 'none', got {type(structure).__name__}"
        )
    if model is not None:
        _check_model_fits(tel, model)
    return model


def _check_model_fits(tel, model):
    """Refuse a structure model of other optics or with a case named like a solve mode."""
    where = model.path or "the structure model"
    f = tel.focal_length_m
    if abs(model.focal_length_m - f) > 1e-6 * f:
        raise InputError(
            f"{where}: a model of a dish of focal length {model.focal_length_m:g} m, "
            f"expected telescope {tel.name!r}'s {f:g} m (a model of another telescope?)"
        )
    # The nodes must span the dish: beyond them the interpolant only extrapolates (a
    # model of a smaller dish, or coordinates in mm read as m, would pass the checks
    # of the file alone).
    radius = tel.optics.diameter_m / 2
    reach = float(np.hypot(model.nodes_m[:, 0], model.nodes_m[:, 1]).max())
    if not 0.95 * radius <= reach <= 1.2 * radius:
        raise InputError(
            f"{where}: its nodes reach {reach:.4g} m from the axis, expected them to span "
            f"telescope {tel.name!r}'s dish to its {radius:g} m rim (a model of another "
            "dish, or coordinates in another unit?)"
        )
    taken = set(_FIXED_MODES)
    # Zernike and in-surface modes are named "Z2,0", "Tr2,0": a case name (an
    # identifier) cannot be one of them.
    clash = [n for n in model.names if n in taken]
    if clash:
        raise InputError(
            f"{where}: structure case {clash[0]!r} has the name of a mode of the solve, "
            f"expected another name (taken: {', '.join(_FIXED_MODES)})"
        )


def _structure_key(structure):
    # A model read from files is known by its content; one built in memory by itself
    # (the cached _Built holds it, so its id is not reused while cached).
    if structure is None:
        return None
    return structure.sha256 or ("memory", id(structure))


# Bases built per (telescope, orders, structure): the interpolated load cases and the
# span check cost a fraction of a second and never change within a process.
_BASES = {}
_BASES_LOCK = threading.Lock()


@dataclass(frozen=True)
class _Built:
    """A measurement basis and which of its modes are which."""

    basis: object
    zernike: tuple
    tangential: tuple
    loads: tuple
    held: dict
    structure: object


def _basis(tel, zernike_order, tangential_order, structure):
    """The :class:`_Built` basis for these orders and this structure model (or None)."""
    key = (tel, zernike_order, tangential_order, _structure_key(structure))
    with _BASES_LOCK:
        if key in _BASES:
            return _BASES[key]
    f = tel.focal_length_m
    radius = tel.optics.diameter_m / 2
    parts = [rigid_modes(focal_length_m=f), focal_mode(f)]
    zern = tang = ()
    if zernike_order >= 2:
        z = zernike_normal_modes(radius, zernike_order, focal_length_m=f)
        parts.append(z)
        zern = z.names
    if tangential_order >= 0:
        # In-surface motion the basis lacks would be read as normal motion.
        t = zernike_tangential_modes(radius, tangential_order, focal_length_m=f)
        parts.append(t)
        tang = t.names
    held, loads = {}, ()
    if structure is not None:
        others = combine(*parts)
        clash = set(structure.names) & set(others.names)
        if clash:
            raise InputError(
                f"structure case {sorted(clash)[0]!r} has the name of a mode of the solve, "
                f"expected another name (taken: {', '.join(others.names[:7])}, Z..., T...)"
            )
        held = cases_in_span(structure, others, relative_to=combine(*parts[:2]))
        load_basis = structure_modes(
            structure, f, names=[n for n in structure.names if n not in held]
        )
        parts.insert(2, load_basis)
        loads = load_basis.names
    out = _Built(combine(*parts), zern, tang, loads, held, structure)
    with _BASES_LOCK:
        if len(_BASES) >= 16:
            _BASES.pop(next(iter(_BASES)))
        _BASES[key] = out
    return out


def _priors(built, prior_mm):
    """Zero-mean priors on the Zernike and in-surface modes (rigid, focal, loads free)."""
    normal_mm, tangential_mm = prior_mm
    return {
        **{name: normal_mm * 1e-3 for name in built.zernike},
        **{name: tangential_mm * 1e-3 for name in built.tangential},
    }


def default_motion_prior(tel):
    """The telescope's ``[motion_prior]``, or QTT's scaled by the radius when it has none.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.

    Returns
    -------
    tuple
        ``(MotionPrior, note)``; the note says where the prior came from when the
        telescope states none, else it is None.
    """
    data = tel.motion_prior
    if data is None:
        radius = tel.optics.diameter_m / 2
        return MotionPrior.for_aperture(radius), (
            "the telescope states no [motion_prior]: QTT's, scaled by the radius "
            f"({radius:g} m / 55 m), is used"
        )
    return MotionPrior(
        data.normal_rms_mm * 1e-3,
        data.normal_length_m,
        data.inplane_rms_mm * 1e-3,
        data.inplane_length_m,
        data.setting_rms_mm * 1e-3,
    ), None


def _motion_prior(tel, choice, readings, basis, priors):
    """The MotionPrior the solve uses (see :func:`measure_epoch`)."""
    if choice is None or isinstance(choice, MotionPrior):
        return choice
    default, _ = default_motion_prior(tel)
    if choice == "default":
        return default
    if choice == "fit":
        jac = reading_jacobians(readings.cameras, readings.xyz_m)
        gains = ReadingGains.from_jacobians(
            jac, readings.xyz_m, tel.focal_length_m, readings.target
        )
        a = design_matrix(readings.cameras, readings.xyz_m, basis)
        inv_var = np.array([1.0 / priors[n] ** 2 if n in priors else 0.0 for n in basis.names])
        return fit_motion_prior(
            a,
            np.asarray(readings.offset_px).reshape(-1),
            np.asarray(readings.sigma_px).reshape(-1),
            gains,
            prior_rows=inv_var,
            start=default,
            extra_covariance=readings.drift_offset_covariance(),
        )
    raise InputError(
        f"motion_prior must be a MotionPrior, 'default', 'fit' or None, got {choice!r}"
    )


def _order_by_cross_validation(
    tel, readings, choice, tangential_order, prior_mm, motion_prior, structure
):
    """The Zernike order "cv" asks for (see :func:`measure_epoch`)."""
    if choice != "cv":
        raise InputError(f"zernike_order must be an integer >= 0 or 'cv', got {choice!r}")
    if tangential_order >= 0:
        raise InputError("zernike_order='cv' does not cross-validate in-surface modes")
    largest = _basis(tel, 10, -1, structure)
    # Every order is scored with the load cases the lowest one keeps (a case held by
    # Zernike terms of order 4 is a free mode at order 3).
    lowest = _basis(tel, 3, -1, structure)
    loads = (
        None
        if structure is None or not lowest.loads
        else structure_modes(structure, tel.focal_length_m, names=lowest.loads)
    )
    priors = _priors(largest, prior_mm)
    motion = _motion_prior(tel, motion_prior, readings, largest.basis, priors)
    choice = choose_zernike_order(
        readings,
        tel,
        orders=range(3, 11),
        rng=0,
        motion_prior=motion,
        prior_sigma=priors,
        include_loads=loads is not None,
        loads=loads,
    )
    # The prior the orders were compared under is the one the solve then uses (a
    # fitted prior is fitted once).
    return choice.order, motion


def _readings(tel, result, use_targets=None):
    tt = tel.target_table
    rows = [
        r
        for r in result.rows
        if set(r.flags) <= USABLE_FLAGS and (use_targets is None or r.id in use_targets)
    ]
    if not rows:
        raise InputError("no usable target readings in this epoch: nothing to solve")
    cams = tuple(tel.camera(r.camera).camera for r in rows)
    # Each camera's drift-estimate covariance (NaN where the drift was not determined:
    # no term); epochs written before it was recorded have none.
    drift = {}
    for cr in getattr(result, "cameras", ()):
        cov = getattr(cr, "drift_covariance", None)
        if cov is not None:
            drift[tel.camera(cr.id).camera.id] = np.asarray(cov, dtype=float)
    return Readings(
        cams,
        np.array([tt.xyz_m[tt.index(r.id)] for r in rows]),
        np.array([r.offset_px for r in rows]),
        np.array([r.sigma_px for r in rows]),
        np.array([tt.index(r.id) for r in rows]),
        drift or None,
        _turbulence(result),
    ), sum(not set(r.flags) <= USABLE_FLAGS for r in result.rows)


def _turbulence(result):
    """``(sigma_px, correlation_angle_rad)`` of the epoch pair's jitter, or None."""
    w = getattr(result, "weather", None) or {}
    s = w.get("turbulence_offset_px")
    return None if not s else (float(s), float(w["correlation_angle_rad"]))


def _without_actuator_motion(tel, readings, now, axes):
    """Readings with the image motion of the actuators' known displacement removed.

    Targets sit on panel corners: each moves with the actuator at its corner.
    """
    if not np.any(now):
        return readings
    from dataclasses import replace as _replace

    from scipy.spatial import cKDTree

    act = tel.layout.actuators.xyz(tel.focal_length_m)
    _, j = cKDTree(act).query(readings.xyz_m)
    d = now[j, None] * axes[j]
    offsets = np.array(readings.offset_px, dtype=float)
    for cam in set(readings.cameras):
        rows = np.array([c is cam for c in readings.cameras])
        jac = cam.projection_jacobian(readings.xyz_m[rows], include_distortion=True)
        offsets[rows] -= np.einsum("kij,kj->ki", jac, d[rows])
    return _replace(readings, offset_px=offsets)


def _best_fit(basis, xyz, values, names):
    """Least-squares coefficients of the named modes' normals fitted to ``values``."""
    sub = basis.subset(names)
    a = sub.normal(xyz).T
    coef, *_ = np.linalg.lstsq(a, values, rcond=None)
    return dict(zip(names, coef, strict=True)), values - a @ coef


def _xyz(xy, f):
    return np.column_stack([xy, sag(xy[:, 0], xy[:, 1], f)])


def measure_epoch(
    tel,
    reference,
    epoch,
    *,
    zernike_order=6,
    tangential_order=-1,
    prior_mm=(1.0, 0.3),
    motion_prior="default",
    free_focal=False,
    reference_map=None,
    reference_map_sigma_m=None,
    actuators_now_m=None,
    samples_per_side=2,
    drift=True,
    use_targets=None,
    targets=None,
    structure=None,
    progress=None,
    solve_method="auto",
    structure_prior=False,
    conditions=None,
    pose_uncertainty_deg=DEFAULT_POSE_UNCERTAINTY_DEG,
    centre_uncertainty_m=DEFAULT_CENTRE_UNCERTAINTY_M,
    prior_scale=None,
):
    """Measure an epoch against its reference and compute the correcting strokes.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the epochs were taken with.
    reference, epoch : dishsurf.io.epoch.Epoch
        As read by :func:`dishsurf.io.epoch.read_epoch`.
    zernike_order : int or "cv"
        Highest radial order of the Zernike modes beside the load-case modes
        (orders below 2 are the rigid modes). 0 leaves them out. "cv" chooses it
        among 3-10 by 5-fold cross-validation of the same generalised fit
        (:func:`~dishsurf.surface.image_solve.choose_zernike_order`, ~3 s). Not the
        default: on simulated qtt epochs the cross-validation curve is nearly flat
        once the motion prior carries the rest (the offsets are predicted about as
        well at every order, while normal and in-surface motion are split
        differently), and the order it picks helped on two cases (0.0153 -> 0.0113
        and 0.0158 -> 0.0129 mm RMS at the actuators) and hurt on a third (0.0163
        -> 0.0243 mm).
    tangential_order : int
        Highest radial order of the in-surface Zernike modes; -1 (the default) leaves
        them out: on simulated qtt epochs they lower chi-square but trade against the
        normal modes and raise the error at the actuators (0.042 -> 0.11 mm RMS).
    prior_mm : (float, float)
        1-sigma priors (mm) on the Zernike normal and the in-surface coefficients: the
        cameras see some combinations of in-surface and normal motion poorly, and the
        priors hold those near zero.
    motion_prior : MotionPrior, "default", "fit" or None
        Normal and in-surface motion beyond the modes, as random fields
        (:mod:`dishsurf.surface.random_motion`): the solve weights the offsets by
        it, predicts the unmodelled normal motion and widens the sigmas by what it
        cannot tell apart. "default" is :meth:`MotionPrior.for_aperture`; "fit"
        estimates it from this epoch by restricted maximum likelihood (seconds);
        None leaves it out (the offsets' noise only).
    free_focal : bool
        Remove the best-fit focal change too (default: the design focal length).
    reference_map : (A,) array_like, m, optional
        Normal deviation at every actuator at the reference epoch (absolute state);
        default zero.
    reference_map_sigma_m : (A,) array_like, m, optional
        The map's 1-sigma per actuator (>= 0), taken as independent between actuators
        (what map files state; correlations are not carried). Propagated through the
        same best fit as the deviations and added in quadrature to the change's sigma
        (``sigma_m``, the strokes' sigma and predicted residual) and to the removed
        terms' covariance (the pointing and feed sigmas). Without it (a map without
        sigma) the sigmas are the change's alone, and the measurement's notes say so.
    actuators_now_m : (A,) array_like, m, optional
        Actuator positions now, relative to those at the reference epoch (default
        zero): their known motion is taken out of the image offsets before the
        structure is solved and put back on the surface; strokes are increments.
    samples_per_side : int
        The solved surface is sampled on ``samples_per_side**2`` points per panel for
        the stroke solve and the predicted residual.
    drift : bool
        Remove camera drift from the reference targets.
    pose_uncertainty_deg : float, deg
        Largest pointing error of a camera against the description that the reference
        epoch's search covers (:mod:`dishsurf.photogrammetry.find`); 0 together with
        ``centre_uncertainty_m`` 0: no search, the designed images are measured.
    centre_uncertainty_m : float, m
        Largest error of a camera's optical centre the search covers.
    use_targets : iterable of str, optional
        Ids of the targets whose readings the solve may use (default: all); the
        others are read but left out (to study the result against the number of
        targets).
    targets : EpochTargets, optional
        The readings of this epoch already taken by
        :func:`dishsurf.photogrammetry.epoch.target_displacements` (``reference`` and
        ``epoch`` are then not read again).
    structure : StructureModel, path or "none", optional
        The structure model whose load cases are modes of the solve (default: the
        telescope's ``[structure] file``; "none": rigid, focal and Zernike modes and
        the motion prior only). Cases the other modes already hold are left out
        (:func:`~dishsurf.surface.modes.cases_in_span`); the measurement records
        which were used and the model's SHA-256.
    progress : callable, optional
        Called with (stage name, fraction done).
    solve_method : {"auto", "dense", "reduced"}
        Path of the image-space solve (:func:`~dishsurf.surface.image_solve.
        solve_image_space`): the exact dense one, the reduced mixed-model one, or by
        size (default).
    structure_prior : bool
        Add the structure file's stated shape uncertainty, the part of it the modes
        cannot hold, to the motion prior (:mod:`dishsurf.surface.structure_prior`;
        needs a structure model, a motion prior and the elevations). Off by default:
        see docs/accuracy.md for what it does on simulated epochs.
    conditions : dict, optional
        The observing conditions of the epoch and its reference for the structure
        prior: ``{"epoch": {...}, "reference": {...}}`` with the keys of
        :func:`~dishsurf.surface.structure_prior.case_sigmas`; default: the epochs'
        ``elevation_deg`` (and their other keys of that list when they have them).
    prior_scale : float, "reml" or None
        Factor on the motion (and structure) prior's covariance, or ``"reml"`` to
        estimate it from the epoch's offsets (:func:`~dishsurf.surface.image_solve.
        solve_image_space`); None: the prior as given.

    Returns
    -------
    EpochMeasurement
    """
    t0 = time.perf_counter()
    f = tel.focal_length_m
    if targets is None:
        targets = target_displacements(
            tel,
            reference,
            epoch,
            drift=drift,
            pose_uncertainty_deg=pose_uncertainty_deg,
            centre_uncertainty_m=centre_uncertainty_m,
        )
    t1 = time.perf_counter()
    if progress:
        progress("targets", 0.4)
    if use_targets is not None:
        use_targets = set(use_targets)
        unknown = use_targets - set(tel.target_table.ids)
        if unknown:
            raise InputError(f"use_targets names unknown targets: {sorted(unknown)[:5]}")
    readings, n_flagged = _readings(tel, targets, use_targets)
    layout = tel.layout
    axes = actuator_axes(layout, f, axis=tel.actuators.axis)
    n_act = len(layout.actuators)
    now = np.zeros(n_act) if actuators_now_m is None else np.asarray(actuators_now_m, float)
    if now.shape != (n_act,):
        raise InputError(f"actuator positions must give {n_act} values, got {now.shape}")
    # The cameras see the structure's deformation plus what the actuators have done
    # since the reference epoch. The latter is known (the positions), and it is motion
    # along the actuator axes only, which no structural mode describes: subtract its
    # image motion, solve the structure, then add it back on the surface.
    readings = _without_actuator_motion(tel, readings, now, axes)
    model = resolve_structure(tel, structure)
    asked_prior = motion_prior
    if isinstance(zernike_order, str):
        zernike_order, motion_prior = _order_by_cross_validation(
            tel, readings, zernike_order, tangential_order, prior_mm, motion_prior, model
        )
    built = _basis(tel, zernike_order, tangential_order, model)
    basis = built.basis
    priors = _priors(built, prior_mm)
    motion = _motion_prior(tel, motion_prior, readings, basis, priors)
    if prior_scale is not None and motion is None:
        # As solve_image_space says it, before the structure prior's work.
        raise InputError("prior_scale scales the motion prior: give a motion_prior too")
    shape_prior, shape_note, observing = None, None, None
    if structure_prior:
        observing = _observing(conditions, reference, epoch)
        shape_prior, shape_note = _structure_prior(
            model, basis, motion, readings, priors, observing
        )
    sol = solve_image_space(
        readings,
        basis,
        prior_sigma=priors,
        motion_prior=motion,
        method=solve_method,
        structure_prior=shape_prior,
        prior_scale=prior_scale,
    )
    if sol.degenerate:
        warnings.warn(
            f"the image-space solve leaves {len(sol.null_space)} combinations of modes "
            "undetermined (minimum-norm solution used)",
            DishsurfWarning,
            stacklevel=2,
        )
    t2 = time.perf_counter()
    if progress:
        progress("surface", 0.7)
    act_xyz = layout.actuators.xyz(f)
    ref_map = np.zeros(n_act) if reference_map is None else np.asarray(reference_map, float)
    if ref_map.shape != (n_act,):
        raise InputError(f"reference map must give {n_act} actuator values, got {ref_map.shape}")
    samples = panel_sample_points(layout, per_side=samples_per_side)
    s_xyz = _xyz(samples, f)
    names = _PARABOLOID + (("focal",) if free_focal else ())
    # The reference map is known at the actuators; on the panels it is what the panel
    # model makes of it (the same bilinear interpolation the strokes use).
    g = influence_matrix(layout, f, samples)
    moved = influence_matrix(layout, f, samples, axes=axes) @ now
    an = np.einsum("ij,ij->i", axes, actuator_normals(layout, f))
    sub = basis.subset(names)
    # Sigmas from the covariance, inflated by the misfit when the model is short of
    # the data (reduced chi-square above 1: motion the basis does not hold).
    inflate = float(np.sqrt(max(1.0, sol.reduced_chi2)))
    # The sigma of what is left after the best-fit paraboloid (fitted over the
    # actuators here, over the panel samples for the deviations: nearly the same).
    # Correlated, so the stage takes it as it is rather than from the samples.
    sig_change = sol.normal_sigma(act_xyz, remove=sub) * inflate
    map_sigma = _map_sigma(reference_map, reference_map_sigma_m, n_act)

    def terms_cov(q):
        # The best fit's terms are linear combinations of the solved surface at the
        # samples: their covariance from the solve, inflated as the actuators' are.
        return sol.functional_covariance(s_xyz, q) * inflate**2

    sig_map = None
    if map_sigma is not None:
        sig_map, map_cov = _map_after_fit(tel, s_xyz, g, map_sigma, free_focal=free_focal)
        terms_cov = _summed(terms_cov, map_cov)  # the map's terms: its own error
    # The map's error is not the cameras': independent of it, added in quadrature.
    sig_act = sig_change if sig_map is None else np.hypot(sig_change, sig_map)
    # Where the cameras see little (a failed camera's region, the rims), the strokes
    # are as uncertain as their surface: flagged rather than applied silently.
    corr = correct_surface(
        tel,
        s_xyz,
        sol.normal(s_xyz) + g @ ref_map + moved,
        free_focal=free_focal,
        actuators_now_m=now,
        actuator_deviation_m=sol.normal(act_xyz) + ref_map + now * an,
        actuator_sigma_m=sig_act,
        uncovered=_uncovered(tel, act_xyz, readings),
        deviation_covariance=terms_cov,
    )
    removed = corr.removed
    tt = tel.target_table
    dev_targets = sol.normal(tt.xyz_m) - corr.paraboloid_normal(tt.xyz_m)
    t3 = time.perf_counter()
    return EpochMeasurement(
        targets=targets,
        solution=sol,
        actuator_xyz_m=act_xyz,
        deviation_m=corr.actuator_deviation_m,
        sigma_m=sig_act,
        strokes=corr.strokes,
        removed=removed,
        pointing_arcsec=corr.pointing_arcsec,
        feed_correction_m=corr.feed_correction_m,
        rms_targets_m=float(np.sqrt(np.mean(dev_targets**2))),
        rms_actuators_m=float(np.sqrt(np.mean(corr.actuator_deviation_m**2))),
        residual_half_path_rms_m=corr.residual_half_path_rms_m,
        efficiency_after=corr.efficiency_after,
        n_used=len(readings),
        n_flagged=n_flagged,
        focal_length_m=corr.focal_length_m,
        timings_s={
            "targets_s": t1 - t0,
            "image_solve_s": t2 - t1,
            "strokes_s": t3 - t2,
            "total_s": time.perf_counter() - t0,
        },
        sample_xy_m=samples,
        sample_deviation_m=corr.deviation_m,
        structure=_structure_record(built, model),
        notes=_notes(tel, built, asked_prior)
        + _air_note(targets)
        + ((shape_note,) if shape_note else ())
        + _map_note(reference_map, map_sigma)
        + _prior_scale_note(prior_scale, sol),
        beam=corr.beam,
        structure_prior=_shape_record(shape_prior, observing),
        sigma_change_m=sig_change,
        sigma_reference_map_m=sig_map,
    )


def _map_sigma(reference_map, sigma, n_act):
    """The reference map's sigma per actuator, checked (None: not given)."""
    if sigma is None:
        return None
    if reference_map is None:
        raise InputError("reference_map_sigma_m was given without a reference_map")
    s = np.asarray(sigma, float)
    if s.shape != (n_act,):
        raise InputError(f"reference map sigma must give {n_act} actuator values, got {s.shape}")
    if not np.all(np.isfinite(s) & (s >= 0)):
        raise InputError("reference map sigma must be finite and >= 0 at every actuator")
    return s


def _map_after_fit(tel, s_xyz, g, sigma, *, free_focal):
    """The map's sigma at the actuators after the best fit, and its terms' covariance.

    The map enters the deviations at the actuators as ``m`` and at the samples as
    ``g @ m``; the stroke stage removes an unweighted least-squares paraboloid fitted
    over the samples (:func:`~dishsurf.actuators.correction.correct_surface`), so the
    map's part after it is ``(I - P B) m`` with ``P`` the terms at the actuators and
    ``B = pinv(T) g`` (``T`` the terms at the samples). With ``cov(m) = diag(s**2)``
    its variance is ``s_i**2 (1 - 2 (P B)_ii) + P_i B diag(s**2) B^T P_i^T``: a share
    ~ p / A below ``s**2`` (6 terms over qtt's 2048 actuators: ~0.3 %).

    Returns
    -------
    sigma_after_m : (A,) ndarray, m
    covariance : callable
        ``q (R, N) -> (R, R)``: the covariance of ``q @ (g @ m)``.
    """
    f = tel.focal_length_m
    act_xyz = tel.layout.actuators.xyz(f)
    t_s = paraboloid_terms(s_xyz, f, free_focal=free_focal).T  # (N, p)
    t_a = paraboloid_terms(act_xyz, f, free_focal=free_focal).T  # (A, p)
    b = np.asarray(g.T @ np.linalg.pinv(t_s).T).T  # (p, A)
    var = sigma**2
    c = (b * var) @ b.T
    after = var * (1.0 - 2.0 * np.einsum("ik,ki->i", t_a, b))
    after += np.einsum("ik,kl,il->i", t_a, c, t_a)

    def covariance(q):
        qg = np.asarray(g.T @ np.asarray(q, float).T).T  # (R, A)
        return (qg * var) @ qg.T

    return np.sqrt(np.clip(after, 0.0, None)), covariance


def _summed(*covariances):
    """``q -> sum of c(q)``: the covariance of independent parts."""
    return lambda q: sum(c(q) for c in covariances)


def _map_note(reference_map, map_sigma):
    """The note for a reference map without sigma (its uncertainty is not in ours)."""
    if reference_map is None or map_sigma is not None:
        return ()
    return (
        "the reference map gives no sigma: the actuators' sigma_mm is the cameras' change "
        "alone, the map's own uncertainty is not included",
    )


def _shape_record(shape_prior, observing):
    """What a measurement records of its structure prior (None: none)."""
    if shape_prior is None:
        return None
    cond = {"epoch": observing[0], "reference": observing[1]}
    return {**shape_prior.summary(), "conditions": cond}


def _observing(conditions, reference, epoch):
    """The epoch's and the reference's observing conditions (see :func:`measure_epoch`)."""
    from dishsurf.surface.structure_prior import CONDITION_KEYS

    if conditions is not None:
        if not hasattr(conditions, "get") or set(conditions) - {"epoch", "reference"}:
            raise InputError(
                "conditions must be a dict with 'epoch' and 'reference' observing conditions"
            )
        return conditions.get("epoch"), conditions.get("reference")
    out = []
    for e in (epoch, reference):
        meta = {} if e is None else e.meta
        out.append({k: meta[k] for k in CONDITION_KEYS if meta.get(k) is not None} or None)
    return tuple(out)


def _structure_prior(model, basis, motion, readings, priors, observing):
    """The structure prior of :func:`measure_epoch`, or None and the reason."""
    from dishsurf.surface.structure_prior import structure_prior

    epoch_cond, ref_cond = observing
    if model is None or motion is None:
        return None, "structure prior off: it needs a structure model and a motion prior"
    if not all(c and "elevation_deg" in c for c in observing):
        return None, "structure prior off: the epoch or its reference states no elevation"
    jac = reading_jacobians(readings.cameras, readings.xyz_m)
    gains = ReadingGains.from_jacobians(jac, readings.xyz_m, basis.focal_length_m, readings.target)
    a = design_matrix(readings.cameras, readings.xyz_m, basis)
    precision = np.array([priors[n] ** -2.0 if n in priors else 0.0 for n in basis.names])
    sigma = np.asarray(readings.sigma_px).reshape(-1)
    out = structure_prior(model, basis, a, gains, sigma, epoch_cond, ref_cond, precision=precision)
    return out, None


def _structure_record(built, model):
    """What a measurement records of the structure model it used (None: none).

    ``model`` is the one this call resolved: a cached basis may have been built from
    another copy of the same content, whose path is not the one the user named.
    """
    if model is None:
        return None
    return {
        "path": None if model.path is None else str(model.path),
        "sha256": model.sha256,
        "description": model.description,
        "cases_used": list(built.loads),
        "cases_held_by_other_modes": sorted(built.held),
    }


def _notes(tel, built, motion_prior):
    """One-line notes a user should read beside the figures."""
    out = []
    if built.structure is None:
        out.append(
            "no structure model: the surface is measured with rigid, focal and Zernike "
            "modes and the motion prior only"
        )
    elif built.held:
        out.append(
            "structure cases held by the other modes, left out of the solve: "
            + ", ".join(sorted(built.held))
        )
    if motion_prior in ("default", "fit"):
        note = default_motion_prior(tel)[1]
        if note and motion_prior == "fit":
            note += " as the start of the fit"
        if note:
            out.append(note)
    return tuple(out)


def _prior_scale_note(prior_scale, sol):
    """The note of a REML prior scale on its search bound (none otherwise)."""
    if prior_scale != "reml":
        return ()
    note = prior_scale_note(sol.prior_scale)
    return (note,) if note else ()


def _air_note(targets):
    """The note of a refraction correction from recorded gradients (none without)."""
    w = getattr(targets, "weather", None) or {}
    if "vertical_gradient_k_per_m_now" not in w:
        return ()

    def pair(name):
        return f"{w[name + '_now']:.3g} / {w[name + '_reference']:.3g}"

    text = (
        "refraction corrected from the recorded temperature gradients and the pressure's "
        "fall with height (now / reference: vertical "
        f"{pair('vertical_gradient_k_per_m')} K/m, radial "
        f"{pair('radial_gradient_k_per_m')} K/m, elevation {pair('elevation_deg')} deg)"
    )
    missing = [n for n in ("now", "reference") if w.get(f"gradients_recorded_{n}") is False]
    if missing:
        text += (
            f"; the {' and '.join('epoch' if n == 'now' else n for n in missing)} "
            "recorded no gradients: not recorded, taken as isothermal air"
        )
    if "refraction_offset_rms_px" in w:
        text += (
            f": offsets moved by {w['refraction_offset_rms_px']:.3g} px RMS "
            f"({w['refraction_offset_max_px']:.3g} max), the sensors' error "
            f"({pair('gradient_sigma_k_per_m')} K/m) adds {w['refraction_sigma_rms_px']:.3g} "
            "px RMS to their sigmas"
        )
    return (text,)


def _uncovered(tel, act_xyz, readings):
    """Actuators with no used target near them (a failed camera's region).

    "Near" is twice the distance at which an actuator of the full description has its
    nearest target, at its own radius: the modal solve still gives a surface there,
    but no reading checks it.
    """
    from scipy.spatial import cKDTree

    used = np.unique(readings.xyz_m[:, :2], axis=0)
    design = tel.target_table.xyz_m[:, :2]
    d_used, _ = cKDTree(used).query(act_xyz[:, :2])
    d_design, _ = cKDTree(design).query(act_xyz[:, :2])
    return d_used > 2.0 * np.maximum(d_design, 1e-3) + 0.5


@dataclass(frozen=True)
class TruthBestFit:
    """A true field's best-fit paraboloid, fitted as :func:`measure_epoch` fits.

    Attributes
    ----------
    removed : dict
        Its terms by name, m and rad (:data:`PARABOLOID_TERMS` + ``focal`` when free).
    beam : BeamCorrection
        Its pointing, feed and subreflector corrections (no covariance: NaN sigmas).
    actuator_deviation_m : (A,) ndarray
        The true normal deviation at the actuators after it.
    """

    removed: dict
    beam: object
    actuator_deviation_m: np.ndarray


def truth_best_fit(tel, displacement_m, *, free_focal=False, samples_per_side=2):
    """The true field's best-fit paraboloid terms, pointing and feed, and what it leaves.

    The unweighted least-squares fit of the paraboloid's terms to the field's normal
    component over the panel sample points of :func:`measure_epoch` (the same points
    and terms as the measured best fit), so that a measurement's pointing and feed
    are compared with the truth's like for like.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    displacement_m : callable
        The true field: ``xyz (N, 3) -> (N, 3)``.
    free_focal : bool
        As in :func:`measure_epoch`.
    samples_per_side : int
        As in :func:`measure_epoch`: the best fit is made on the same points.

    Returns
    -------
    TruthBestFit
    """
    f = tel.focal_length_m
    samples = _xyz(panel_sample_points(tel.layout, per_side=samples_per_side), f)
    act = tel.layout.actuators.xyz(f)
    names = _PARABOLOID + (("focal",) if free_focal else ())
    basis = combine(rigid_modes(focal_length_m=f), focal_mode(f))

    def normal_of(xyz):
        n = normals(xyz[:, 0], xyz[:, 1], f)
        return np.einsum("ij,ij->i", displacement_m(xyz), n)

    coef_map, _ = _best_fit(basis, samples, normal_of(samples), names)
    removed = {k: float(coef_map[k]) for k in names}
    coef = np.array([removed[k] for k in names])
    after = normal_of(act) - basis.subset(names).normal(act).T @ coef
    return TruthBestFit(removed, beam_correction(tel, removed), after)


def truth_after_best_fit(tel, displacement_m, *, free_focal=False, samples_per_side=2):
    """The true normal deviation at the actuators after the same best-fit paraboloid.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    displacement_m : callable
        The true field: ``xyz (N, 3) -> (N, 3)``.
    free_focal : bool
        As in :func:`measure_epoch`.
    samples_per_side : int
        As in :func:`measure_epoch`: the best fit is made on the same points.

    Returns
    -------
    (A,) ndarray, m
    """
    return truth_best_fit(
        tel, displacement_m, free_focal=free_focal, samples_per_side=samples_per_side
    ).actuator_deviation_m
