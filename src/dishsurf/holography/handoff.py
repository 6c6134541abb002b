"""A holography surface map to actuator strokes, and to the cameras' reference map.

The inversion's normal map (piston, pointing and focus already removed as phase
terms, :func:`~dishsurf.holography.inversion.invert`) is sampled bilinearly at the
panel samples the hub-camera pipeline uses
(:func:`dishsurf.pipeline.panel_sample_points`), with its predicted sigma, and
handed to :func:`~dishsurf.actuators.correction.correct_surface`: the same best-fit
paraboloid of the design focal length, the same stroke solve. Samples whose four
neighbouring pixels are not all inside the inversion's mask are left out (the
actuators with none near are flagged ``uncovered``). The actuators' sigma (the stroke
table's ``sigma_mm``) is :func:`actuator_noise`'s, unsmoothed, from
:data:`NOISE_DRAWS` maps of the predicted pixel noise (seed :data:`NOISE_SEED`): the
stroke stage's own propagation takes the samples as independent with an
interpolated sigma, where a bilinear sample's variance is ``sum w^2 sigma^2`` and
neighbouring samples share pixels, and overstated the sigma by 1.4x (64 x 64 maps)
to 1.9x (48 x 48). An exact analytic propagation needs the stroke estimator's dense
inverse with the samples' covariance inside it, which the stroke stage does not take;
the draws use it as it is.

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

For a comparison with the hub cameras at their actuators,
:func:`actuator_noise` carries the map's predicted per-pixel sigma to the actuators
(bilinear sampling and the panel model correlate the pixels' independent errors,
which the stroke stage's propagation takes as independent samples), and
:func:`term_shapes` gives the normal deviation of each term the inversion removed,
so that another measurement can lose the same terms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RegularGridInterpolator

from dishsurf.errors import InputError

__all__ = [
    "NOISE_DRAWS",
    "NOISE_SEED",
    "HoloCorrection",
    "actuator_noise",
    "correct_from_map",
    "correct_normal_map",
    "sample_map",
    "term_shapes",
]

_ARCSEC = np.pi / 180 / 3600

#: Noise maps :func:`correct_from_map` draws for the actuators' sigma, unsmoothed:
#: each actuator's sigma scatters by ``1 / sqrt(2 * 50)``, 10 %, about its truth
#: (the pooled sigma over a dish's actuators by much less).
NOISE_DRAWS = 50
#: Their seed: the same map gives the same stroke table.
NOISE_SEED = 0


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


def correct_from_map(
    tel, res, *, samples_per_side=2, noise_draws=NOISE_DRAWS, noise_seed=NOISE_SEED
):
    """Strokes, pointing and feed correction from a holography result.

    With the map's predicted sigma, the actuators' sigma (the stroke table's
    ``sigma_mm``) is :func:`actuator_noise`'s: ``noise_draws`` maps of the predicted
    pixel noise, seeded by ``noise_seed`` so that one map always gives one table.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the map was inverted with.
    res : HoloResult
        From :func:`~dishsurf.holography.inversion.invert`.
    samples_per_side : int
        Panel samples per side (``samples_per_side**2`` per panel), as
        :func:`dishsurf.pipeline.measure_epoch` takes it.
    noise_draws : int
        Noise maps drawn for the actuators' sigma, default :data:`NOISE_DRAWS`.
    noise_seed : int
        Seed of those draws, default :data:`NOISE_SEED`.

    Returns
    -------
    HoloCorrection

    Raises
    ------
    InputError
        Too few panel samples inside the map's mask.
    """
    sigma = None
    if res.sigma_normal_m is not None and np.any(np.isfinite(res.sigma_normal_m)):
        rng = np.random.default_rng(noise_seed)
        sigma = actuator_noise(
            tel, res, rng=rng, draws=noise_draws, samples_per_side=samples_per_side, smooth=False
        )
    corr, n_samples = correct_normal_map(
        tel, res, samples_per_side=samples_per_side, actuator_sigma_m=sigma
    )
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


def correct_normal_map(tel, res, *, samples_per_side=2, actuator_sigma_m=None):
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
    actuator_sigma_m : (A,) array_like, m, optional
        The deviation's 1-sigma at the actuators when the caller has it (from
        :func:`actuator_noise`): the samples' sigmas then only weight the fit, and
        the stroke stage's propagation (seconds for thousands of actuators, and
        blind to the samples' correlation) is skipped.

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
    if actuator_sigma_m is not None:
        corr = correct_surface(
            tel,
            xyz,
            normal[keep],
            weights=sig**-2.0 if known else None,
            actuator_sigma_m=actuator_sigma_m,
        )
    else:
        corr = correct_surface(tel, xyz, normal[keep], sigma_m=sig if known else None)
    return corr, int(keep.sum())


def actuator_noise(tel, res, *, rng, draws=40, samples_per_side=2, smooth=True):
    """The map's predicted noise at the actuators, propagated by drawing it.

    Each draw is a map of independent Gaussian pixel errors of the predicted sigma
    (``res.sigma_normal_m``: the FFT of white noise in the beam map is white in the
    aperture plane, so the pixels' errors are independent), taken through the same
    bilinear sampling, best fit (weighted by the sampled sigma) and stroke solve as
    :func:`correct_normal_map`. The sampling and the panel model correlate the
    pixels' errors (neighbouring samples share pixels; an actuator's deviation
    averages several samples), which this holds and an independent-sample
    propagation does not. The per-actuator variance of ``draws`` draws is smoothed
    over each actuator and its neighbours on the same panels (the sigma follows the
    illumination, which varies slowly) so that a few tens of draws suffice; but the
    actuators' variance also depends on where they sit (an outer-ring actuator, its
    stroke extrapolated from one side, has several times its inner neighbours'), and
    the smoothing shares it across them: on 48 x 48 generic-small maps the spread
    of noisy maps was 1.07-1.18 of the smoothed sigma, 0.94-1.04 of the unsmoothed
    one (``scripts/study_stroke_sigma.py``). ``smooth=False``
    gives each actuator its own draws' variance (unbiased; relative scatter
    ``1 / sqrt(2 draws)``).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the map was inverted with.
    res : HoloResult
        With ``sigma_normal_m``.
    rng : numpy.random.Generator
        Source of the draws.
    draws : int
        Number of noise maps, >= 2.
    samples_per_side : int
        As :func:`correct_normal_map`.
    smooth : bool
        Average each actuator's variance with its panel neighbours' (default, as
        before; biased low at the rim), or not.

    Returns
    -------
    (A,) ndarray, m
        1-sigma of the deviation at each actuator after the best fit.

    Raises
    ------
    InputError
        No predicted sigma, fewer than 2 draws, too few panel samples in the mask.
    """
    from dishsurf.actuators.correction import correct_surface
    from dishsurf.pipeline import panel_sample_points

    if res.sigma_normal_m is None or not np.any(np.isfinite(res.sigma_normal_m)):
        raise InputError("the map has no predicted sigma: expected a HoloResult with one")
    if int(draws) < 2:
        raise InputError(f"draws must be >= 2, got {draws}")
    f = tel.focal_length_m
    xy = panel_sample_points(tel.layout, per_side=samples_per_side)
    _, sigma = sample_map(res, xy)
    keep = np.isfinite(sigma) & (sigma > 0)
    if keep.sum() < 10:
        raise InputError(
            f"only {int(keep.sum())} panel samples fall inside the map's mask, expected a map "
            f"that covers the panels"
        )
    xy, w = xy[keep], sigma[keep] ** -2.0
    xyz = np.column_stack([xy, (xy[:, 0] ** 2 + xy[:, 1] ** 2) / (4.0 * f)])
    pixel_sigma = np.where(res.mask, res.sigma_normal_m, 0.0)
    total = np.zeros(len(tel.layout.actuators))
    for _ in range(int(draws)):
        noise = np.where(res.mask, rng.standard_normal(pixel_sigma.shape) * pixel_sigma, np.nan)
        at = sample_map(_with_normal(res, noise), xy)[0]
        corr = correct_surface(tel, xyz, at, weights=w)
        total += corr.actuator_deviation_m**2
    variance = total / int(draws)
    return np.sqrt(_panel_smoothed(tel.layout, variance) if smooth else variance)


def _with_normal(res, normal_m):
    """A copy of a result with another normal map (sampling needs the axes only)."""
    from dataclasses import replace

    return replace(res, normal_m=normal_m, sigma_normal_m=None)


def _panel_smoothed(layout, values):
    """Each actuator's value averaged with the actuators sharing a panel with it."""
    import scipy.sparse as sp

    panels = layout.panels.adjusters
    rows = np.repeat(np.arange(len(panels)), [len(p) for p in panels])
    cols = np.concatenate([np.asarray(p, int) for p in panels])
    member = sp.csr_matrix((np.ones(len(cols)), (rows, cols)), shape=(len(panels), len(values)))
    near = (member.T @ member).astype(bool).astype(float)
    return (near @ values) / np.asarray(near.sum(axis=1)).ravel()


def term_shapes(tel, res, xy_m):
    """Normal deviation per unit of each term the inversion removed, at points.

    The inversion removes, from the phase, piston, pointing ``(u, v)``, axial focus
    and (when fitted) the lateral feed (:data:`~dishsurf.holography.inversion.TERMS`);
    a normal error ``eps`` is a phase ``2 k eps / sqrt(1 + r^2 / 4F^2)``, so each
    term's phase shape times ``sqrt(1 + r^2 / 4F^2) / 2k`` is what it removes from a
    normal map. Another measurement compared with the map loses the same shapes.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description the map was inverted with.
    res : HoloResult
        Its wavelength and the terms fitted (``res.terms``).
    xy_m : (N, 2) array_like, m
        Points in the dish frame.

    Returns
    -------
    (N, T) ndarray, m per unit of each term (rad, direction cosine, m)
    """
    from dishsurf.holography.aperture import defocus_axial

    xy = np.asarray(xy_m, float)
    x, y = xy[:, 0], xy[:, 1]
    f = tel.focal_length_m
    k = 2.0 * np.pi / res.wavelength_m
    r2 = x**2 + y**2
    lateral = k / (f * (1.0 + r2 / (4.0 * f * f)))
    phase = [np.ones_like(x), -k * x, -k * y, -k * defocus_axial(tel, np.sqrt(r2))]
    phase += [lateral * x, lateral * y]
    secant = np.sqrt(1.0 + r2 / (4.0 * f * f))
    shapes = np.column_stack(phase[: len(res.terms)])
    return shapes * (secant / (2.0 * k))[:, None]
