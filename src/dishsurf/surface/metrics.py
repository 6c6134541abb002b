"""Surface-error metrics: RMS, peak-to-valley, Ruze efficiency.

Ruze's law gives the aperture efficiency lost to random surface errors,

.. math:: \\eta(\\lambda) = \\exp\\left[-\\left(\\frac{4 \\pi \\sigma}{\\lambda}\\right)^2\\right],

with ``sigma`` the RMS *half-path* error (the normal deviation times the cosine of
the angle between normal and axis; :mod:`dishsurf.geometry.paraboloid`). With a
tapered illumination, ``sigma`` is the illumination-weighted RMS.
"""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError

__all__ = [
    "DEFAULT_WAVELENGTHS_M",
    "area_weights",
    "efficiency_table",
    "illumination_weights",
    "peak_to_valley",
    "rms",
    "ruze_efficiency",
    "shortest_wavelength",
]

# Bands engineers quote a surface at: 3 mm (W), 7 mm (Q), 1.3 cm (K), 3.6 cm (X).
DEFAULT_WAVELENGTHS_M = (3e-3, 7e-3, 13e-3, 36e-3)


def _finite_1d(values, name):
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or v.size == 0:
        raise InputError(f"{name} must be a non-empty 1-D array, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise InputError(f"{name} contains NaN or inf")
    return v


def rms(values, *, weights=None):
    """Root mean square, optionally weighted (by area or illumination).

    Parameters
    ----------
    values : (N,) array_like
        Deviations (any unit; the result has the same).
    weights : (N,) array_like, optional
        Non-negative, not all zero.

    Examples
    --------
    >>> float(rms([3.0, -3.0]))
    3.0
    """
    v = _finite_1d(values, "values")
    if weights is None:
        return float(np.sqrt(np.mean(v * v)))
    w = _finite_1d(weights, "weights")
    if w.shape != v.shape or (w < 0).any() or w.sum() <= 0:
        raise InputError("weights must match the values, be >= 0 and not all zero")
    return float(np.sqrt(np.average(v * v, weights=w)))


def peak_to_valley(values):
    """Largest minus smallest value."""
    v = _finite_1d(values, "values")
    return float(v.max() - v.min())


def ruze_efficiency(half_path_rms_m, wavelength_m):
    """Ruze efficiency ``exp(-(4 pi sigma / lambda)^2)``.

    Parameters
    ----------
    half_path_rms_m : float
        RMS half-path surface error, m.
    wavelength_m : float or array_like
        Wavelength(s), m.

    Examples
    --------
    >>> round(float(ruze_efficiency(0.2e-3, 3e-3)), 4)
    0.4957
    """
    lam = np.asarray(wavelength_m, dtype=float)
    if not (np.isfinite(half_path_rms_m) and half_path_rms_m >= 0):
        raise InputError(f"RMS error must be a finite number >= 0, got {half_path_rms_m}")
    if (lam <= 0).any() or not np.isfinite(lam).all():
        raise InputError("wavelengths must be positive")
    return np.exp(-((4.0 * np.pi * half_path_rms_m / lam) ** 2))


def shortest_wavelength(half_path_rms_m, *, efficiency=0.5):
    """Shortest wavelength at which the Ruze efficiency is still ``efficiency``.

    ``lambda = 4 pi sigma / sqrt(-ln eta)``: for 50 %, about 15.1 sigma.

    Examples
    --------
    >>> round(shortest_wavelength(0.2e-3) * 1e3, 3)
    3.019
    """
    if not 0 < efficiency < 1:
        raise InputError(f"efficiency must be between 0 and 1, got {efficiency}")
    return float(4.0 * np.pi * half_path_rms_m / np.sqrt(-np.log(efficiency)))


def efficiency_table(half_path_rms_m, wavelengths_m=DEFAULT_WAVELENGTHS_M):
    """Ruze efficiencies as the one output object of the project.

    Returns
    -------
    dict
        ``{"wavelength_mm": [...], "efficiency": [...]}``.
    """
    lam = np.atleast_1d(np.asarray(wavelengths_m, dtype=float))
    eta = np.atleast_1d(ruze_efficiency(half_path_rms_m, lam))
    return {"wavelength_mm": [float(v) for v in lam * 1e3], "efficiency": [float(v) for v in eta]}


def illumination_weights(radius_m, *, diameter_m, edge_taper_db=10.0, power=2.0):
    """Amplitude weights of a parabolic-on-pedestal feed illumination.

    ``w = C + (1 - C) (1 - (2 r / D)^2)^p`` with ``C = 10^(-taper / 20)`` the edge
    amplitude. Ruze's law with a taper uses the amplitude-weighted RMS.

    Parameters
    ----------
    radius_m : (N,) array_like
        Aperture radius of each point, m.
    diameter_m : float
        Aperture diameter, m.
    edge_taper_db : float
        Power taper at the rim, dB (>= 0).
    power : float
        Exponent of the parabolic part (2 is the usual "parabolic squared").
    """
    r = np.asarray(radius_m, dtype=float)
    if not diameter_m > 0 or edge_taper_db < 0:
        raise InputError("diameter must be > 0 and edge taper >= 0 dB")
    edge = 10.0 ** (-edge_taper_db / 20.0)
    u = np.clip(1.0 - (2.0 * r / diameter_m) ** 2, 0.0, None)
    return edge + (1.0 - edge) * u**power


def area_weights(xy_m, *, cell_m=None):
    """Weights that make an uneven sampling count each area once.

    Each point gets ``1 / (points in its cell)`` on a square grid over the aperture,
    so a densely measured region does not dominate the RMS.

    Parameters
    ----------
    xy_m : (N, 2) array_like
        Aperture coordinates, m.
    cell_m : float, optional
        Cell size; by default the side of the aperture's bounding box over
        ``sqrt(N) / 2``, about four points per cell for even sampling.
    """
    xy = np.asarray(xy_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) == 0:
        raise InputError(f"xy must be an (N, 2) array, got shape {xy.shape}")
    lo = xy.min(axis=0)
    if cell_m is None:
        cell_m = max(float(np.ptp(xy, axis=0).max()), 1e-12) / max(np.sqrt(len(xy)) / 2, 1.0)
    cells = np.floor((xy - lo) / cell_m).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    return 1.0 / counts[inverse.ravel()]
