"""Depth of field: the blur circle of a target the lens is not focused on.

A thin lens of focal length ``f`` and aperture diameter ``A = f / N`` (f-number
``N``) focused at distance ``s`` images a point at distance ``d`` as a uniform disc,
the circle of confusion, of diameter on the sensor

    c = A * |d - s| / d * f / (s - f).

Distances are along the optical axis (the camera-frame depth). The renderer blurs
each target's image with this disc (then the optics' Gaussian PSF), and the
measurement sizes its windows to hold it. A camera without an f-number or focus
distance is sharp at every distance (``c = 0``), as before these fields existed.

Examples
--------
A drift reference 4 m from a 90 mm lens at f/8 focused at 40 m, 3.2 um pixels:

>>> round(float(blur_diameter_m(4.0, focal_length_m=0.09, f_number=8.0,
...                             focus_distance_m=40.0)) / 3.2e-6, 1)
71.4
"""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError
from dishsurf.validate import positive_float

__all__ = ["blur_diameter_m", "blur_diameter_px"]


def blur_diameter_m(depth_m, *, focal_length_m, f_number, focus_distance_m):
    """Diameter of the circle of confusion on the sensor, m.

    Parameters
    ----------
    depth_m : float or array_like
        Distance of the object along the optical axis, m (> 0).
    focal_length_m : float
        Lens focal length, m.
    f_number : float or None
        Lens f-number ``N`` (aperture diameter ``f / N``); None: sharp everywhere.
    focus_distance_m : float or None
        Distance the lens is focused at, m, beyond the focal length; None: sharp.

    Returns
    -------
    ndarray
        ``c``, m; 0 where no f-number or focus is given; NaN for a depth <= 0.

    Raises
    ------
    InputError
        A non-positive f-number, focal length or focus distance, or a focus inside
        the focal length.
    """
    d = np.asarray(depth_m, dtype=float)
    if f_number is None or focus_distance_m is None:
        return np.zeros_like(d)
    f = positive_float(focal_length_m, "focal_length_m")
    n = positive_float(f_number, "f_number")
    s = positive_float(focus_distance_m, "focus_distance_m")
    if not s > f:
        raise InputError(
            f"focus_distance_m = {s!r}: expected a distance beyond the focal length ({f} m)"
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        c = (f / n) * np.abs(d - s) / d * f / (s - f)
    return np.where(d > 0, c, np.nan)


def blur_diameter_px(camera, spec, points_m):
    """Circle of confusion of world points in one camera, px.

    Parameters
    ----------
    camera : dishsurf.camera.model.Camera
        The camera (its depth axis, focal length and pixel size).
    spec : object with ``f_number`` and ``focus_distance_m``
        E.g. a :class:`~dishsurf.telescope.CameraSpec`; None: sharp.
    points_m : (N, 3) array_like
        World points, m.

    Returns
    -------
    (N,) ndarray
        px; 0 for a sharp camera.
    """
    depth = camera.depth_m(points_m)
    f_number = getattr(spec, "f_number", None)
    focus = getattr(spec, "focus_distance_m", None)
    intr = camera.intrinsics
    c = blur_diameter_m(
        depth, focal_length_m=intr.focal_length_m, f_number=f_number, focus_distance_m=focus
    )
    return c / intr.pixel_size_m
