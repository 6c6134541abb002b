"""The fit schema: a :class:`~dishsurf.surface.fit.SurfaceFit` as plain JSON data.

Every key carries its unit in its name (``_m``, ``_rad``, ``_mm``, ``_per_m``);
counts and flags have none. Later stages (``dishsurf measure``) write the same schema.
No output holds NaN or Infinity, which are not JSON: a number that is not finite (an
undetermined sigma) is ``null``, and :func:`~dishsurf.io.strict_json.json_text`
refuses anything else.
"""

from __future__ import annotations

import numpy as np

from dishsurf.io.strict_json import finite_or_none, json_text
from dishsurf.surface.metrics import DEFAULT_WAVELENGTHS_M, efficiency_table, shortest_wavelength

__all__ = ["PARAMETER_UNITS", "fit_json_text", "fit_summary"]

# Units of each method's own parameters, appended to their names in the JSON.
PARAMETER_UNITS = {
    "rotation_x": "rad",
    "rotation_y": "rad",
    "vertex_x": "m",
    "vertex_y": "m",
    "vertex_z": "m",
    "focal_length": "m",
    "b1": "m",
    "b2": "m",
    "b3": "m",
    "c": "m2",
    "c0": "m",
    "c1": "m_per_m",
    "c2": "m_per_m",
    "c3": "per_m",
    "c4": "per_m",
    "c5": "per_m",
}


def fit_summary(fit, *, wavelengths_m=DEFAULT_WAVELENGTHS_M, n_dropped_nonfinite=0):
    """The JSON object of one fit.

    Parameters
    ----------
    fit : SurfaceFit
        The fit to report.
    wavelengths_m : sequence of float
        Wavelengths of the efficiency table.
    n_dropped_nonfinite : int
        Points the reader dropped for NaN/inf coordinates, reported as such.

    Returns
    -------
    dict
        JSON-serialisable, all the way down; non-finite numbers become ``None``, and so
        does every sigma of an undetermined fit (``determined`` false), whose
        uncertainties mean nothing.
    """

    def sigma(value):
        # NaN of the same shape, so that the schema keeps its lists: null in JSON.
        return value if fit.determined else np.full(np.shape(value), np.nan)

    params = {
        f"{name}_{PARAMETER_UNITS[name]}": {"value": float(v), "sigma": sigma(float(s))}
        for name, v, s in zip(fit.param_names, fit.params, fit.param_sigmas, strict=True)
    }
    out = {
        "method": fit.method,
        "focal_length_m": fit.focal_length_m,
        "focal_length_sigma_m": sigma(fit.focal_length_sigma_m),
        "vertex_m": fit.vertex_m,
        "vertex_sigma_m": sigma(fit.vertex_sigma_m),
        "axis": fit.axis,
        "focus_m": fit.focus_m,
        "rotation_x_rad": fit.rotation_x_rad,
        "rotation_x_sigma_rad": sigma(fit.rotation_sigma_rad[0]),
        "rotation_y_rad": fit.rotation_y_rad,
        "rotation_y_sigma_rad": sigma(fit.rotation_sigma_rad[1]),
        "translation_m": fit.translation_m,
        "rms_normal_m": fit.rms_normal_m,
        "rms_axial_m": fit.rms_axial_m,
        "rms_half_path_m": fit.rms_half_path_m,
        "peak_to_valley_normal_m": float(np.ptp(fit.residuals_m[fit.inliers])),
        "efficiency": efficiency_table(fit.rms_half_path_m, wavelengths_m),
        "shortest_wavelength_50pct_mm": shortest_wavelength(fit.rms_half_path_m) * 1e3,
        "n_points": fit.n_points,
        "n_rejected": fit.n_rejected,
        "n_dropped_nonfinite": int(n_dropped_nonfinite),
        "converged": fit.converged,
        "determined": fit.determined,
        "iterations": fit.iterations,
        "condition_number": fit.condition_number,
        "parameters": params,
        **{k: v for k, v in fit.extra.items()},
    }
    return finite_or_none(out)


def fit_json_text(fit, **kwargs):
    """The fit's JSON object (:func:`fit_summary`) as strict JSON text, one line."""
    return json_text(fit_summary(fit, **kwargs))
