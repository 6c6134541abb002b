"""Holography and the hub cameras on one simulated dish.

State A is the cameras' reference: the dish with panel-scale setting errors (an
independent normal draw per actuator, through the panel model). State B is A plus a
smooth change at the same elevation (a beacon's): a thermal gradient across the
aperture on a true structure other than the model's (other shape tables and seed,
30 % shape error), unknown smooth normal and in-surface motion and the rigid shift of
the dish against the hub (:func:`dishsurf.simulate.truth.scenario_truth`). Each draw
simulates

* a holography map of A and one of B (:func:`~dishsurf.simulate.beams.simulate_beam_map`,
  independent noise), each inverted and taken to the actuators through the shared
  stroke stage (:func:`~dishsurf.holography.handoff.correct_normal_map`) with its
  predicted sigma propagated there by drawing the map's noise
  (:func:`~dishsurf.holography.handoff.actuator_noise`);
* the cameras' readings of the change A -> B
  (:func:`~dishsurf.simulate.readings.simulate_targets`, camera drift included),
  measured by :func:`~dishsurf.pipeline.measure_epoch` without and with the map of
  A as its reference map (written and read as the stroke CSV of ``holo invert
  --strokes``);

and reports, at the actuators both paths cover:

* (a) holography of B against B's truth (less the inversion's terms, the same best
  fit and weights), over its predicted sigma; the cameras' change against the
  change's truth after the same best fit (the accuracy study's comparison);
* (b) the check without a truth: ``dh = B - A`` of the maps against the cameras'
  change ``dc``, both less one least-squares fit of the paraboloid's terms and the
  inversion's term shapes at those actuators, ``(dh - dc) / sqrt(sA^2 + sB^2 + sc^2)``;
* (c) the hand-off: the cameras' epoch B with the map of A (and its sigma) as
  reference against the map of B, the same way, over the hand-off's own sigma (the
  change's and map A's, :attr:`~dishsurf.pipeline.EpochMeasurement.sigma_m`) with B's,
  and over the change's sigma alone with B's (map A's sigma left out).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["HoloCameraSetup", "draw_holo_cameras", "summarise_holo_cameras"]


@dataclass(frozen=True)
class HoloCameraSetup:
    """The fixed choices of the study (SI units).

    Parameters
    ----------
    frequency_hz : float, Hz
        The beacon's frequency.
    map_size : int
        Samples per map axis.
    aperture_span : float
        The aperture period over the diameter (the map step is
        ``lambda / (span D)``, the resolution ``span D / n``).
    snr : float
        Peak over the complex noise per map sample.
    elevation_deg : float, deg
        Of both states (the beacon's).
    setting_rms_m : float, m
        Of state A's setting errors, per actuator.
    gradient_k : float, K
        The thermal change's temperature difference across the diameter.
    noise_draws : int
        Noise maps per map for :func:`~dishsurf.holography.handoff.actuator_noise`.
    exposures : int
        Camera exposures per epoch.
    change : {"thermal", "smooth"}
        "thermal": the gradient on a true structure (:func:`~dishsurf.simulate.truth.
        true_structure`, tens of seconds to build) with the unknown motion and rigid
        shift of :func:`~dishsurf.simulate.truth.scenario_truth`; "smooth": a random
        smooth normal field (``gradient_k`` times 0.05 mm RMS over 25 m) and 0.05 mm of
        in-surface motion, for a quick check.
    separate_camera_solve : bool
        Solve the cameras' change on its own as well as with the reference map; False
        takes the change as the hand-off's solve less the reference map (the map
        enters additively, ``tests/holography/test_handoff.py``), one solve fewer.
    """

    frequency_hz: float = 12e9
    map_size: int = 256
    aperture_span: float = 1.25
    snr: float = 1e4
    elevation_deg: float = 30.0
    setting_rms_m: float = 0.1e-3
    gradient_k: float = 3.0
    noise_draws: int = 20
    exposures: int = 4
    change: str = "thermal"
    separate_camera_solve: bool = True


def _rms(x):
    x = np.asarray(x, float)
    return float(np.sqrt(np.mean(x**2)))


def _holography(tel, setup, field, rng):
    """A simulated map of ``field`` inverted, and its deviation at the actuators."""
    from dishsurf.holography import invert
    from dishsurf.holography.handoff import actuator_noise, correct_normal_map
    from dishsurf.simulate.beams import simulate_beam_map

    sim = simulate_beam_map(
        tel,
        frequency_hz=setup.frequency_hz,
        n=setup.map_size,
        aperture_span=setup.aperture_span,
        deviation=field,
        snr=setup.snr,
        rng=rng,
    )
    res = invert(tel, sim.beam_map)
    sigma = actuator_noise(tel, res, rng=rng, draws=setup.noise_draws)
    corr, _ = correct_normal_map(tel, res, actuator_sigma_m=sigma)
    return sim, res, corr, sigma


def _map_truth(tel, sim, res, field):
    """The truth at the actuators as the map sees it: less the inversion's terms,
    then the same sampling, weights and best fit (the field exact at the samples)."""
    from dishsurf.actuators.correction import correct_surface
    from dishsurf.holography.handoff import sample_map, term_shapes
    from dishsurf.holography.inversion import without_terms
    from dishsurf.pipeline import panel_sample_points
    from dishsurf.structure.fields import normal_component

    f = tel.focal_length_m
    xy = panel_sample_points(tel.layout, per_side=2)
    measured, sig = sample_map(res, xy)
    keep = np.isfinite(measured) & np.isfinite(sig)
    xy, w = xy[keep], sig[keep] ** -2.0
    xyz = np.column_stack([xy, (xy**2).sum(1) / (4.0 * f)])
    grid = sim.truth_normal_m
    # The terms the inversion removed, as the truth holds them (its |A|-weighted fit
    # on the grid), evaluated at the samples from their coefficients.
    terms = grid - without_terms(tel, res, grid)
    gx, gy = np.meshgrid(res.x_m, res.y_m)
    on = np.isfinite(terms)
    shapes = term_shapes(tel, res, np.column_stack([gx[on], gy[on]]))
    coef, *_ = np.linalg.lstsq(shapes, terms[on], rcond=None)
    terms_at = term_shapes(tel, res, xy) @ coef
    truth = normal_component(field, xyz, f) - terms_at
    return correct_surface(tel, xyz, truth, weights=w).actuator_deviation_m


def _common_fit(tel, res, idx):
    """The projector removing the paraboloid's terms and the inversion's term shapes."""
    from dishsurf.actuators.correction import paraboloid_terms
    from dishsurf.holography.handoff import term_shapes

    f = tel.focal_length_m
    act = tel.layout.actuators.xyz(f)[idx]
    basis = np.column_stack([paraboloid_terms(act, f).T, term_shapes(tel, res, act[:, :2])])
    q, _ = np.linalg.qr(basis / np.linalg.norm(basis, axis=0))
    return lambda v: v - q @ (q.T @ v)


def _through_csv(tel, corr):
    """Map A's deviation and sigma at the actuators (m) as ``dishsurf measure
    --reference-map`` reads them."""
    from dishsurf.actuators.corrections import actuator_ids, stroke_csv_text
    from dishsurf.io.actuator_maps import read_actuator_values
    from dishsurf.io.reference_map import read_map_sigma

    ids = actuator_ids(tel.layout)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "holo-a.csv"
        header = {"source": "simulated holography of state A", "telescope": tel.name}
        path.write_text(stroke_csv_text(corr.strokes, header=header))
        values, _ = read_actuator_values(path, ids, column="deviation_mm")
        sigma = read_map_sigma(path, ids)
    return np.asarray(values, float), sigma


def _change(tel, setup, rng, seed):
    """The change A -> B (a field the solve's basis does not hold exactly)."""
    from dishsurf.simulate.deformation import random_smooth_field
    from dishsurf.simulate.truth import scenario_truth, true_structure
    from dishsurf.structure.fields import SumField

    f, r = tel.focal_length_m, tel.optics.diameter_m / 2.0
    if setup.change == "smooth":
        parts = [
            random_smooth_field(
                rng,
                rms_m=rms,
                correlation_length_m=length,
                radius_m=r,
                focal_length_m=f,
                components=kind,
            )
            for rms, length, kind in (
                (setup.gradient_k * 0.05e-3, 25.0, "normal"),
                (0.05e-3, 20.0, "tangential"),
            )
        ]
        return SumField(tuple(parts))
    if setup.change != "thermal":
        from dishsurf.errors import InputError

        raise InputError(f"change must be 'thermal' or 'smooth', got {setup.change!r}")
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    per_m = setup.gradient_k / tel.optics.diameter_m
    return scenario_truth(
        tel,
        elevation_deg=setup.elevation_deg,
        reference_elevation_deg=setup.elevation_deg,
        rng=rng,
        structure=true_structure(tel, seed=1000 + int(seed), shape_error=0.3),
        gradient_k_per_m=(per_m * np.cos(azimuth), per_m * np.sin(azimuth)),
        random_normal_rms_m=0.03e-3,
        random_normal_length_m=10.0,
    )


def draw_holo_cameras(tel, setup, *, seed):
    """One draw of both paths on one dish.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description both paths use.
    setup : HoloCameraSetup
        The study's choices.
    seed : int
        Seed of the draw (truth, noise, drift).

    Returns
    -------
    dict
        Figures in mm and dimensionless ratios (keys name them).
    """
    from dishsurf.pipeline import measure_epoch, truth_best_fit
    from dishsurf.simulate.readings import simulate_targets
    from dishsurf.simulate.scenarios import random_drift
    from dishsurf.simulate.truth import SettingField
    from dishsurf.structure.fields import SumField

    t0 = time.perf_counter()
    rng = np.random.default_rng(int(seed))
    f = tel.focal_length_m
    n_act = len(tel.layout.actuators)
    state_a = SettingField(tel.layout, f, rng.normal(0.0, setup.setting_rms_m, n_act))
    change = _change(tel, setup, rng, seed)
    state_b = SumField((state_a, change))
    _, _, corr_a, sig_a = _holography(tel, setup, state_a, rng)
    sim_b, res_b, corr_b, sig_b = _holography(tel, setup, state_b, rng)
    t1 = time.perf_counter()
    targets = simulate_targets(
        tel, change.displacement, rng=rng, drift=random_drift(tel, rng), exposures=setup.exposures
    )
    ref_map, ref_sigma = _through_csv(tel, corr_a)
    handed = measure_epoch(
        tel, None, None, targets=targets, reference_map=ref_map, reference_map_sigma_m=ref_sigma
    )
    if setup.separate_camera_solve:
        cam = measure_epoch(tel, None, None, targets=targets)
        cam_dev = cam.deviation_m
    else:
        # Less the map, up to paraboloid terms (which every comparison removes).
        cam, cam_dev = handed, handed.deviation_m - ref_map
    t2 = time.perf_counter()

    both = ~(corr_a.uncovered | corr_b.uncovered)
    idx = np.flatnonzero(both)
    proj = _common_fit(tel, res_b, idx)
    sc = cam.sigma_change_m[idx]  # the change's alone (cam may be the hand-off)
    sa, sb = sig_a[idx], sig_b[idx]
    # (a) each path against its truth.
    truth_b = _map_truth(tel, sim_b, res_b, state_b)
    err_h = (corr_b.actuator_deviation_m - truth_b)[idx]
    fit = truth_best_fit(tel, change.displacement)
    err_c = cam_dev - fit.actuator_deviation_m
    # (b) the change both ways, less the same terms.
    dh = (corr_b.actuator_deviation_m - corr_a.actuator_deviation_m)[idx]
    d_b = proj(dh - cam_dev[idx])
    # (c) the cameras' absolute B (map A as reference) against the map of B.
    d_c = proj((handed.deviation_m - corr_b.actuator_deviation_m)[idx])
    return {
        "seed": int(seed),
        "actuators_compared": int(idx.size),
        "map_a_rms_mm": _rms(corr_a.actuator_deviation_m[idx]) * 1e3,
        "change_rms_mm": _rms(fit.actuator_deviation_m[idx]) * 1e3,
        "holo_sigma_median_mm": float(np.median(sb)) * 1e3,
        "camera_sigma_median_mm": float(np.median(sc)) * 1e3,
        "a_holo_b_error_rms_mm": _rms(err_h) * 1e3,
        "a_holo_b_z_rms": _rms(err_h / sb),
        "a_camera_error_rms_mm": _rms(err_c) * 1e3,
        "a_camera_z_rms": _rms(err_c / cam.sigma_change_m),
        "b_difference_rms_mm": _rms(d_b) * 1e3,
        "b_z_rms": _rms(d_b / np.sqrt(sa**2 + sb**2 + sc**2)),
        "c_difference_rms_mm": _rms(d_c) * 1e3,
        "c_z_rms": _rms(d_c / np.hypot(handed.sigma_m[idx], sb)),
        "c_z_rms_without_map_a_sigma": _rms(d_c / np.hypot(handed.sigma_change_m[idx], sb)),
        "holography_s": t1 - t0,
        "cameras_s": t2 - t1,
    }


def summarise_holo_cameras(draws):
    """Pooled figures of several draws: medians of RMS errors, pooled RMS of z."""
    keys = [k for k in draws[0] if k not in ("seed",)]
    out = {"draws": len(draws)}
    for k in keys:
        v = np.array([d[k] for d in draws], float)
        if k.endswith("z_rms") or "z_rms_" in k:
            out[k] = float(np.sqrt(np.mean(v**2)))  # pooled: equal counts per draw
        else:
            out[k] = float(np.median(v))
    return out
