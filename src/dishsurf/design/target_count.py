"""How many targets the dish needs: the fitted-surface error against target count.

The QTT paper (seeds/000 s3.2, Fig. 3) chooses its number of targets like this: take
targets at equal intervals among the panels' "upper-left" corner points, add 0.05 mm
random error along the surface normal, fit the six-term polynomial
``z = c0 + c1 x + c2 y + c3 xy + c4 x^2 + c5 y^2`` by least squares, evaluate the fitted
surface at the 1920 panel corner points and take the RMS against the true paraboloid.
It states that the error falls below 0.1 mm above 320 targets. This module repeats
that study, vectorised over Monte Carlo trials, for the paper's polynomial and for the
rigid-body paraboloid fit, over the whole dish or per measurement unit.

Definitions
-----------
Targets
    :func:`equal_interval_targets`: ``m = count / n_units`` targets per measurement
    unit, at equal intervals through the unit's panel corner points.
Noise
    Independent Gaussian errors of standard deviation ``noise_m`` along the design
    surface normal at each target.
Per-trial error
    The RMS over the evaluation points (the 1920 corner points, or the 2048 actuator
    points) of the offset of the fitted surface from the true one, measured along the
    surface normal (``*_m``, this package's convention) or along z (``*_axial_m``, the
    paper's: the polynomial is a height ``z(x, y)``). The two differ by the factor
    ``n_z = 1 / sqrt(1 + r^2 / 4F^2)`` of :mod:`dishsurf.geometry.paraboloid`, up to 25 %
    at the QTT rim (r = 55 m, F = 36.3 m).
Headline
    The RMS over trials of the per-trial error, ``sqrt(mean(rms_t^2))``; the spread is
    the 5th and 95th percentile of ``rms_t`` over trials.

Both fits are linear in the noise here, so every trial is one matrix product:

``zpoly``
    A target displaced by ``e`` along the normal sits ``e / n_z`` above the design
    surface at its (displaced) ``x, y``, to first order (the second-order term is
    ``e^2 sin^2(theta) / 4F``, ~1e-11 m for 0.05 mm), and the polynomial is linear in
    ``z``. The design matrix is taken at the undisplaced ``x, y`` (the lateral shift of
    ``e sin(theta)``, <= 0.03 mm, changes the fit by ~1e-11 m), so the fitted
    coefficients are ``pinv(A) (e / n_z)`` on top of the exact paraboloid's.
``rigid``
    The rigid-body paraboloid (rotations about x and y, the vertex, F) linearised
    about the true pose: with ``J`` the Jacobian of the signed orthogonal distance
    with respect to those six parameters, a target's distance after a step ``dp`` is
    ``e + J dp``; least squares gives ``dp = -pinv(J_t) e``, and an evaluation point
    on the true surface then lies ``J_x dp`` in front of the fitted surface, so the
    fitted surface sits ``J_x pinv(J_t) e`` along the normal from the true one.
    Second-order terms are ~``e^2 / F`` < 1e-10 m.

The RMS over the evaluation points never forms the (points x trials) offsets: with
``K`` the (points x 6) map from parameters to offsets and ``K = Q R``, the sum of
squares of ``K q`` is ``|R q|^2``, so a trial costs a (6 x n) product.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.geometry.paraboloid import normals

__all__ = [
    "DEFAULT_COUNTS",
    "METHODS",
    "PAPER_CLAIM_COUNT",
    "PAPER_CLAIM_RMS_M",
    "TargetCountStudy",
    "check_ring_layout",
    "equal_interval_target_indices",
    "equal_interval_targets",
    "measurement_unit",
    "target_count_study",
]

DEFAULT_COUNTS = (32, 48, 64, 96, 128, 160, 192, 240, 320, 480, 640, 960)
METHODS = ("zpoly", "rigid")
# seeds/000 s3.2: "above 320 targets the fitting error is below 0.1 mm".
PAPER_CLAIM_COUNT = 320
PAPER_CLAIM_RMS_M = 0.1e-3

_N_PARAMS = {"zpoly": 6, "rigid": 6}
_PERCENTILES = (5.0, 95.0)
# Panel and actuator azimuths fall exactly on unit edges (QTT: a 32-panel ring starts
# a panel every 11.25 deg, and the edges of 22.5 deg units centred on 0 sit at odd
# multiples of 11.25 deg); a position within this fraction of a unit width of an edge
# is put on the edge, so that rounding of cos/atan2 cannot move it across.
_EDGE_TOLERANCE = 1e-9
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _positive_int(value, name, *, minimum=1):
    if isinstance(value, bool) or not np.isscalar(value) or int(value) != value:
        raise InputError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise InputError(f"{name} must be a whole number >= {minimum}, got {value!r}")
    return int(value)


def _focal_length(focal_length_m):
    f = float(focal_length_m)
    if not (np.isfinite(f) and f > 0):
        raise InputError(f"focal length must be a positive number of metres, got {focal_length_m}")
    return f


def check_ring_layout(layout):
    """Refuse a layout without rings: the study is defined ring by ring.

    Its targets are each ring's panels' upper-left corners (outer boundary, start
    azimuth) taken in ring order (seeds/000 s3.2), which a table of panels of any
    shape does not give.

    Parameters
    ----------
    layout : PanelLayout or TableLayout
        The panels.

    Returns
    -------
    PanelLayout
        ``layout``, when it is a ring layout.

    Raises
    ------
    InputError
        A table layout.
    """
    if getattr(layout, "kind", "rings") != "rings":
        raise InputError(
            "the target-count study needs a ring layout ([panels] boundaries_m and "
            "panels_per_ring: targets on each ring's upper-left panel corners), got "
            "panels and actuators given as tables"
        )
    return layout


def measurement_unit(azimuth_rad, *, n_units=16, unit_offset_rad=0.0):
    """The measurement unit each azimuth belongs to (0-based).

    Unit ``k`` (0-based; the paper's unit ``k + 1``) is the sector
    ``[c_k - w / 2, c_k + w / 2)`` with ``w = 2 pi / n_units`` and centre
    ``c_k = unit_offset_rad + k w``. Azimuths within 1e-9 of a unit width of an edge
    count as on it.

    Parameters
    ----------
    azimuth_rad : array_like, rad
        Azimuths, measured from +x toward +y; any range.
    n_units : int
        Number of equal sectors around the dish.
    unit_offset_rad : float
        Azimuth of the centre of unit 0.

    Returns
    -------
    int ndarray
        Unit index in ``0 .. n_units - 1``, the shape of ``azimuth_rad``.

    Examples
    --------
    >>> measurement_unit(np.radians([0.0, 11.25, 350.0, -11.25]), n_units=16).tolist()
    [0, 1, 0, 0]
    """
    n_units = _positive_int(n_units, "n_units")
    width = 2.0 * np.pi / n_units
    s = np.mod(np.asarray(azimuth_rad, dtype=float) - unit_offset_rad + width / 2, 2 * np.pi)
    s = s / width
    nearest = np.round(s)
    s = np.where(np.abs(s - nearest) < _EDGE_TOLERANCE, nearest, s)
    return np.mod(np.floor(s).astype(int), n_units)


def _azimuth(points):
    return np.arctan2(points[:, 1], points[:, 0])


def equal_interval_target_indices(layout, *, count, n_units=16, unit_offset_rad=0.0):
    """Which panel corner points carry the equal-interval targets, and their units.

    In each unit the panels whose upper-left point lies in the unit's sector
    (:func:`measurement_unit`) are ordered ring by ring (inner first), then by
    azimuth from a start that moves on by 0.618 of the sector from ring to ring
    (so that equal steps do not line up on one meridian); of these ``P_u`` points the
    ``m = count / n_units`` targets are number ``floor((j + 0.5) P_u / m)``,
    ``j = 0 .. m - 1``.

    Parameters
    ----------
    layout : PanelLayout
        The panel rings.
    count : int
        Number of targets on the dish, a multiple of ``n_units``.
    n_units : int
        Number of measurement units (equal azimuth sectors).
    unit_offset_rad : float
        Azimuth of the centre of unit 0.

    Returns
    -------
    panel_index : (count,) int ndarray
        Rows of ``layout.panels`` (and of ``layout.corner_points``), unit by unit.
    unit : (count,) int ndarray
        The 0-based unit of each target.

    Raises
    ------
    InputError
        ``count`` not a positive multiple of ``n_units``, more targets per unit
        than a unit has panels, or a table layout (:func:`check_ring_layout`).

    Examples
    --------
    >>> from dishsurf.geometry.layout import PanelLayout
    >>> layout = PanelLayout((2.0, 4.0, 6.0), (8, 16))
    >>> idx, unit = equal_interval_target_indices(layout, count=8, n_units=4)
    >>> idx.tolist(), unit.tolist()
    ([0, 22, 2, 10, 4, 14, 6, 18], [0, 0, 1, 1, 2, 2, 3, 3])
    """
    n_units = _positive_int(n_units, "n_units")
    count = _positive_int(count, "target count")
    if count % n_units:
        raise InputError(
            f"target count {count} is not a multiple of the {n_units} measurement units: "
            "every unit gets the same number of targets"
        )
    m = count // n_units
    panels = check_ring_layout(layout).panels
    phi = panels.phi_start_rad
    unit = measurement_unit(phi, n_units=n_units, unit_offset_rad=unit_offset_rad)
    width = 2.0 * np.pi / n_units
    # Azimuth from the unit's start edge, so that the order runs on across 0 rad.
    from_edge = np.mod(phi - (unit_offset_rad + unit * width - width / 2), 2 * np.pi)
    from_edge = np.where(from_edge > 2 * np.pi - _EDGE_TOLERANCE * width, 0.0, from_edge)
    # Each ring starts its azimuth order a golden-ratio fraction of the sector further
    # on than the ring inside it: a plain stepping through "ring by ring, then azimuth"
    # hits one meridian whenever the step equals a ring's panel count per unit (for
    # QTT, 15 targets per unit put every outer one on the same line and the per-unit
    # fit loses rank).
    shifted = np.mod(from_edge + panels.ring * _GOLDEN * width, width)
    order = np.lexsort((shifted, panels.ring, unit))
    per_unit = np.bincount(unit, minlength=n_units)
    if m > per_unit.min():
        raise InputError(
            f"{count} targets put {m} in each of the {n_units} units, but a unit has only "
            f"{per_unit.min()} panel corner points; use at most {n_units * per_unit.min()}"
        )
    first = np.concatenate([[0], np.cumsum(per_unit)[:-1]])
    j = np.arange(m)
    picks = [order[first[u] + ((j + 0.5) * per_unit[u] / m).astype(int)] for u in range(n_units)]
    panel_index = np.concatenate(picks)
    return panel_index, np.repeat(np.arange(n_units), m)


def equal_interval_targets(layout, focal_length_m, *, count, n_units=16, unit_offset_rad=0.0):
    """Equal-interval targets on the panel corner points (seeds/000 s3.2).

    Parameters
    ----------
    layout : PanelLayout
        The panel rings.
    focal_length_m : float
        Focal length of the design paraboloid, m.
    count : int
        Number of targets, a multiple of ``n_units``.
    n_units : int
        Number of measurement units.
    unit_offset_rad : float
        Azimuth of the centre of unit 0.

    Returns
    -------
    (count, 3) ndarray, m
        Target positions on the design surface, unit by unit; their units are the
        second result of :func:`equal_interval_target_indices`.

    Raises
    ------
    InputError
        As :func:`equal_interval_target_indices`, or a bad focal length.

    Examples
    --------
    >>> from dishsurf.geometry.layout import PanelLayout
    >>> layout = PanelLayout((2.0, 4.0, 6.0), (8, 16))
    >>> equal_interval_targets(layout, 3.0, count=8, n_units=4).shape
    (8, 3)
    """
    f = _focal_length(focal_length_m)
    idx, _ = equal_interval_target_indices(
        layout, count=count, n_units=n_units, unit_offset_rad=unit_offset_rad
    )
    return layout.corner_points(f)[idx]


# --------------------------------------------------------------------------------------
# The two fits as linear maps from the normal noise to the fitted surface's offset.


def _zpoly_basis(points):
    x, y = points[:, 0], points[:, 1]
    return np.column_stack([np.ones_like(x), x, y, x * y, x * x, y * y])


def _rigid_jacobian(points, focal_length):
    # Imported here: fit.py is the real fitter and this only borrows its Jacobian.
    from dishsurf.surface.fit import _orthogonal_model

    return _orthogonal_model(points, 0.0, 0.0, np.zeros(3), focal_length)[1]


def _nz(points, focal_length):
    return normals(points[:, 0], points[:, 1], focal_length)[:, 2]


def _target_map(method, targets, focal_length):
    """Matrix B and row factors s such that the parameters are q = pinv(B) (s * e)."""
    if method == "zpoly":
        # The polynomial fits z: a normal error e is a height error e / n_z.
        return _zpoly_basis(targets), 1.0 / _nz(targets, focal_length)
    return _rigid_jacobian(targets, focal_length), np.ones(len(targets))


def _offset_maps(method, points, focal_length):
    """Maps K from the parameters q to the normal and the axial offsets at points."""
    nz = _nz(points, focal_length)
    if method == "zpoly":
        axial = _zpoly_basis(points)  # q are height coefficients
        return axial * nz[:, None], axial
    normal = _rigid_jacobian(points, focal_length)  # J_x pinv(J_t) e, module docstring
    return normal, normal / nz[:, None]


def _influence(target_matrix, target_scale, reducers, n_params):
    """(len(reducers), 6, n) matrices R pinv(B) diag(s), or None when B loses rank.

    Columns are scaled to unit norm before the pseudo-inverse, so that the metres and
    square metres of the polynomial (and radians of the rigid fit) do not enter the
    rank decision.
    """
    if len(target_matrix) < n_params:
        return None
    norms = np.linalg.norm(target_matrix, axis=0)
    norms[norms == 0] = 1.0
    u, s, vt = np.linalg.svd(target_matrix / norms, full_matrices=False)
    if not s[-1] > s[0] * 1e-10:
        return None
    pinv = (vt.T / s) @ u.T / norms[:, None]  # pinv of the unscaled matrix
    pinv = pinv * target_scale[None, :]
    return np.stack([r @ pinv for r in reducers])


def _reducer(offset_map):
    """R with |R q| = |K q| for every q (R from K = Q R), shape (min(N, 6), 6)."""
    if len(offset_map) == 0:
        return np.zeros((0, offset_map.shape[1]))
    return np.linalg.qr(offset_map, mode="r")


@dataclass(frozen=True)
class TargetCountStudy:
    """The fitted-surface error against target count.

    Per trial, the RMS over the evaluation points of (fitted - true surface); the
    headline arrays are the RMS of that over trials, ``sqrt(mean(rms_t^2))``, and the
    bands its 5th and 95th percentile (see the module docstring). ``*_m`` are along the
    surface normal, ``*_axial_m`` along z (the paper's measure). Counts the method
    cannot fit (fewer targets per fit than parameters, or targets that do not
    determine them) are NaN.

    Attributes
    ----------
    counts : tuple of int
        Target counts on the whole dish.
    rms_corners_m, rms_corners_axial_m : (K,) ndarray, m
        Over the panel corner points (one upper-left point per panel).
    rms_actuators_m, rms_actuators_axial_m : (K,) ndarray, m
        Over the actuator points (the shared panel corners).
    band_corners_m, band_corners_axial_m : (K, 2) ndarray, m
        5th and 95th percentile over trials of the per-trial RMS over the corners.
    band_actuators_m, band_actuators_axial_m : (K, 2) ndarray, m
        The same over the actuator points.
    band_percentiles : tuple of float
        The percentiles of the bands, (5, 95).
    trials : int
    noise_m : float
        Standard deviation of the normal target error, m.
    method : str
        ``"zpoly"`` or ``"rigid"``.
    per_unit : bool
        One fit per measurement unit (on its targets, evaluated on its points) rather
        than one for the dish.
    n_units : int
    unit_offset_rad : float
    focal_length_m : float
    """

    counts: tuple
    rms_corners_m: np.ndarray
    rms_corners_axial_m: np.ndarray
    rms_actuators_m: np.ndarray
    rms_actuators_axial_m: np.ndarray
    band_corners_m: np.ndarray
    band_corners_axial_m: np.ndarray
    band_actuators_m: np.ndarray
    band_actuators_axial_m: np.ndarray
    band_percentiles: tuple
    trials: int
    noise_m: float
    method: str
    per_unit: bool
    n_units: int
    unit_offset_rad: float
    focal_length_m: float

    @property
    def label(self):
        """Short description for legends, e.g. ``"zpoly, whole dish"``."""
        return f"{self.method}, {'per unit' if self.per_unit else 'whole dish'}"

    def at(self, count):
        """The headline values at one target count, a dict of floats (m).

        Parameters
        ----------
        count : int
            One of :attr:`counts`.
        """
        if count not in self.counts:
            raise InputError(f"count {count} is not in the study; it has {list(self.counts)}")
        k = self.counts.index(count)
        return {
            "count": int(count),
            "rms_corners_m": float(self.rms_corners_m[k]),
            "rms_corners_axial_m": float(self.rms_corners_axial_m[k]),
            "rms_actuators_m": float(self.rms_actuators_m[k]),
            "rms_actuators_axial_m": float(self.rms_actuators_axial_m[k]),
        }


def _readonly(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _validated_counts(counts):
    try:
        values = list(counts)
    except TypeError:
        raise InputError(f"counts must be a sequence of target counts, got {counts!r}") from None
    if not values:
        raise InputError("counts must hold at least one target count")
    return tuple(_positive_int(c, "target count") for c in values)


def target_count_study(
    layout,
    focal_length_m,
    *,
    counts=DEFAULT_COUNTS,
    trials=1000,
    noise_m=0.05e-3,
    method="zpoly",
    per_unit=False,
    n_units=16,
    unit_offset_rad=0.0,
    rng=None,
):
    """Monte Carlo study of the fitted-surface error against the number of targets.

    For each count: equal-interval targets (:func:`equal_interval_targets`), Gaussian
    normal errors of ``noise_m``, a least-squares fit (linearised, exact to first order
    in the noise; module docstring), and the RMS of (fitted - true surface) over the
    panel corner points and over the actuator points, along the normal and along z.

    Parameters
    ----------
    layout : PanelLayout
        The panel rings, which give the targets' and the evaluation points.
    focal_length_m : float
        Focal length of the design paraboloid, m.
    counts : sequence of int
        Target counts, each a multiple of ``n_units``.
    trials : int
        Monte Carlo trials per count.
    noise_m : float
        Standard deviation of each target's error along the normal, m.
    method : {"zpoly", "rigid"}
        The paper's six-term polynomial in z, or the rigid-body paraboloid (two
        rotations, the vertex, F) in orthogonal distance.
    per_unit : bool
        Fit each measurement unit on its own targets and evaluate it on the
        evaluation points in its sector; a count with fewer than 6 targets per unit
        (or targets that do not determine the fit) gives NaN.
    n_units : int
        Number of measurement units (equal azimuth sectors).
    unit_offset_rad : float
        Azimuth of the centre of unit 0.
    rng : numpy.random.Generator or int, optional
        Source of the noise; by default seed 0, so a study is reproducible. For each
        count in order, ``rng.standard_normal((count, trials))`` is drawn; column ``t``
        times ``noise_m`` is trial ``t``'s error of the targets in the order of
        :func:`equal_interval_targets`. Studies run with the same seed therefore share
        their noise (common random numbers across methods).

    Returns
    -------
    TargetCountStudy

    Raises
    ------
    InputError
        Bad counts (see :func:`equal_interval_target_indices`), trials < 1,
        ``noise_m`` not > 0, an unknown method, a bad focal length or a table layout
        (:func:`check_ring_layout`).

    Examples
    --------
    >>> from dishsurf.geometry.layout import PanelLayout
    >>> layout = PanelLayout((2.0, 4.0, 6.0, 8.0), (16, 32, 32))
    >>> study = target_count_study(layout, 3.0, counts=(8, 32), trials=200, n_units=4)
    >>> study.rms_corners_m.shape, bool(study.rms_corners_m[1] < study.rms_corners_m[0])
    ((2,), True)
    """
    f = _focal_length(focal_length_m)
    check_ring_layout(layout)
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    trials = _positive_int(trials, "trials")
    n_units = _positive_int(n_units, "n_units")
    noise = float(noise_m)
    if not (np.isfinite(noise) and noise > 0):
        raise InputError(f"noise_m must be a positive number of metres, got {noise_m!r}")
    counts = _validated_counts(counts)
    selections = [
        equal_interval_target_indices(
            layout, count=c, n_units=n_units, unit_offset_rad=unit_offset_rad
        )
        for c in counts
    ]
    rng = np.random.default_rng(0 if rng is None else rng)
    n_params = _N_PARAMS[method]
    corners = layout.corner_points(f)
    actuators = layout.actuators.xyz(f)
    evaluation = (corners, actuators)
    # Offsets over each evaluation set, reduced to (<= 6, 6) factors: one set of four
    # (corner normal, corner axial, actuator normal, actuator axial) per fit.
    if per_unit:
        eval_units = [
            measurement_unit(_azimuth(p), n_units=n_units, unit_offset_rad=unit_offset_rad)
            for p in evaluation
        ]
        groups = range(n_units)
    else:
        groups = [None]
    reducers = {}
    for g in groups:
        maps = []
        for points, units in zip(evaluation, eval_units if per_unit else (None, None), strict=True):
            sel = points if g is None else points[units == g]
            maps.extend(_offset_maps(method, sel, f))
        reducers[g] = [_reducer(k) for k in maps]
    sizes = np.array([len(corners), len(corners), len(actuators), len(actuators)], dtype=float)

    rms = np.full((len(counts), 4), np.nan)
    band = np.full((len(counts), 4, 2), np.nan)
    for k, (panel_index, target_unit) in enumerate(selections):
        # Unit-variance draws; noise_m scales the result, so the RMS is exactly linear.
        z = rng.standard_normal((len(panel_index), trials))
        targets = corners[panel_index]
        sum_sq = np.zeros((4, trials))
        usable = True
        for g in groups:
            rows = slice(None) if g is None else target_unit == g
            b, s = _target_map(method, targets[rows], f)
            influence = _influence(b, s, reducers[g], n_params)
            if influence is None:
                usable = False
                break
            for i, m in enumerate(influence):
                v = m @ z[rows]
                sum_sq[i] += np.einsum("ij,ij->j", v, v)
        if not usable:
            continue
        per_trial = noise * np.sqrt(sum_sq / sizes[:, None])
        rms[k] = np.sqrt(np.mean(per_trial**2, axis=1))
        band[k] = np.percentile(per_trial, _PERCENTILES, axis=1).T

    return TargetCountStudy(
        counts=counts,
        rms_corners_m=_readonly(rms[:, 0]),
        rms_corners_axial_m=_readonly(rms[:, 1]),
        rms_actuators_m=_readonly(rms[:, 2]),
        rms_actuators_axial_m=_readonly(rms[:, 3]),
        band_corners_m=_readonly(band[:, 0]),
        band_corners_axial_m=_readonly(band[:, 1]),
        band_actuators_m=_readonly(band[:, 2]),
        band_actuators_axial_m=_readonly(band[:, 3]),
        band_percentiles=_PERCENTILES,
        trials=trials,
        noise_m=noise,
        method=method,
        per_unit=bool(per_unit),
        n_units=n_units,
        unit_offset_rad=float(unit_offset_rad),
        focal_length_m=f,
    )
