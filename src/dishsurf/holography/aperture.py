"""The aperture plane of the inversion: its grid and the description's blockage.

The FFT of an ``n``-sample map with step ``du`` gives the aperture field at
``x_m = (m - n // 2) lambda / (n du)``: a period of ``lambda / du`` (the map's
sampling sets how much of the plane is seen) and a step of ``lambda / (n du)`` (the
map's extent sets the resolution).
"""

from __future__ import annotations

import numpy as np

from dishsurf.errors import InputError

__all__ = [
    "aperture_axes",
    "aperture_mask",
    "defocus_axial",
    "open_aperture",
    "require_on_axis",
]


def require_on_axis(tel):
    """Refuse a description whose aperture is off the parent's axis, in one line.

    The aperture grid is centred on the parent's axis, and the terms (focus, lateral
    feed), the illumination and the normal-to-path factor ``sqrt(1 + r^2 / 4F^2)``
    are those of an aperture about that axis; an off-axis section needs them about
    its own centre, which is not modelled.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.

    Raises
    ------
    InputError
        ``tel.off_axis``.
    """
    if getattr(tel, "off_axis", False):
        cx, cy = (float(v) for v in tel.aperture_centre_m)
        raise InputError(
            f"{tel.name}: holography needs an aperture centred on the parent's axis, this "
            f"one is centred at ({cx:g}, {cy:g}) m ([aperture] centre_m; off-axis "
            "holography is not modelled)"
        )


def aperture_axes(n, du, wavelength_m):
    """Aperture coordinates of an ``n``-sample map axis of step ``du``.

    Parameters
    ----------
    n : int
        Samples along the axis.
    du : float
        The map's step (direction cosine).
    wavelength_m : float, m
        The wavelength.

    Returns
    -------
    (n,) ndarray, m
        ``(m - n // 2) * lambda / (n du)``.

    Examples
    --------
    >>> aperture_axes(4, 0.01, 0.01).tolist()
    [-0.5, -0.25, 0.0, 0.25]
    """
    if not (n >= 2 and du > 0 and wavelength_m > 0):
        raise InputError(f"need n >= 2, du > 0 and a wavelength > 0, got {n}, {du}, {wavelength_m}")
    return (np.arange(n) - n // 2) * (wavelength_m / (n * du))


def defocus_axial(tel, r):
    """Path per metre of axial feed (or subreflector) move along +z, at aperture radius r.

    ``(1 - a^2) / (1 + a^2) + (1 - b^2) / (1 + b^2)`` with ``a = r / 2F`` and
    ``b = r / 2F_eff`` (the second term only with a subreflector): the move's projection
    on the rays in and out of the mirror that moved.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its focal length and subreflector.
    r : ndarray, m
        Aperture radii.

    Returns
    -------
    ndarray of r's shape, dimensionless
    """
    a2 = (np.asarray(r, float) / (2.0 * tel.focal_length_m)) ** 2
    axial = (1.0 - a2) / (1.0 + a2)
    sec = tel.optics.secondary
    if sec is not None:
        b2 = (np.asarray(r, float) / (2.0 * sec.effective_focal_length_m)) ** 2
        axial = axial + (1.0 - b2) / (1.0 + b2)
    return axial


def aperture_mask(optics, x, y, *, margin_m=0.0):
    """True on the reflecting, unblocked aperture (plane-wave blockage).

    Outside: beyond the rim, inside the hub when it blocks (``optics.hub``), inside
    the subreflector's rim, on the feed legs' strips. ``margin_m`` widens every
    blocked edge (by a resolution element, say, so that the smoothed edge is left out).

    Parameters
    ----------
    optics : dishsurf.telescope.Optics
        The description's optics.
    x, y : (n_x,), (n_y,) array_like, m
        The grid's axes.
    margin_m : float, m
        Widening of every blocked edge.

    Returns
    -------
    (n_y, n_x) bool ndarray
    """
    gx, gy = np.meshgrid(np.asarray(x, float), np.asarray(y, float))
    r = np.hypot(gx, gy)
    m = float(margin_m)
    open_ = r <= optics.diameter_m / 2.0 - m
    inner = optics.hub_radius_m if optics.hub == "blocks" else 0.0
    if optics.secondary is not None:
        inner = max(inner, optics.secondary.radius_m)
    if inner > 0:
        open_ &= r >= inner + m
    if optics.feed_legs.count:
        widened = optics.feed_legs.width_m / 2.0 + m
        for az in np.radians(optics.feed_legs.azimuth_deg):
            across = -gx * np.sin(az) + gy * np.cos(az)
            along = gx * np.cos(az) + gy * np.sin(az)
            foot = optics.feed_legs.foot_radius_m or optics.diameter_m / 2.0
            open_ &= ~((np.abs(across) <= widened) & (along >= -m) & (along <= foot + m))
    return open_


def _surface(tel, gx, gy):
    f = tel.focal_length_m
    return np.stack([gx, gy, (gx**2 + gy**2) / (4.0 * f)], axis=-1)


def _segment_distance(p0, p1, q0, q1):
    """Closest distance between segments ``p0 p1`` (..., 3) and ``q0 q1`` (3,).

    Ericson, Real-Time Collision Detection (2005), s5.1.9, vectorised over ``p``.
    """
    d1, d2 = p1 - p0, q1 - q0
    r = p0 - q0
    a = np.einsum("...i,...i", d1, d1)
    e = float(d2 @ d2)
    f = r @ d2
    c = np.einsum("...i,...i", d1, r)
    b = d1 @ d2
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-12 * a * e, np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    gap = p0 + d1 * s[..., None] - (q0 + d2 * t[..., None])
    return np.sqrt(np.einsum("...i,...i", gap, gap))


def open_aperture(tel, gx, gy, *, spherical=True):
    """True where the aperture reflects a plane wave from the axis into the focus.

    Blocked: beyond the rim; the hub when ``optics.hub = "blocks"``; the
    subreflector's rim; every feed leg (a cylinder of ``width_m`` from its foot on the
    surface to the apex on the axis) that the ray meets on its way down (the
    plane-wave shadow) or, with ``spherical``, on its way from the surface toward the
    focus (the spherical-wave shadow; followed until it passes within the central
    blockage, or two leg widths, of the axis, where the legs meet).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        Its optics.
    gx, gy : ndarray, m
        Aperture points (one shape).
    spherical : bool
        Also the spherical-wave shadows.

    Returns
    -------
    bool ndarray of the points' shape
    """
    o = tel.optics
    f = tel.focal_length_m
    r = np.hypot(gx, gy)
    ok = r <= o.diameter_m / 2.0
    central = o.secondary.radius_m if o.secondary is not None else 0.0
    if o.hub == "blocks":
        central = max(central, o.hub_radius_m)
    ok &= r >= central
    legs = o.feed_legs
    if not legs.count:
        return ok
    apex = f if legs.apex_height_m is None else legs.apex_height_m
    foot_r = o.diameter_m / 2.0 if legs.foot_radius_m is None else legs.foot_radius_m
    p = _surface(tel, gx, gy)
    top = p.copy()
    top[..., 2] = apex + o.diameter_m  # the ray comes from far above the apex
    stop = max(central, 2.0 * legs.width_m)
    frac = np.clip(1.0 - stop / np.maximum(r, 1e-12), 0.0, 1.0)[..., None]
    toward_focus = p + frac * (np.array([0.0, 0.0, f]) - p)
    for az in np.radians(legs.azimuth_deg):
        foot = np.array([foot_r * np.cos(az), foot_r * np.sin(az), foot_r**2 / (4.0 * f)])
        tip = np.array([0.0, 0.0, apex])
        hit = _segment_distance(p, top, foot, tip) < legs.width_m / 2.0
        if spherical:
            hit |= _segment_distance(p, toward_focus, foot, tip) < legs.width_m / 2.0
        ok &= ~hit
    return ok
