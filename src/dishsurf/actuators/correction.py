"""The one correction stage: deviation samples -> best-fit paraboloid -> strokes.

Every measurement path ends here (DESIGN.md s1): points on the dish with a signed
normal deviation each, with uncertainties or weights. :func:`correct_surface`

1. removes the best-fit paraboloid of the design focal length: a weighted linear
   least-squares fit of the normal components of the five rigid motions that move a
   paraboloid of revolution (``tx, ty, tz`` in m, ``rx, ry`` in rad about the
   vertex; the rotation about the axis moves nothing) and, with ``free_focal``, a
   focal change ``focal`` (m), all to first order (:func:`paraboloid_terms`); the
   removed terms are reported as a pointing offset and a feed correction;
2. solves the strokes that cancel what is left through the panel model, shared
   corners together (:func:`~dishsurf.actuators.panels.solve_strokes`), within the
   stroke limits;
3. tabulates them with flags (:func:`~dishsurf.actuators.corrections.stroke_table`,
   plus ``uncertain`` and ``uncovered``) and predicts the result: the panel model's
   misfit, the illumination-weighted half-path RMS after the correction and the Ruze
   efficiencies.

:func:`correct_cloud` is the stage for a point cloud in any frame: the points are
brought into the dish frame by the rigid fit of the design paraboloid (or taken as
already in it), and their normal distances from the design surface become the
samples.

All lengths are metres, angles radians, unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from dishsurf.actuators.corrections import stroke_table
from dishsurf.actuators.panels import (
    actuator_axes,
    actuator_normals,
    influence_matrix,
    solve_strokes,
)
from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import half_path_factor, normal_distance, normals
from dishsurf.surface.metrics import area_weights, efficiency_table, illumination_weights

__all__ = [
    "PARABOLOID_TERMS",
    "UNCERTAIN_FACTOR",
    "WAVELENGTHS_M",
    "BeamCorrection",
    "CloudCorrection",
    "SurfaceCorrection",
    "beam_correction",
    "correct_cloud",
    "correct_surface",
    "paraboloid_terms",
    "subreflector_gain",
]

# The rigid motions that move a paraboloid of revolution (the rotation about its axis
# does not), in the order of the removed terms.
PARABOLOID_TERMS = ("tx", "ty", "tz", "rx", "ry")
# Wavelengths of the reported Ruze efficiencies, m.
WAVELENGTHS_M = (3e-3, 7e-3, 13e-3)
# An actuator whose deviation is this many times more uncertain than the median is
# flagged "uncertain".
UNCERTAIN_FACTOR = 3.0
_ARCSEC = np.pi / 180 / 3600


@dataclass(frozen=True)
class BeamCorrection:
    """Pointing and focus of the best-fit paraboloid, with their covariances; SI units.

    Attributes
    ----------
    pointing_rad : (2,) ndarray
        ``(xel, el)``: where the best-fit paraboloid's axis (the beam, once the feed
        sits at its focus) points relative to the design axis, rad, cross-elevation
        (> 0 toward increasing azimuth) and elevation (> 0 higher). See
        :func:`beam_correction` for the signs.
    pointing_covariance_rad2 : (2, 2) ndarray
    feed_m : (3,) ndarray
        Where the best-fit focus moved, dish frame: move the prime-focus feed by this.
    feed_covariance_m2 : (3, 3) ndarray
    subreflector_m : (3,) ndarray or None
        The subreflector translation, dish frame, that puts its focus on the moved
        primary focus (None without a subreflector in the description).
    subreflector_covariance_m2 : (3, 3) ndarray or None
        NaN where no covariance was given.
    covariance : (5, 5) ndarray
        Joint covariance of ``(xel, el)`` (rad) and the feed move ``(x, y, z)`` (m):
        a turn of the paraboloid about a point near its centre of curvature moves its
        surface little along the normal, so the pointing and the lateral feed move
        are strongly correlated (el with y, xel with x).
    """

    pointing_rad: np.ndarray
    pointing_covariance_rad2: np.ndarray
    feed_m: np.ndarray
    feed_covariance_m2: np.ndarray
    subreflector_m: np.ndarray | None = None
    subreflector_covariance_m2: np.ndarray | None = None
    covariance: np.ndarray | None = None
    beam_rad: np.ndarray | None = None
    beam_covariance_rad2: np.ndarray | None = None
    beam_deviation_factor: float = float("nan")

    @property
    def beam_arcsec(self):
        """``(xel, el)`` of the beam with the feed left where it is, arcsec."""
        return None if self.beam_rad is None else self.beam_rad / _ARCSEC

    @property
    def beam_sigma_arcsec(self):
        """1-sigma of :attr:`beam_arcsec`, arcsec."""
        if self.beam_covariance_rad2 is None:
            return None
        return np.sqrt(np.diag(self.beam_covariance_rad2)) / _ARCSEC

    @property
    def pointing_arcsec(self):
        """``(xel, el)``, arcsec."""
        return self.pointing_rad / _ARCSEC

    @property
    def pointing_sigma_arcsec(self):
        """1-sigma of ``(xel, el)``, arcsec."""
        return np.sqrt(np.diag(self.pointing_covariance_rad2)) / _ARCSEC

    @property
    def feed_sigma_m(self):
        """1-sigma of the feed correction per axis, m."""
        return np.sqrt(np.diag(self.feed_covariance_m2))

    @property
    def subreflector_sigma_m(self):
        """1-sigma of the subreflector move per axis, m (None without one)."""
        if self.subreflector_covariance_m2 is None:
            return None
        return np.sqrt(np.diag(self.subreflector_covariance_m2))

    def summary(self):
        """A JSON-ready dict, units in the key names (NaN sigmas when unknown)."""

        def mm(v):
            return None if v is None else [float(x) * 1e3 for x in v]

        xel, el = (float(v) for v in self.pointing_arcsec)
        sx, se = (float(v) for v in self.pointing_sigma_arcsec)
        beam = self.beam_arcsec
        beam_sigma = self.beam_sigma_arcsec
        return {
            "pointing_xel_arcsec": xel,
            "pointing_el_arcsec": el,
            "pointing_xel_sigma_arcsec": sx,
            "pointing_el_sigma_arcsec": se,
            "beam_feed_in_place_xel_el_arcsec": None if beam is None else beam.tolist(),
            "beam_feed_in_place_sigma_arcsec": None if beam_sigma is None else beam_sigma.tolist(),
            "beam_deviation_factor": self.beam_deviation_factor,
            "feed_correction_sigma_mm": mm(self.feed_sigma_m),
            "subreflector_move_mm": mm(self.subreflector_m),
            "subreflector_move_sigma_mm": mm(self.subreflector_sigma_m),
        }


def _beam_map(tel, terms):
    """Linear maps of the removed terms to ``(xel, el)`` rad and to the feed move m."""
    f = tel.focal_length_m
    col = {name: k for k, name in enumerate(terms)}
    sign = 1.0 if tel.frame.x_axis_raises_elevation else -1.0
    point = np.zeros((2, len(terms)))
    point[0, col["ry"]] = sign  # xel: the axis tips toward +x by ry
    point[1, col["rx"]] = sign  # el: the axis tips toward -y by rx
    feed = np.zeros((3, len(terms)))
    feed[0, col["tx"]], feed[0, col["ry"]] = 1.0, f  # t + omega x (0, 0, F)
    feed[1, col["ty"]], feed[1, col["rx"]] = 1.0, -f
    feed[2, col["tz"]] = 1.0
    if "focal" in col:
        feed[2, col["focal"]] = 1.0
    return point, feed


def beam_deviation_factor(tel, *, samples=400):
    """How far the beam moves per angle of a lateral feed offset over F (prime focus).

    A feed displaced across the axis by ``d`` turns the beam by ``BDF d / F`` to the
    other side. For a paraboloid each ring of the aperture turns its rays by
    ``d / F / (1 + (r / 2F)**2)``; the beam follows their illumination-weighted mean
    (Ruze 1965, "Lateral feed displacement in a paraboloid", IEEE TAP 13, 660)::

        BDF = sum w(r) / (1 + (r / 2F)**2) r dr / sum w(r) r dr

    with ``w`` the description's amplitude taper
    (:func:`~dishsurf.surface.metrics.illumination_weights`; the hub's shadow left
    out). About 0.83 for qtt (F/D = 0.33, 12 dB). Off axis, the taper is about the
    aperture's centre and ``r`` in the turn is each point's distance from the parent's
    axis (the sum runs over the aperture's area).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Focal length, diameter, hub radius and edge taper.
    samples : int
        Rings of the radial integral.

    Returns
    -------
    float
    """
    o = tel.optics
    f = tel.focal_length_m
    edges = np.linspace(o.hub_radius_m, o.diameter_m / 2.0, int(samples) + 1)
    r = 0.5 * (edges[1:] + edges[:-1])
    w = illumination_weights(r, diameter_m=o.diameter_m, edge_taper_db=o.edge_taper_db) * r
    if tel.off_axis:
        # The taper is about the aperture's centre, the turn of each ray set by its
        # distance from the parent's axis: the same sum over the aperture's area.
        phi = (np.arange(int(samples)) + 0.5) * (2 * np.pi / int(samples))
        c = tel.aperture_centre_m
        rp = np.hypot(c[0] + np.outer(r, np.cos(phi)), c[1] + np.outer(r, np.sin(phi)))
        return float(np.sum(w[:, None] / (1.0 + (rp / (2.0 * f)) ** 2)) / (np.sum(w) * len(phi)))
    return float(np.sum(w / (1.0 + (r / (2.0 * f)) ** 2)) / np.sum(w))


def subreflector_gain(tel, *, kind="cassegrain"):
    """Subreflector translation per unit move of the primary focus, (3,) per axis.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its ``optics.secondary`` (effective focal length) and focal length.
    kind : {"cassegrain", "gregorian"}
        The subreflector: a convex hyperboloid inside the prime focus, or a concave
        ellipsoid beyond it (the description's ``[optics.secondary] kind``).

    Returns
    -------
    (3,) ndarray or None
        ``(s_x, s_y, s_z)`` with ``s = gain * delta`` for a primary-focus move
        ``delta``; None without a subreflector.

    Notes
    -----
    The subreflector images the fixed feed (at its far focus ``F2``) at its near
    focus ``F1``, the primary focus. With magnification ``M = F_eff / F`` (the ratio
    of the distances from the subreflector's vertex to ``F2`` and to ``F1``), a small
    offset ``e`` of the feed from ``F2`` images as an offset of ``m e`` laterally,
    ``m = +1/M`` for a Cassegrain (upright virtual image), ``-1/M`` for a Gregorian
    (inverted real image), and of ``-e_z / M**2`` along the axis (a mirror turns the
    rays back: object and image move opposite ways, by the square of the lateral
    magnification). Translating the subreflector rigidly by ``s`` moves both its
    foci by ``s`` and leaves the feed at ``-s`` from ``F2``; the feed's image then
    sits at ``F1 + s + (m (-s_xy), s_z / M**2)``. Putting it on the moved primary
    focus ``F1 + delta``::

        s_xy = delta_xy / (1 - m),      s_z = delta_z / (1 + 1 / M**2)

    i.e. lateral gain ``M / (M - 1)`` (Cassegrain) or ``M / (M + 1)`` (Gregorian),
    axial gain ``M**2 / (M**2 + 1)`` for both. Checks: a flat mirror (``M = 1``,
    Cassegrain) moves the image by ``2 s`` axially and not at all laterally (infinite
    gain); a sphere about its centre (``M = 1``, Gregorian) moves it by ``2 s`` both
    ways. Assumptions: a translation without tilt; first order in the moves
    (paraxial imaging near the foci, aberrations of the shifted subreflector not
    counted); the feed stays put; what the move does to the pointing (the beam
    turns by a lateral move) is not in :attr:`BeamCorrection.pointing_rad`.
    """
    sec = tel.optics.secondary
    if sec is None:
        return None
    m_big = sec.effective_focal_length_m / tel.focal_length_m
    if kind == "cassegrain":
        lateral = m_big / (m_big - 1.0) if m_big != 1.0 else np.inf
    elif kind == "gregorian":
        lateral = m_big / (m_big + 1.0)
    else:
        raise InputError(f"kind must be 'cassegrain' or 'gregorian', got {kind!r}")
    return np.array([lateral, lateral, m_big**2 / (m_big**2 + 1.0)])


def beam_correction(tel, removed, covariance=None):
    """The pointing, feed and subreflector corrections of a best-fit paraboloid.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its focal length, frame (``x_axis_raises_elevation``) and optics.
    removed : dict
        The best-fit paraboloid's terms by name (:data:`PARABOLOID_TERMS`, + ``focal``
        when free), m and rad.
    covariance : (M, M) array_like, optional
        Of the terms in the order of ``removed``; NaN sigmas without it.

    Returns
    -------
    BeamCorrection

    Notes
    -----
    *Pointing.* The turn ``(rx, ry)`` about the dish's x and y axes (right-handed,
    about the vertex) tips the axis ``+z`` by ``-rx`` along y and ``+ry`` along x.
    The elevation axis lies along x; with ``x_axis_raises_elevation`` a right-handed
    turn about +x raises the elevation, so that +x points to the right of the beam
    seen from behind the dish (toward increasing azimuth) and -y up. Then
    ``el = s rx`` and ``xel = s ry`` with ``s = +1`` (``-1`` when -x is the axis
    that raises the elevation). These are the offsets of the beam from the
    commanded direction; the pointing model's correction is their negative.

    *Feed.* The focus of the moved paraboloid, ``t + omega x (0, 0, F) + (0, 0, dF)``:
    ``(tx + F ry, ty - F rx, tz + dF)``.

    *Beam with the feed in place.* Until the feed (or subreflector) is moved to the
    new focus it sits ``-Delta`` across from it, which turns the beam by ``BDF Delta
    / F`` (:func:`beam_deviation_factor`) beside the axis's own turn::

        xel_beam = s (ry + BDF (tx + F ry) / F),  el_beam = s (rx - BDF (ty - F rx) / F)

    A turn of the reflector about its vertex moves the beam by ``(1 + BDF)`` times
    the turn; one about the centre of curvature (which a sphere would not notice)
    by ``1 - BDF``. The axis tilt and the lateral feed move split such a turn poorly
    (correlation ~0.99 from the surface's normal motion), the beam with the feed in
    place does not: it is what the pointing model needs while the feed stays put.

    *Subreflector.* :func:`subreflector_gain` times the feed move, of the kind the
    description's ``[optics.secondary]`` states (Cassegrain by default).

    Every sigma is the linear propagation of ``covariance``.
    """
    terms = tuple(removed)
    coef = np.array([removed[k] for k in terms], dtype=float)
    cov = (
        np.full((len(terms), len(terms)), np.nan)
        if covariance is None
        else np.asarray(covariance, dtype=float)
    )
    if cov.shape != (len(terms), len(terms)):
        raise InputError(
            f"covariance must be ({len(terms)}, {len(terms)}) for the terms {terms}, "
            f"got {cov.shape}"
        )
    point, feed = _beam_map(tel, terms)
    both = np.vstack([point, feed])
    joint = both @ cov @ both.T
    bdf = beam_deviation_factor(tel)
    sign = 1.0 if tel.frame.x_axis_raises_elevation else -1.0
    # (xel, el) of the beam: the axis's turn plus BDF / F times the focus's move,
    # x for xel and -y for el (the signs of _beam_map).
    beam = point + (bdf / tel.focal_length_m) * sign * np.vstack([feed[0], -feed[1]])
    out = BeamCorrection(
        point @ coef,
        joint[:2, :2],
        feed @ coef,
        joint[2:, 2:],
        covariance=joint,
        beam_rad=beam @ coef,
        beam_covariance_rad2=beam @ cov @ beam.T,
        beam_deviation_factor=bdf,
    )
    secondary = tel.optics.secondary
    gain = None if secondary is None else subreflector_gain(tel, kind=secondary.kind)
    if gain is None:
        return out
    return replace(
        out,
        subreflector_m=gain * out.feed_m,
        subreflector_covariance_m2=gain[:, None] * out.feed_covariance_m2 * gain[None, :],
    )


@dataclass(frozen=True)
class SurfaceCorrection:
    """What one correction stage found; SI units.

    Attributes
    ----------
    strokes : StrokeTable
        One row per actuator; flags ``clipped``, ``undetermined`` (no sample on its
        panels), ``uncertain`` (its deviation ``UNCERTAIN_FACTOR`` times as uncertain
        as the median, or uncovered) and ``uncovered`` (no measurement near it),
        joined by ``;``.
    solution : StrokeSolution
        The stroke solve itself (strokes, their propagated sigma, the residual).
    terms : tuple of str
        Names of the removed terms, :data:`PARABOLOID_TERMS` (+ ``"focal"``).
    removed : dict
        The best-fit paraboloid's terms by name, m and rad.
    pointing_arcsec : (2,) ndarray
        Turn of the best-fit paraboloid's axis about the dish's x and y axes, in that
        order ``(rx, ry)``; not ``(xel, el)``, which :class:`BeamCorrection` gives
        (``beam.pointing_arcsec``, and the beam with the feed in place).
    feed_correction_m : (3,) ndarray
        Where the best-fit focus moved (move the feed or subreflector by this).
    focal_length_m : float
        Of the best-fit paraboloid (the design value unless ``free_focal``).
    sample_xyz_m : (N, 3) ndarray
        The samples, on the design surface.
    deviation_m : (N,) ndarray
        Normal deviation of the samples after the best fit.
    misfit_m : (N,) ndarray
        What the strokes leave at each sample, ``deviation + influence @ strokes``:
        the panel model's misfit (and the samples' own noise); samples off the
        panels keep their deviation.
    misfit_rms_m : float
        RMS of ``misfit_m`` over the samples on the panels (unweighted).
    actuator_xyz_m : (A, 3) ndarray
    actuator_deviation_m, actuator_sigma_m : (A,) ndarray
        Normal deviation at each actuator after the best fit, and its 1-sigma (NaN
        when no sigma was given or propagated).
    uncovered : (A,) bool ndarray
        No measurement near the actuator.
    residual_half_path_rms_m : float
        Predicted illumination-weighted half-path RMS after the strokes over the
        samples on the panels (see :func:`correct_surface`).
    efficiency_after : dict
        ``{"wavelength_mm": [...], "efficiency": [...]}`` at that RMS.
    removed_covariance : (M, M) ndarray
        Covariance of the removed terms (order of ``terms``); NaN when neither
        ``sigma_m`` nor ``deviation_covariance`` was given.
    beam : BeamCorrection
        Pointing (cross-elevation, elevation), feed and subreflector corrections
        with their covariances (:func:`beam_correction`).
    """

    strokes: object
    solution: object
    terms: tuple
    removed: dict
    pointing_arcsec: np.ndarray
    feed_correction_m: np.ndarray
    focal_length_m: float
    sample_xyz_m: np.ndarray
    deviation_m: np.ndarray
    misfit_m: np.ndarray
    misfit_rms_m: float
    actuator_xyz_m: np.ndarray
    actuator_deviation_m: np.ndarray
    actuator_sigma_m: np.ndarray
    uncovered: np.ndarray
    residual_half_path_rms_m: float
    efficiency_after: dict
    removed_covariance: np.ndarray | None = None
    beam: BeamCorrection | None = None

    def paraboloid_normal(self, xyz_m):
        """Normal displacement of the removed best-fit paraboloid at points.

        Parameters
        ----------
        xyz_m : (K, 3) array_like, m
            Points on the design surface, dish frame.

        Returns
        -------
        (K,) ndarray, m
            Subtract it from a deviation measured there to put it on this fit.
        """
        coef = np.array([self.removed[k] for k in self.terms])
        free = "focal" in self.terms
        f = self.focal_length_m - self.removed.get("focal", 0.0)
        return paraboloid_terms(xyz_m, f, free_focal=free).T @ coef

    def summary(self):
        """A JSON-ready dict of the figures, units in the key names."""
        s = self.strokes.stroke_mm
        flagged = sum(1 for fl in self.strokes.flags if fl)
        return {
            "n_actuators": len(s),
            "stroke_rms_mm": float(np.sqrt(np.mean(s**2))),
            "stroke_min_mm": float(s.min()),
            "stroke_max_mm": float(s.max()),
            "n_flagged": flagged,
            "n_uncovered": int(np.count_nonzero(self.uncovered)),
            "rms_after_best_fit_mm": float(np.sqrt(np.mean(self.deviation_m**2)) * 1e3),
            "misfit_rms_mm": self.misfit_rms_m * 1e3,
            "residual_half_path_rms_mm": self.residual_half_path_rms_m * 1e3,
            "efficiency_after": self.efficiency_after,
            "pointing_arcsec": [float(v) for v in self.pointing_arcsec],
            "feed_correction_mm": [float(v) * 1e3 for v in self.feed_correction_m],
            **({} if self.beam is None else self.beam.summary()),
            "focal_length_m": self.focal_length_m,
        }


@dataclass(frozen=True)
class CloudCorrection:
    """A point cloud's correction and how its points were placed in the dish frame.

    Attributes
    ----------
    correction : SurfaceCorrection
        The stage run on the cloud's normal deviations.
    fit : SurfaceFit or None
        The fixed-focal fit that placed the cloud in the dish frame (None when the
        points were taken as already in it).
    used : (N,) bool ndarray
        The input points that became samples (the fit's inliers).
    """

    correction: SurfaceCorrection
    fit: object
    used: np.ndarray


def paraboloid_terms(xyz_m, focal_length_m, *, free_focal=False):
    """Normal displacement of the best-fit paraboloid's terms per unit coefficient.

    The rigid motions ``d = t + omega x p`` (about the vertex, linearised) seen along
    the design normal ``n``: ``n . e_k`` for ``tx, ty, tz`` (m/m) and ``n . (e_k x p)``
    for ``rx, ry`` (m/rad); with ``free_focal`` the focal change ``focal`` (m/m),
    ``-n_z r**2 / (4 F**2)`` (at fixed ``(x, y)`` the surface drops by
    ``r**2 dF / (4 F**2)``). The same fields as
    :func:`dishsurf.surface.modes.rigid_modes` and
    :func:`~dishsurf.surface.modes.focal_mode`, written here so that the stage needs
    no modal basis.

    Parameters
    ----------
    xyz_m : (N, 3) array_like, m
        Points on the design surface, dish frame.
    focal_length_m : float, m
        Design focal length ``F``.
    free_focal : bool
        Add the focal term.

    Returns
    -------
    (M, N) ndarray
        Rows in the order of :data:`PARABOLOID_TERMS` (+ ``"focal"``).

    Examples
    --------
    >>> paraboloid_terms([[0.0, 0.0, 0.0]], 10.0)[:, 0].tolist()  # the vertex: only tz
    [-0.0, -0.0, 1.0, 0.0, 0.0]
    """
    pts = _xyz_points(xyz_m)
    f = float(focal_length_m)
    n = normals(pts[:, 0], pts[:, 1], f)
    rows = [n[:, 0], n[:, 1], n[:, 2]]
    for axis in (0, 1):
        e = np.zeros(3)
        e[axis] = 1.0
        rows.append(np.einsum("ij,ij->i", n, np.cross(e, pts)))
    if free_focal:
        r2 = pts[:, 0] * pts[:, 0] + pts[:, 1] * pts[:, 1]
        n_z = 1.0 / np.sqrt(1.0 + r2 / (4.0 * f * f))
        rows.append(-n_z * r2 / (4.0 * f * f))
    return np.array(rows)


def _xyz_points(xyz_m):
    pts = np.asarray(xyz_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must be an (N, 3) array of x, y, z in m, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("points must be finite")
    return pts


def _per_item(values, n, name, *, positive=False):
    if values is None:
        return None
    x = np.asarray(values, dtype=float)
    if x.ndim == 0:  # one value for every item
        x = np.full(n, float(x))
    if x.shape != (n,):
        raise InputError(f"{name} must give {n} values, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError(f"{name} must be finite")
    if positive and not np.all(x > 0):
        raise InputError(f"{name} must be > 0")
    return x


def correct_surface(
    tel,
    xyz_m,
    deviation_m,
    *,
    sigma_m=None,
    weights=None,
    free_focal=False,
    actuators_now_m=None,
    actuator_deviation_m=None,
    actuator_sigma_m=None,
    uncovered=None,
    near_m=None,
    regularisation=1e-3,
    deviation_covariance=None,
):
    """Remove the best-fit paraboloid from deviation samples and solve the strokes.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its design focal length, panels, actuator axes and limits, and illumination.
    xyz_m : (N, 3) array_like, m
        Sample points on the design surface, dish frame (from any measurement: a
        solved surface, a point cloud's foot points, a holography map).
    deviation_m : (N,) array_like, m
        Normal deviation at the samples (> 0 toward the focus), before the best fit.
    sigma_m : float or (N,) array_like, m, optional
        1-sigma of each deviation, independent between samples (> 0). Weights the
        fit by ``1 / sigma**2`` (unless ``weights``) and is propagated to the strokes.
    weights : (N,) array_like, optional
        Weights (>= 0) of the samples' squared misfits in the best fit and the stroke
        solve; default ``1 / sigma**2``, else equal.
    free_focal : bool
        Remove the best-fit focal change too (default: the design focal length).
    actuators_now_m : (A,) array_like, m, optional
        Actuator positions now (default zero): the strokes are increments from them
        and the limits apply to the positions.
    actuator_deviation_m : (A,) array_like, m, optional
        Normal deviation at the actuators before the best fit, where the caller knows
        it better than the samples (an image solve evaluates its surface there); the
        same best fit is removed from it. Default: the deviation the strokes cancel,
        ``-stroke * (a . n)``.
    actuator_sigma_m : (A,) array_like, m, optional
        1-sigma of the deviation at the actuators after the best fit (e.g. from a
        correlated covariance); used for the table's sigma, the ``uncertain`` flag
        and the predicted residual. Default: the strokes' sigma propagated from
        ``sigma_m`` times ``a . n``.
    uncovered : (A,) bool array_like, optional
        Actuators no measurement checks (e.g. a failed camera's region, known to the
        caller). Default: those with no sample within ``near_m``.
    near_m : float, m, optional
        The distance for the default ``uncovered``: by default each actuator's
        distance to its nearest neighbouring actuator.
    regularisation : float
        Of the stroke solve (:func:`~dishsurf.actuators.panels.solve_strokes`).
    deviation_covariance : callable, optional
        ``q (R, N) -> (R, R)``: the covariance of the linear combinations ``q @
        deviation_m`` (e.g. ``lambda q: solution.functional_covariance(xyz_m, q)`` of
        an image solve, whose samples are correlated). Gives the covariance of the
        removed terms, hence the sigmas of the pointing and feed corrections; by
        default it is propagated from ``sigma_m`` (independent samples), or unknown.

    Returns
    -------
    SurfaceCorrection

    Notes
    -----
    *Best fit.* ``min sum w (d - A c)**2`` over the samples, ``A`` from
    :func:`paraboloid_terms`; the pointing is ``(rx, ry)`` and the feed correction
    ``t + omega x (0, 0, F) + (0, 0, dF)``, the focus of the moved paraboloid.

    *Sigma.* The strokes' sigma is the exact propagation of ``sigma_m`` through the
    linear stroke estimator (its regulariser included) of the unbounded solve. It
    leaves out: the best-fit removal's share (the removed terms are taken as known;
    their error, correlated over the dish, is ~ ``sqrt(M / A)`` of a stroke's sigma
    when the samples spread evenly, ~5 % for qtt's 2048), any correlation between the
    samples, whatever placed the samples (e.g. the rigid fit of a cloud), and the
    panel model's misfit, which is a bias.

    *Predicted residual.* ``sqrt(<h**2> + <sigma_h**2>)`` over the samples on the
    panels, weighted by the illumination taper (:func:`illumination_weights`, samples
    taken as spread evenly over the area): ``h`` the half-path misfit the strokes
    leave, ``sigma_h`` the half-path sigma of the corrected surface, interpolated
    from the actuators' variances by the panel model's weights (the strokes copy the
    measured surface's errors). With ``sigma_m`` the misfit holds the samples' own
    noise, which is not on the surface: its expected share,
    ``(1 - p / N) <(sigma * hpf)**2>`` with ``p`` the fitted unknowns, is taken out
    (floor 0). Surface beyond the samples' basis (none here) and actuator errors are
    not in it.

    Examples
    --------
    >>> import numpy as np
    >>> from dishsurf.telescope import load_telescope
    >>> tel = load_telescope("generic-small")
    >>> xyz = tel.layout.actuators.xyz(tel.focal_length_m)  # one sample per actuator
    >>> lift = 1e-3 * paraboloid_terms(xyz, tel.focal_length_m)[2]  # the dish 1 mm up
    >>> c = correct_surface(tel, xyz, lift)
    >>> round(c.removed["tz"] * 1e3, 6), float(abs(c.strokes.stroke_mm).max()) < 1e-6
    (1.0, True)
    """
    layout = tel.layout
    f = tel.focal_length_m
    pts = _xyz_points(xyz_m)
    n_samples = len(pts)
    dev_in = _per_item(deviation_m, n_samples, "deviation_m")
    sigma = _per_item(sigma_m, n_samples, "sigma_m", positive=True)
    w = _per_item(weights, n_samples, "weights")
    if w is not None and np.any(w < 0):
        raise InputError("weights must be >= 0")
    terms = PARABOLOID_TERMS + (("focal",) if free_focal else ())
    if n_samples < len(terms):
        raise InputError(
            f"the best-fit paraboloid has {len(terms)} terms; {n_samples} samples are too few"
        )
    n_act = len(layout.actuators)
    now = _per_item(
        np.zeros(n_act) if actuators_now_m is None else actuators_now_m, n_act, "actuators_now_m"
    )
    axes = actuator_axes(layout, f, axis=tel.actuators.axis)
    an = np.einsum("ij,ij->i", axes, actuator_normals(layout, f))
    act_xyz = layout.actuators.xyz(f)

    # 1. The best-fit paraboloid.
    a = paraboloid_terms(pts, f, free_focal=free_focal).T
    fit_w = w if w is not None else (None if sigma is None else sigma**-2)
    if fit_w is None:
        coef, *_ = np.linalg.lstsq(a, dev_in, rcond=None)
    else:
        sw = np.sqrt(fit_w)
        coef, *_ = np.linalg.lstsq(a * sw[:, None], dev_in * sw, rcond=None)
    removed = dict(zip(terms, (float(c) for c in coef), strict=True))
    dev = dev_in - a @ coef
    terms_cov = _terms_covariance(a, fit_w, sigma, deviation_covariance)

    # 2. The strokes, within the limits of the positions.
    limits = tel.stroke_limits_m
    sol = solve_strokes(
        layout,
        f,
        pts[:, :2],
        dev,
        weights=w,
        sigma_m=sigma,
        regularisation=regularisation,
        limits_m=(limits[0] - now, limits[1] - now),
        axes=axes,
    )
    table = stroke_table(layout, sol, actuators_now_m=now, limits_m=limits)

    # 3. The actuators' deviations and sigmas, the flags.
    if actuator_deviation_m is None:
        dev_act = -sol.strokes_m * an
    else:
        given = _per_item(actuator_deviation_m, n_act, "actuator_deviation_m")
        dev_act = given - paraboloid_terms(act_xyz, f, free_focal=free_focal).T @ coef
    if actuator_sigma_m is None:
        sig_act = sol.sigma_m * an
    else:
        sig_act = _per_item(actuator_sigma_m, n_act, "actuator_sigma_m")
        table = replace(table, sigma_mm=sig_act / an * 1e3)
    if uncovered is None:
        uncovered = _far_from_samples(act_xyz, pts, near_m)
    else:
        uncovered = np.asarray(uncovered, dtype=bool)
        if uncovered.shape != (n_act,):
            raise InputError(f"uncovered must give {n_act} values, got shape {uncovered.shape}")
    known = np.isfinite(sig_act)
    uncertain = uncovered.copy()
    if known.any():
        uncertain[known] |= sig_act[known] > UNCERTAIN_FACTOR * np.median(sig_act[known])
    table = replace(
        table,
        flags=tuple(
            ";".join(x for x, on in ((fl, bool(fl)), ("uncertain", u), ("uncovered", c)) if on)
            for fl, u, c in zip(table.flags, uncertain, uncovered, strict=True)
        ),
    )

    # 4. What the correction leaves.
    g = influence_matrix(layout, f, pts[:, :2])
    on = np.diff(g.indptr) > 0
    # The taper is about the aperture's centre; the half-path factor is the parent's
    # (the normal's tilt from the parent's axis).
    ill = illumination_weights(
        tel.aperture_radius_m(pts[on]),
        diameter_m=tel.optics.diameter_m,
        edge_taper_db=tel.optics.edge_taper_db,
    )
    hpf = half_path_factor(np.hypot(pts[on, 0], pts[on, 1]), f)
    half = sol.residual_m[on] * hpf
    # The variance at the samples from that at the actuators through the panel model's
    # weights: the variance interpolated as the strokes interpolate the surface.
    sig_samples = np.sqrt(np.clip(g[on] @ np.where(known, sig_act, 0.0) ** 2, 0.0, None))
    sig_half = sig_samples * hpf
    if sigma is None:
        half_rms = float(np.sqrt(np.average(half**2 + sig_half**2, weights=ill)))
    else:
        p = int(np.count_nonzero(sol.determined)) + len(terms)
        noise = (1.0 - min(p, on.sum()) / on.sum()) * np.average(
            (sigma[on] * hpf) ** 2, weights=ill
        )
        misfit_ms = max(0.0, float(np.average(half**2, weights=ill)) - noise)
        half_rms = float(np.sqrt(misfit_ms + np.average(sig_half**2, weights=ill)))
    pointing = np.array([removed["rx"], removed["ry"]]) / _ARCSEC
    # The focus of the moved paraboloid: the vertex moved by t, the axis turned by
    # (rx, ry), the focal length changed by dF.
    omega = np.array([removed["rx"], removed["ry"], 0.0])
    t = np.array([removed["tx"], removed["ty"], removed["tz"]])
    feed = t + np.cross(omega, [0.0, 0.0, f]) + np.array([0.0, 0.0, removed.get("focal", 0.0)])
    return SurfaceCorrection(
        strokes=table,
        solution=sol,
        terms=terms,
        removed=removed,
        pointing_arcsec=pointing,
        feed_correction_m=feed,
        focal_length_m=f + removed.get("focal", 0.0),
        sample_xyz_m=pts,
        deviation_m=dev,
        misfit_m=sol.residual_m,
        misfit_rms_m=sol.rms_after_m,
        actuator_xyz_m=act_xyz,
        actuator_deviation_m=dev_act,
        actuator_sigma_m=sig_act,
        uncovered=uncovered,
        residual_half_path_rms_m=half_rms,
        efficiency_after=efficiency_table(half_rms, WAVELENGTHS_M),
        removed_covariance=terms_cov,
        beam=beam_correction(tel, removed, terms_cov),
    )


def _terms_covariance(a, fit_w, sigma, deviation_covariance):
    """Covariance of the best fit's coefficients, ``Q C Q^T`` for the estimator ``Q``.

    ``Q`` is the least-squares projection of the samples on the terms (weighted as
    the fit is): ``coef = Q @ deviation``.
    """
    if fit_w is None:
        q = np.linalg.pinv(a)
    else:
        sw = np.sqrt(fit_w)
        q = np.linalg.pinv(a * sw[:, None]) * sw[None, :]
    if deviation_covariance is not None:
        cov = np.asarray(deviation_covariance(q), dtype=float)
        if cov.shape != (len(q), len(q)):
            raise InputError(
                f"deviation_covariance must return a ({len(q)}, {len(q)}) matrix, got {cov.shape}"
            )
        return 0.5 * (cov + cov.T)
    if sigma is not None:
        return (q * sigma**2) @ q.T
    return np.full((len(q), len(q)), np.nan)


def _far_from_samples(act_xyz, pts, near_m):
    """Actuators with no sample within ``near_m`` (default: the actuator spacing)."""
    xy = act_xyz[:, :2]
    if near_m is None:
        spacing, _ = cKDTree(xy).query(xy, k=2)
        near = spacing[:, 1]
    else:
        if not (np.isfinite(near_m) and near_m > 0):
            raise InputError(f"near_m must be a positive distance in m, got {near_m}")
        near = np.full(len(xy), float(near_m))
    d, _ = cKDTree(pts[:, :2]).query(xy)
    return d > near


# The turn of a cloud onto an off-axis aperture: searched this far either side of the
# centroid's estimate, in these steps; a point counts as outside the rim beyond this.
_TURN_SEARCH_RAD = np.radians(1.0)
_TURN_STEP_RAD = np.radians(0.0005)
_RIM_TOL_M = 5e-3


def _turned_onto_aperture(pts, used, tel):
    """Dish-frame points turned about the axis so that the cloud lies on the aperture.

    The fit fixes the axis and the vertex, not the turn about the axis (a paraboloid
    of revolution does not see it). Off axis, the aperture does: every measured point
    lies inside the rim. A first turn puts the area-weighted centroid of the used
    points on the centre's azimuth; then, among the turns within 1 deg of it, those
    that leave the fewest points outside the circle (by more than 5 mm) form an
    interval, and its middle is taken. Shadows inside the aperture do not move it;
    only the rim's coverage does.
    """
    xy = pts[used, :2]
    c = tel.aperture_centre_m
    rim = tel.optics.diameter_m / 2.0
    centroid = np.average(xy, axis=0, weights=area_weights(xy))
    first = np.arctan2(c[1], c[0]) - np.arctan2(centroid[1], centroid[0])
    turns = first + np.arange(-_TURN_SEARCH_RAD, _TURN_SEARCH_RAD, _TURN_STEP_RAD)
    # Only points near the rim can leave it in a turn this small.
    start = Rotation.from_rotvec([0.0, 0.0, first]).apply(np.column_stack([xy, 0 * xy[:, 0]]))
    reach = _TURN_SEARCH_RAD * (np.hypot(*c) + rim)
    near = np.hypot(start[:, 0] - c[0], start[:, 1] - c[1]) > rim - reach
    p = xy[near]
    outside = np.empty(len(turns), dtype=int)
    for k, t in enumerate(turns):
        ct, st = np.cos(t), np.sin(t)
        x, y = ct * p[:, 0] - st * p[:, 1], st * p[:, 0] + ct * p[:, 1]
        outside[k] = np.count_nonzero(np.hypot(x - c[0], y - c[1]) > rim + _RIM_TOL_M)
    best = turns[outside == outside.min()]
    angle = 0.5 * (best.min() + best.max())
    return Rotation.from_rotvec([0.0, 0.0, angle]).apply(pts)


def correct_cloud(
    tel,
    points_m,
    *,
    dish_frame=False,
    sigma_m=None,
    free_focal=False,
    robust=False,
    max_iterations=200,
):
    """Strokes from a point cloud of the reflector (laser tracker, scanner, V-STARS).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The telescope the cloud measured.
    points_m : (N, 3) array_like, m
        Measured surface points, finite.
    dish_frame : bool
        Take the points as already in the dish frame (vertex at the origin, +z to the
        focus, +x along the elevation axis): the best fit then reports the dish's
        pointing and feed offsets. By default they are placed in it by the
        fixed-focal rigid fit of the design paraboloid
        (:func:`~dishsurf.surface.fit.fit_paraboloid`, ``method="fixed-focal"``, the
        telescope's F), which fixes the axis and the vertex but not the azimuth:
        the cloud's x axis must then lie along the dish's +x (the panels are placed
        by azimuth), and the removed terms are those left after that fit (~0). An
        off-axis aperture fixes the azimuth too: the cloud is turned onto it
        (:func:`_turned_onto_aperture`).
    sigma_m : float or (N,) array_like, m, optional
        1-sigma normal noise of each point, propagated to the strokes.
    free_focal : bool
        Remove the best-fit focal change in the stage (the placing fit keeps the
        design F).
    robust : bool
        Reject outliers in the placing fit (railings, feed legs, ground); they are
        then left out of the samples too.
    max_iterations : int
        Of the placing fit.

    Returns
    -------
    CloudCorrection
        The samples are the foot points of the used points on the design surface,
        with their signed normal distances from it as deviations.
    """
    from dishsurf.surface.fit import fit_paraboloid

    pts = _xyz_points(points_m)
    sigma = _per_item(sigma_m, len(pts), "sigma_m", positive=True)
    fit = None
    used = np.ones(len(pts), dtype=bool)
    if not dish_frame:
        fit = fit_paraboloid(
            pts,
            method="fixed-focal",
            focal_length=tel.focal_length_m,
            robust=robust,
            max_iterations=max_iterations,
        )
        used = np.asarray(fit.inliers, dtype=bool)
        pts = fit.to_dish_frame(pts)
        if tel.off_axis:
            pts = _turned_onto_aperture(pts, used, tel)
    dn, foot, _ = normal_distance(pts[used], tel.focal_length_m, return_foot=True)
    correction = correct_surface(
        tel,
        foot,
        dn,
        sigma_m=None if sigma is None else sigma[used],
        free_focal=free_focal,
    )
    return CloudCorrection(correction=correction, fit=fit, used=used)
