"""Simulated holography beams: the aperture field of a description and its far field.

Time convention ``exp(+j omega t)`` (:mod:`dishsurf.holography.beammap`): a path
``L`` contributes ``exp(-j k L)``. The aperture field is

    A(x, y) = a(r) open(x, y) exp(-j k dL(x, y)),

with ``a`` the description's illumination, ``open`` the blockage (the hub when it
blocks, the subreflector's rim, the feed legs' shadows on the plane wave *and* on the
converging wave between the dish and the focus) and ``dL`` the excess path:

* a surface displacement ``d`` (a 3-D field or a normal deviation ``dn``) changes
  the path of the ray that comes down the axis (``s_in = -z``) and leaves toward
  the focus (``s_out``) by ``d . (s_in - s_out)``; for a normal deviation toward
  the focus that is ``-2 dn cos(alpha)``, ``cos(alpha) = 1 / sqrt(1 + r^2 / 4F^2)``;
* an axial move ``d_z`` (along +z, away from the vertex) of the feed (prime focus)
  or of the subreflector adds ``d_z [(1 - a^2) / (1 + a^2) + (1 - b^2) / (1 + b^2)]``,
  ``a = r / 2F``, ``b = r / 2F_eff`` (the second term only with a subreflector): the
  projection of the move on the rays in and out of the mirror that moved;
* a lateral feed move ``(d_x, d_y)`` (prime focus) adds ``-(d_x x + d_y y) / (F (1 + a^2))``,
  the move's projection on the ray from the focus to the surface.

The far field is summed directly, ``V(u, v) = sum A exp(+j k (u x + v y)) dx dy``
(the source at direction cosines ``(u, v)``), on an aperture grid finer than the
inversion's, so that a test of the inversion's FFT is not the same DFT twice. A
pointing offset ``(p_u, p_v)`` evaluates the beam at ``(u - p_u, v - p_v)``: the map's
peak lands at ``(p_u, p_v)``. A reference phase drift multiplies each sample by
``exp(j phi(t))``; boresight samples between the rows record it.

A source at a finite distance ``R`` (a tower) sends a spherical wave: the aperture
point at radius ``r`` is ``sqrt(R^2 + r^2) - R`` farther from it than the centre, and
the feed (or subreflector) is refocused for ``R`` by the axial move that cancels that
path's ``r^2 / 2R``: ``F^2 / R`` at prime focus, ``1 / (R (1 / F^2 + 1 / F_eff^2))``
with a subreflector. What is left is about the quartic ``r^4 / 8 F^2 R`` at prime focus
(docs/holography.md, "Near-field maps").

Scattered samples (``jitter_cells``): every raster sample is moved by a Gaussian
offset in u and v (RMS in raster cells), kept within 0.9 cells beyond the raster's
edge, and the beam summed there instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dishsurf.errors import InputError
from dishsurf.holography.aperture import open_aperture, require_on_axis
from dishsurf.holography.beammap import C_M_PER_S, BeamMap
from dishsurf.holography.gridding import BeamSamples

__all__ = [
    "SimulatedBeam",
    "aperture_field",
    "excess_path_m",
    "far_field",
    "far_field_at",
    "near_field_refocus_m",
    "open_aperture",
    "simulate_beam_map",
]


def _surface(tel, gx, gy):
    f = tel.focal_length_m
    return np.stack([gx, gy, (gx**2 + gy**2) / (4.0 * f)], axis=-1)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def excess_path_m(tel, gx, gy, *, deviation=None, normal_m=None, defocus_m=0.0, feed_xy_m=(0, 0)):
    """Excess path ``dL`` (m) of the aperture points over the design's.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its focal length and subreflector.
    gx, gy : ndarray, m
        Aperture points.
    deviation : DeformationField, optional
        A 3-D displacement field of the surface (``displacement(xyz_m) -> (N, 3)``).
    normal_m : callable or ndarray, optional
        A normal deviation (toward the focus > 0): ``normal_m(x, y)`` or an array of
        the points' shape, m.
    defocus_m : float, m
        Axial move of the feed (prime focus) or the subreflector, along +z.
    feed_xy_m : (2,) float, m
        Lateral move of the feed (prime focus only).

    Returns
    -------
    ndarray of the points' shape, m
    """
    f = tel.focal_length_m
    p = _surface(tel, gx, gy)
    s_in = np.array([0.0, 0.0, -1.0])
    s_out = _unit(np.array([0.0, 0.0, f]) - p)
    path = np.zeros(gx.shape)
    if deviation is not None:
        d = np.asarray(deviation.displacement(p.reshape(-1, 3)), float).reshape(p.shape)
        path += np.einsum("...i,...i", d, s_in - s_out)
    if normal_m is not None:
        dn = normal_m(gx, gy) if callable(normal_m) else np.asarray(normal_m, float)
        n = _unit(np.stack([-gx / (2 * f), -gy / (2 * f), np.ones_like(gx)], axis=-1))
        path += np.einsum("...i,...i", dn[..., None] * n, s_in - s_out)
    a2 = (gx**2 + gy**2) / (4.0 * f * f)
    axial = (1.0 - a2) / (1.0 + a2)
    sec = tel.optics.secondary
    if sec is not None:
        b2 = (gx**2 + gy**2) / (4.0 * sec.effective_focal_length_m**2)
        axial = axial + (1.0 - b2) / (1.0 + b2)
    path += float(defocus_m) * axial
    fx, fy = (float(v) for v in feed_xy_m)
    if (fx or fy) and sec is not None:
        raise InputError("feed_xy_m: a lateral feed move is modelled for prime focus only")
    path -= (fx * gx + fy * gy) / (f * (1.0 + a2))
    return path


def aperture_field(tel, gx, gy, *, wavelength_m, spherical=True, **path):
    """The complex aperture field ``a(r) open(x, y) exp(-j k dL)``.

    ``path`` goes to :func:`excess_path_m`; see :func:`open_aperture` for ``spherical``.
    """
    k = 2.0 * np.pi / wavelength_m
    amp = tel.optics.illumination_amplitude(np.hypot(gx, gy))
    amp = amp * open_aperture(tel, gx, gy, spherical=spherical)
    return amp * np.exp(-1j * k * excess_path_m(tel, gx, gy, **path))


def _feed_phase(tel, gx, gy, coefficients):
    """The feed's phase ``c2 theta^2 + c4 theta^4`` at each aperture point, rad."""
    c2, c4 = (float(c) for c in coefficients)
    sec = tel.optics.secondary
    f = tel.focal_length_m if sec is None else sec.effective_focal_length_m
    theta = 2.0 * np.arctan(np.hypot(gx, gy) / (2.0 * f))
    return c2 * theta**2 + c4 * theta**4


def far_field(field, x, y, u, v, *, wavelength_m):
    """``V(u, v) = sum A(x, y) exp(+j k (u x + v y)) dx dy`` by direct summation.

    Parameters
    ----------
    field : (n_y, n_x) complex ndarray
        The aperture field on the grid ``x`` by ``y``.
    x, y : (n_x,), (n_y,) ndarray, m
        The grid's axes (evenly spaced).
    u, v : (n_u,), (n_v,) ndarray
        Direction cosines.
    wavelength_m : float, m
        The wavelength.

    Returns
    -------
    (n_v, n_u) complex ndarray
    """
    k = 2.0 * np.pi / wavelength_m
    cell = (x[1] - x[0]) * (y[1] - y[0])
    eu = np.exp(1j * k * np.outer(u, x))
    ev = np.exp(1j * k * np.outer(v, y))
    return cell * (ev @ field @ eu.T)


def far_field_at(field, x, y, u, v, *, wavelength_m, chunk=4096):
    """:func:`far_field` at scattered directions ``(u[s], v[s])``, (M,) complex."""
    k = 2.0 * np.pi / wavelength_m
    cell = (x[1] - x[0]) * (y[1] - y[0])
    u, v = np.asarray(u, float).ravel(), np.asarray(v, float).ravel()
    out = np.empty(u.size, complex)
    for s in range(0, u.size, chunk):
        eu = np.exp(1j * k * np.outer(u[s : s + chunk], x))
        ev = np.exp(1j * k * np.outer(v[s : s + chunk], y))
        out[s : s + chunk] = cell * np.einsum("sy,sy->s", ev, eu @ field.T)
    return out


def near_field_refocus_m(tel, distance_m):
    """The axial feed (subreflector) move along +z that refocuses for a source at R, m.

    It cancels the ``r^2 / 2R`` of the spherical wave with the focus path's
    ``-d_z r^2 (1 / 2F^2 + 1 / 2F_eff^2)``.
    """
    f = tel.focal_length_m
    curvature = 1.0 / f**2
    if tel.optics.secondary is not None:
        curvature += 1.0 / tel.optics.secondary.effective_focal_length_m**2
    return 1.0 / (float(distance_m) * curvature)


@dataclass(frozen=True)
class SimulatedBeam:
    """A simulated map and its truth.

    Attributes
    ----------
    beam_map : dishsurf.holography.BeamMap or BeamSamples
        The raster, or the scattered samples with ``jitter_cells``.
    truth_x_m, truth_y_m : ndarray, m
        The inversion's aperture axes.
    truth_normal_m : (n_y, n_x) ndarray, m
        The true normal deviation there (NaN outside the reflecting aperture);
        from the surface alone (no focus, no pointing).
    pointing_uv : (2,) ndarray
        The true pointing offset.
    defocus_m, feed_xy_m
        The true focus offsets (without the near-field refocus).
    """

    beam_map: BeamMap
    truth_x_m: np.ndarray
    truth_y_m: np.ndarray
    truth_normal_m: np.ndarray
    pointing_uv: np.ndarray
    defocus_m: float
    feed_xy_m: np.ndarray


def _drift(drift_rad, t, total):
    if callable(drift_rad):
        return np.asarray(drift_rad(t), float)
    return float(drift_rad) * t / total


def simulate_beam_map(
    tel,
    *,
    frequency_hz,
    n=64,
    aperture_span=2.0,
    oversample=4,
    deviation=None,
    normal_m=None,
    defocus_m=0.0,
    feed_xy_m=(0.0, 0.0),
    pointing_uv=(0.0, 0.0),
    drift_rad=0.0,
    snr=None,
    rng=None,
    spherical=True,
    jitter_cells=0.0,
    source_distance_m=None,
    feed_phase_rad=None,
):
    """Simulate an ``n`` x ``n`` holography raster of a description.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description (optics, illumination, blockage).
    frequency_hz : float, Hz
        The observing frequency.
    n : int
        Map samples per axis (even).
    aperture_span : float
        The inversion's aperture period over the diameter (the map step is
        ``lambda / (aperture_span D)``), dimensionless, > 1.
    oversample : int
        The summation grid's step is the inversion's over this (>= 4).
    deviation, normal_m, defocus_m, feed_xy_m
        As :func:`excess_path_m`.
    pointing_uv : (2,) float
        Pointing offset (the map's peak), direction cosines.
    drift_rad : float or callable
        The reference phase drift: its total over the map (linear in time), or
        ``phi(t)`` of the time index.
    snr : float, optional
        Peak voltage over the RMS of the complex noise per sample (each component's
        sigma is that over sqrt 2); noise-free without it.
    rng : numpy.random.Generator, optional
        Needed with ``snr``.
    spherical : bool
        Spherical-wave leg shadows too.
    jitter_cells : float
        RMS offset of every sample from its raster point, along u and along v, in
        raster cells; > 0 gives scattered samples (``BeamSamples``), needs ``rng``.
    source_distance_m : float, m, optional
        A source at this distance (a spherical wave, the feed refocused for it);
        default at infinity.
    feed_phase_rad : (2,) float, rad, optional
        The feed's own phase pattern ``phi(theta) = c2 theta^2 + c4 theta^4`` (rad;
        ``theta`` the angle off the feed's axis, rad: ``2 atan(r / 2 F)``, with
        ``F`` the effective focal length behind a subreflector); it enters the
        aperture field as ``exp(-j phi)``, like a path ``phi / k``. Default none.

    Returns
    -------
    SimulatedBeam
    """
    require_on_axis(tel)
    if n < 8 or n % 2:
        raise InputError(f"map size must be even and >= 8, got {n}")
    if oversample < 4:
        raise InputError(
            f"oversample must be >= 4 (a finer grid than the inversion's), got {oversample}"
        )
    if not aperture_span > 1.0:
        raise InputError(
            f"aperture_span must exceed 1 (the dish inside the period), got {aperture_span}"
        )
    if (snr is not None or jitter_cells) and not isinstance(rng, np.random.Generator):
        raise InputError("snr and jitter_cells need rng, a numpy.random.Generator")
    if not (np.isfinite(jitter_cells) and jitter_cells >= 0):
        raise InputError(f"jitter_cells must be >= 0 raster cells, got {jitter_cells!r}")
    if source_distance_m is not None and not source_distance_m > 0:
        raise InputError(f"source_distance_m must be > 0 m, got {source_distance_m!r}")
    lam = C_M_PER_S / frequency_hz
    d = tel.optics.diameter_m
    du = lam / (aperture_span * d)
    uv = (np.arange(n) - n // 2) * du
    step = aperture_span * d / n / oversample
    m = int(np.ceil(d / 2.0 / step))
    xf = (np.arange(-m, m) + 0.5) * step  # cell centres, not on the inversion's grid
    gx, gy = np.meshgrid(xf, xf)
    path = {"deviation": deviation, "normal_m": normal_m, "defocus_m": defocus_m}
    path["feed_xy_m"] = feed_xy_m
    field = aperture_field(tel, gx, gy, wavelength_m=lam, spherical=spherical, **path)
    if source_distance_m is not None:
        field = field * _spherical_wave(tel, gx, gy, lam, float(source_distance_m))
    if feed_phase_rad is not None:
        field = field * np.exp(-1j * _feed_phase(tel, gx, gy, feed_phase_rad))
    pu, pv = (float(v) for v in pointing_uv)
    if jitter_cells:
        su, sv = np.meshgrid(uv, uv)
        # Clipped to within 0.9 cells beyond the raster's edge, where a scan turns
        # round (and where the inversion accepts samples).
        lo, hi = uv[0] - 0.9 * du, uv[-1] + 0.9 * du
        su = np.clip(su + jitter_cells * du * rng.standard_normal(su.shape), lo, hi)
        sv = np.clip(sv + jitter_cells * du * rng.standard_normal(sv.shape), lo, hi)
        values = far_field_at(field, xf, xf, su - pu, sv - pv, wavelength_m=lam).reshape(n, n)
    else:
        values = far_field(field, xf, xf, uv - pu, uv - pv, wavelength_m=lam)
    bore = far_field(field, xf, xf, np.array([-pu]), np.array([-pv]), wavelength_m=lam)[0, 0]
    total = float(n * n)
    t = np.arange(n * n, dtype=float).reshape(n, n)
    tb = np.arange(n + 1) * n - 0.5  # before each row and after the last
    values = values * np.exp(1j * _drift(drift_rad, t, total))
    boresight = bore * np.exp(1j * _drift(drift_rad, tb, total))
    if snr is not None:
        sigma = np.abs(values).max() / snr / np.sqrt(2.0)
        values = values + sigma * (
            rng.standard_normal(values.shape) + 1j * rng.standard_normal(values.shape)
        )
        boresight = boresight + sigma * (
            rng.standard_normal(tb.shape) + 1j * rng.standard_normal(tb.shape)
        )
    if jitter_cells:
        beam = BeamSamples(su.ravel(), sv.ravel(), values.ravel(), uv, uv, frequency_hz,
                           boresight=boresight, boresight_time=tb, snr=snr,
                           source_distance_m=source_distance_m)  # fmt: skip
    else:
        beam = BeamMap(values, uv, uv, frequency_hz, boresight, tb, snr=snr,
                       source_distance_m=source_distance_m)  # fmt: skip
    xa = (np.arange(n) - n // 2) * (lam / (n * du))
    ax, ay = np.meshgrid(xa, xa)
    truth = _true_normal(tel, ax, ay, deviation, normal_m)
    truth = np.where(open_aperture(tel, ax, ay, spherical=spherical), truth, np.nan)
    return SimulatedBeam(
        beam, xa, xa, truth, np.array([pu, pv]), float(defocus_m), np.asarray(feed_xy_m, float)
    )


def _spherical_wave(tel, gx, gy, lam, distance_m):
    """The factor of a source at ``distance_m`` with the feed refocused for it."""
    r2 = gx**2 + gy**2
    extra = np.sqrt(distance_m**2 + r2) - distance_m
    refocus = excess_path_m(tel, gx, gy, defocus_m=near_field_refocus_m(tel, distance_m))
    return np.exp(-2j * np.pi / lam * (extra + refocus))


def _true_normal(tel, gx, gy, deviation, normal_m):
    """The normal deviation of the surface (toward the focus > 0), m."""
    f = tel.focal_length_m
    out = np.zeros(gx.shape)
    n = _unit(np.stack([-gx / (2 * f), -gy / (2 * f), np.ones_like(gx)], axis=-1))
    if deviation is not None:
        p = _surface(tel, gx, gy)
        d = np.asarray(deviation.displacement(p.reshape(-1, 3)), float).reshape(p.shape)
        out += np.einsum("...i,...i", d, n)
    if normal_m is not None:
        out += normal_m(gx, gy) if callable(normal_m) else np.asarray(normal_m, float)
    return out
