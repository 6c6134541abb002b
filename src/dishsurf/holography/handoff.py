"""A holography surface map to actuator strokes, and to the cameras' reference map.

The inversion's normal map (piston, pointing and focus already removed as phase
terms, :func:`~dishsurf.holography.inversion.invert`) is sampled bilinearly at the
panel samples the hub-camera pipeline uses
(:func:`dishsurf.pipeline.panel_sample_points`), with its predicted sigma, and
handed to :func:`~dishsurf.actuators.correction.correct_surface`: the same best-fit
paraboloid of the design focal length, the same stroke solve. Samples whose four
neighbouring pixels are not all inside the inversion's mask are left out (the
actuators with none near are flagged ``uncovered``).

What the two stages remove is reported apart, in the keys of ``dishsurf measure
--json``:

* ``beam_feed_in_place_xel_el_arcsec``: the beam's offset from the map centre with
  the feed where it was (the cameras' key of the same name), measured by the map
  (its ``(u, v)`` pointing through :func:`~dishsurf.holography.beammap.sky_offset_uv`'s
  inverse);
* ``feed_correction_mm``: where to move the feed (or subreflector), dish frame:
  minus the feed offset the map's focus terms found, plus the focus move of the
  surface's best-fit paraboloid;
* ``piston_mm``: the best-fit paraboloid's axial translation ``tz`` (the map's own
  phase piston is the reference receiver's and says nothing of the surface);
* ``surface_best_fit``: the paraboloid stage's summary
  (:meth:`~dishsurf.actuators.correction.SurfaceCorrection.summary`).

The stroke table's ``deviation_mm`` is the deviation the strokes cancel at every
actuator: written with ``elevation_deg``, ``time_utc``, ``source`` and
``frequency_ghz`` it is a reference map for ``dishsurf measure --reference-map``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from dishsurf.errors import InputError

__all__ = ["HoloCorrection", "correct_from_map", "correct_normal_map", "sample_map"]

_ARCSEC = np.pi / 180 / 3600


def sample_map(res, xy_m):
    """Bilinear samples of a result's normal map and predicted sigma.

    Parameters
    ----------
    res : HoloResult
        The inversion's result.
    xy_m : (N, 2) array_like, m
        Points in the dish frame.

    Returns
    -------
    normal_m, sigma_m : (N,) ndarray, m
        NaN where a neighbouring pixel lies outside the mask.
    """
    xy = np.asarray(xy_m, float)
    pts = np.column_stack([xy[:, 1], xy[:, 0]])
    out = []
    sigma = res.sigma_normal_m
    if sigma is None:
        sigma = np.full_like(res.normal_m, np.nan)
    for grid in (res.normal_m, sigma):
        f = RegularGridInterpolator(
            (res.y_m, res.x_m), grid, method="linear", bounds_error=False, fill_value=np.nan
        )
        out.append(f(pts))
    return out[0], out[1]


@dataclass(frozen=True)
class HoloCorrection:
    """The strokes from a holography map and the terms removed on the way.

    Attributes
    ----------
    correction : dishsurf.actuators.correction.SurfaceCorrection
        The paraboloid and stroke stage.
    pointing_rad : (2,) ndarray
        ``(xel, el)`` of the beam from the map, rad.
    feed_correction_m : (3,) ndarray
        Where to move the feed, dish frame, m (both stages).
    n_samples : int
        Panel samples inside the map's mask.
    """

    correction: object
    pointing_rad: np.ndarray
    feed_correction_m: np.ndarray
    n_samples: int

    def summary(self):
        """The JSON keys of ``dishsurf measure --json`` this stage can give."""
        c = self.correction
        acts = c.actuator_deviation_m
        return {
            "beam_feed_in_place_xel_el_arcsec": [float(v / _ARCSEC) for v in self.pointing_rad],
            "feed_correction_mm": [float(v) * 1e3 for v in self.feed_correction_m],
            "piston_mm": c.removed["tz"] * 1e3,
            "focal_length_m": c.focal_length_m,
            "rms_normal_actuators_mm": float(np.sqrt(np.mean(acts**2)) * 1e3),
            "residual_half_path_rms_mm": c.residual_half_path_rms_m * 1e3,
            "efficiency_after": c.efficiency_after,
            "n_panel_samples": self.n_samples,
            "surface_best_fit": c.summary(),
        }


def correct_from_map(tel, res, *, samples_per_side=2):
    """Strokes, pointing and feed correction from a holography result.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the map was inverted with.
    res : HoloResult
        From :func:`~dishsurf.holography.inversion.invert`.
    samples_per_side : int
        Panel samples per side (``samples_per_side**2`` per panel), as
        :func:`dishsurf.pipeline.measure_epoch` takes it.

    Returns
    -------
    HoloCorrection

    Raises
    ------
    InputError
        Too few panel samples inside the map's mask.
    """
    corr, n_samples = correct_normal_map(tel, res, samples_per_side=samples_per_side)
    r = res.removed
    s = 1.0 if tel.frame.x_axis_raises_elevation else -1.0
    # sky_offset_uv inverted: u = s sin(xel), v = -s sin(el).
    pointing = np.array([np.arcsin(s * r["pointing_u"]), np.arcsin(-s * r["pointing_v"])])
    feed_offset = np.array([r["feed_x_m"], r["feed_y_m"], r["defocus_m"]])
    return HoloCorrection(
        correction=corr,
        pointing_rad=pointing,
        feed_correction_m=corr.feed_correction_m - feed_offset,
        n_samples=n_samples,
    )


def correct_normal_map(tel, res, *, samples_per_side=2):
    """The paraboloid and stroke stage for any normal map on a regular grid.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the map belongs to.
    res : object
        With ``x_m``, ``y_m`` (axes, m), ``normal_m`` (NaN outside its mask) and
        ``sigma_normal_m`` (or None): a :class:`HoloResult`, an OOF or a Misell answer.
    samples_per_side : int
        Panel samples per side, as :func:`dishsurf.pipeline.measure_epoch` takes it.

    Returns
    -------
    correction : dishsurf.actuators.correction.SurfaceCorrection
    n_samples : int
        Panel samples inside the map's mask.

    Raises
    ------
    InputError
        Too few panel samples inside the map's mask.
    """
    from dishsurf.actuators.correction import correct_surface
    from dishsurf.pipeline import panel_sample_points

    f = tel.focal_length_m
    xy = panel_sample_points(tel.layout, per_side=samples_per_side)
    normal, sigma = sample_map(res, xy)
    keep = np.isfinite(normal)
    if keep.sum() < 10:
        raise InputError(
            f"only {int(keep.sum())} panel samples fall inside the map's mask, expected a map "
            f"that covers the panels"
        )
    xy = xy[keep]
    xyz = np.column_stack([xy, (xy[:, 0] ** 2 + xy[:, 1] ** 2) / (4.0 * f)])
    sig = sigma[keep]
    known = bool(np.all(np.isfinite(sig)) and np.all(sig > 0))
    corr = correct_surface(tel, xyz, normal[keep], sigma_m=sig if known else None)
    return corr, int(keep.sum())
