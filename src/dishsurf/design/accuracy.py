"""Accuracy of a measurement against truths the model does not know.

The studies behind the accuracy figures of docs/accuracy.md. Each draw simulates a
telescope whose structure is not the model's (:func:`dishsurf.simulate.truth.true_structure`:
other shape tables and seed, a shape error of a stated fraction of each load case),
renders a reference epoch and a deformed one with drifted cameras
(:func:`dishsurf.simulate.scenarios.render_pair`), measures the pair with
:func:`dishsurf.pipeline.measure_epoch`, and compares the deviation at every actuator
with the truth after the same best-fit paraboloid. Beside the error it reports how much
of the truth lay outside the basis the solve fits
(:func:`dishsurf.simulate.truth.outside_basis`) and RMS(error / reported sigma).

Scenarios (:data:`SCENARIOS`, numbered as in docs/accuracy.md):

1. the demo at 20 deg: gravity against the 45 deg rigging elevation;
2. gravity at 60 deg;
3. gravity at 85 deg;
4. a thermal gradient (0.03 and 0.01 K/m across x and y, 1 K front to back) with
   8 m/s of wind from 30 deg, at the rigging elevation;
5. gravity at 60 deg with 0.13 mm of unknown in-surface motion (beyond the default
   motion prior's 0.1 mm), what one view per target cannot tell from normal motion.

Each adds unknown smooth in-surface motion (0.05 mm over 20 m) and normal motion (0.03
mm over 10 m), camera drift and a rigid shift of the dish relative to the hub.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from dishsurf.errors import InputError

_ARCSEC = np.pi / (180.0 * 3600.0)  # rad

__all__ = [
    "SCENARIOS",
    "DrawResult",
    "Scenario",
    "ScenarioSummary",
    "draw_scenario",
    "run_scenario",
    "scenario_truth_of",
    "summarise",
]


@dataclass(frozen=True)
class Scenario:
    """One observing condition of a study (loads since the reference epoch).

    Parameters
    ----------
    title : str
        What it is, for reports.
    elevation_deg : float, deg
        Elevation of the deformed epoch (the reference is at the rigging elevation).
    gradient_k_per_m : (float, float), K/m
        Temperature gradient across the aperture.
    front_to_back_k : float, K
        Front-to-back temperature difference.
    wind_m_s : float, m/s
        Wind speed.
    wind_azimuth_deg : float, deg
        Azimuth of the windward edge.
    random_normal_rms_m, random_normal_length_m : float, m
        Unknown smooth normal motion beyond the loads (within the default motion
        prior's 0.05 mm over 12 m): what no structure model holds.
    inplane_rms_m : float, m, optional
        Unknown smooth in-surface motion (over 20 m); None: the draw's
        ``inplane_rms_m``.
    setting_rms_m : float, m
        Random actuator setting changes since the reference, per actuator.
    """

    title: str
    elevation_deg: float
    gradient_k_per_m: tuple = (0.0, 0.0)
    front_to_back_k: float = 0.0
    wind_m_s: float = 0.0
    wind_azimuth_deg: float = 0.0
    random_normal_rms_m: float = 0.03e-3
    random_normal_length_m: float = 10.0
    inplane_rms_m: float | None = None
    setting_rms_m: float = 0.0


SCENARIOS = {
    1: Scenario("the demo at 20 deg", 20.0),
    2: Scenario("gravity at 60 deg", 60.0),
    3: Scenario("gravity at 85 deg", 85.0),
    4: Scenario(
        "thermal gradient and wind at 45 deg",
        45.0,
        gradient_k_per_m=(0.03, 0.01),
        front_to_back_k=1.0,
        wind_m_s=8.0,
        wind_azimuth_deg=30.0,
    ),
    5: Scenario(
        "gravity at 60 deg, 0.13 mm of unknown in-surface motion", 60.0, inplane_rms_m=0.13e-3
    ),
}


@dataclass(frozen=True)
class DrawResult:
    """One simulated epoch measured against its truth (SI units).

    Attributes
    ----------
    error_rms_m : float
        RMS over the actuators of measured minus true deviation after the best fit.
    error_max_m : float
        Largest absolute error at an actuator.
    z : (A,) ndarray
        Error over the reported 1-sigma at every actuator.
    outside_rms_m : float
        RMS at the actuators of the truth's normal part the basis cannot hold.
    after_fit_rms_m : float
        RMS at the actuators of the truth after the best-fit paraboloid.
    reduced_chi2 : float
        Of the image-space solve.
    seconds : float
        Wall time of the draw (rendering included).
    pointing_error_rad, pointing_sigma_rad : (2,) ndarray
        Measured minus the truth's best-fit pointing ``(xel, el)``, and its 1-sigma.
    feed_error_m, feed_sigma_m : (3,) ndarray
        The same for the feed correction (dish frame).
    beam_error_rad, beam_sigma_rad : (2,) ndarray
        The same for the beam with the feed left in place ``(xel, el)``.
    reading_z : (R,) ndarray
        Of every reading the solve used: its normal reading minus what a noiseless,
        drift-free camera reads there (the same one-view conversion of the true
        motion), over its ``sigma_m``: whether a reading's sigma holds its noise and
        drift.
    reading_error_m : (R,) ndarray
        The same readings against the truth's normal motion at the target: what one
        view makes of in-surface and rigid motion, which no reading's sigma holds.
    """

    error_rms_m: float
    error_max_m: float
    z: np.ndarray
    outside_rms_m: float
    after_fit_rms_m: float
    reduced_chi2: float
    seconds: float
    pointing_error_rad: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    pointing_sigma_rad: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    feed_error_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    feed_sigma_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    beam_error_rad: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    beam_sigma_rad: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    reading_z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reading_error_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def outside_fraction(self):
        """The part outside the basis as a fraction of the after-fit RMS."""
        return self.outside_rms_m / self.after_fit_rms_m if self.after_fit_rms_m else 0.0


@dataclass(frozen=True)
class ScenarioSummary:
    """Draws of one scenario pooled (mm in the dict of :meth:`as_dict`)."""

    scenario: Scenario
    draws: tuple = field(default_factory=tuple)

    def as_dict(self):
        """Figures of the draws: medians, worst, pooled RMS(error / sigma)."""
        d = self.draws
        err = np.array([r.error_rms_m for r in d])
        out = np.array([r.outside_rms_m for r in d])
        fit = np.array([r.after_fit_rms_m for r in d])
        z = np.concatenate([r.z for r in d])
        p_err = np.array([r.pointing_error_rad for r in d]) / _ARCSEC
        p_sig = np.array([r.pointing_sigma_rad for r in d]) / _ARCSEC
        b_err = np.array([r.beam_error_rad for r in d]) / _ARCSEC
        b_sig = np.array([r.beam_sigma_rad for r in d]) / _ARCSEC
        f_err = np.array([r.feed_error_m for r in d]) * 1e3
        f_sig = np.array([r.feed_sigma_m for r in d]) * 1e3
        rz = np.concatenate([r.reading_z for r in d])
        r_err = np.concatenate([r.reading_error_m for r in d]) * 1e3
        return {
            "scenario": self.scenario.title,
            "draws": len(d),
            "error_rms_mm": {
                "median": float(np.median(err)) * 1e3,
                "max": float(err.max()) * 1e3,
                "rms": float(np.sqrt(np.mean(err**2))) * 1e3,
            },
            "outside_basis_rms_mm": float(np.median(out)) * 1e3,
            "after_fit_rms_mm": float(np.median(fit)) * 1e3,
            "outside_fraction": float(np.median(out / fit)),
            "rms_error_over_sigma": float(np.sqrt(np.mean(z**2))),
            "pointing": {
                "rms_error_xel_el_arcsec": _rms_columns(p_err),
                "median_sigma_xel_el_arcsec": np.median(p_sig, axis=0).tolist(),
                "rms_error_over_sigma": _rms(p_err / p_sig),
            },
            "beam_feed_in_place": {
                "rms_error_xel_el_arcsec": _rms_columns(b_err),
                "median_sigma_xel_el_arcsec": np.median(b_sig, axis=0).tolist(),
                "rms_error_over_sigma": _rms(b_err / b_sig),
            },
            "feed": {
                "rms_error_xyz_mm": _rms_columns(f_err),
                "median_sigma_xyz_mm": np.median(f_sig, axis=0).tolist(),
                "rms_error_over_sigma": _rms(f_err / f_sig),
            },
            "readings": {
                "count": int(rz.size),
                "rms_error_over_sigma": _rms(rz),
                "rms_error_against_true_normal_mm": _rms(r_err),
            },
            "reduced_chi2_median": float(np.median([r.reduced_chi2 for r in d])),
            "seconds_per_draw": float(np.median([r.seconds for r in d])),
        }


def _rms(x):
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _rms_columns(x):
    return [_rms(c) for c in np.asarray(x, dtype=float).T]


def _reading_errors(tel, targets, truth, used):
    """Each used reading's z against a noiseless one-view reading, and its true error."""
    from dishsurf.geometry.paraboloid import normals
    from dishsurf.simulate.readings import simulate_targets

    # A reading converts one view's offset to normal motion as if nothing else moved;
    # the same conversion of the noiseless, drift-free offset is what its sigma is
    # about. Against the truth's normal motion it also carries the in-surface part.
    ideal = simulate_targets(tel, truth.displacement, rng=0, centroid_sigma_px=1e-9)
    clean = {(r.id, r.camera): r.dn_m for r in ideal.rows}
    tt = tel.target_table
    xyz = tt.xyz_m
    true_dn = np.einsum(
        "ij,ij->i",
        truth.displacement(xyz),
        normals(xyz[:, 0], xyz[:, 1], tel.focal_length_m),
    )
    z, err = [], []
    for r in targets.rows:
        if not used(r) or not np.isfinite(r.dn_m):
            continue
        z.append((r.dn_m - clean[(r.id, r.camera)]) / r.sigma_m)
        err.append(r.dn_m - true_dn[tt.index(r.id)])
    return np.array(z), np.array(err)


def scenario_truth_of(tel, scenario, rng, structure, *, inplane_rms_m=0.05e-3):
    """The truth of a scenario: its loads on ``structure`` and its unknown motions.

    Every study that draws a :class:`Scenario` draws its truth here, so that the same
    seed gives the same truth in each (the random stream is ``rng``'s, in the order of
    :func:`dishsurf.simulate.truth.scenario_truth`).

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description (its geometry and rigging elevation).
    scenario : Scenario
        The loads and the unknown motions since the reference epoch.
    rng : numpy.random.Generator
        The draw's random stream (advanced).
    structure : dishsurf.simulate.truth.TrueStructure
        The true structure (:func:`dishsurf.simulate.truth.true_structure`).
    inplane_rms_m : float, m
        Unknown smooth in-surface motion where the scenario names none.

    Returns
    -------
    dishsurf.structure.fields.SumField
        The deformation since the reference epoch
        (:func:`~dishsurf.simulate.truth.scenario_truth`).

    Examples
    --------
    The same seed draws the same truth:

    >>> from dishsurf.simulate.truth import true_structure
    >>> from dishsurf.telescope import load_telescope
    >>> tel = load_telescope("generic-small")
    >>> s = true_structure(tel, shape_error=0.0)
    >>> calm = Scenario("at the rigging elevation", tel.frame.rigging_elevation_deg)
    >>> a, b = (scenario_truth_of(tel, calm, np.random.default_rng(7), s) for _ in range(2))
    >>> xyz = tel.target_table.xyz_m
    >>> bool(np.array_equal(a.displacement(xyz), b.displacement(xyz)))
    True
    """
    from dishsurf.simulate.truth import scenario_truth

    if not isinstance(scenario, Scenario):
        raise InputError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    return scenario_truth(
        tel,
        elevation_deg=scenario.elevation_deg,
        rng=rng,
        structure=structure,
        gradient_k_per_m=scenario.gradient_k_per_m,
        front_to_back_k=scenario.front_to_back_k,
        wind_m_s=scenario.wind_m_s,
        wind_azimuth_deg=scenario.wind_azimuth_deg,
        inplane_rms_m=inplane_rms_m if scenario.inplane_rms_m is None else scenario.inplane_rms_m,
        setting_rms_m=scenario.setting_rms_m,
        random_normal_rms_m=scenario.random_normal_rms_m,
        random_normal_length_m=scenario.random_normal_length_m,
    )


def draw_scenario(
    tel,
    scenario,
    *,
    seed,
    shape_error=0.3,
    shape_error_length_m=None,
    truth_seed=None,
    model_shapes=False,
    inplane_rms_m=0.05e-3,
    exposures=4,
    solves=None,
    readings="rendered",
    mount_shift_m=0.0,
    fit_translation=True,
    air=None,
):
    """Simulate, render (or simulate the readings of) and measure one epoch of a scenario.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description (its structure model is what the solve fits).
    scenario : Scenario
        The loads.
    seed : int
        Seed of the draw (truth's random fields, drift, noise).
    shape_error : float
        Relative RMS of the true structure's shape error per load case.
    shape_error_length_m : float, m, optional
        Its correlation length (default: the truth's, 0.4 of the radius).
    truth_seed : int, optional
        Seed of the true structure (default: ``1000 + seed``, never the model's 0).
    model_shapes : bool
        True: the truth is the model's own structure (its shape tables and seed 0)
        plus the shape error, for "the model's file wrong by p".
    inplane_rms_m : float, m
        Unknown smooth in-surface motion beyond the loads.
    exposures : int
        Exposures per epoch.
    solves : dict, optional
        Name -> options of :func:`~dishsurf.pipeline.measure_epoch`: every solve is
        made from the same readings (default: one, ``{"default": {}}``).
    readings : {"rendered", "simulated"}
        Render both epochs and measure the frames, or simulate the readings without
        rendering (:func:`~dishsurf.simulate.readings.simulate_targets`: exact
        projections, the stated centroid precision; ~100x faster, for many draws).
        A simulated reading beyond ``max_incidence_deg`` is flagged and left out,
        where a rendered one may still be measured: simulated draws use a few
        targets fewer.
    mount_shift_m : float, m
        Every camera's mount shifted by this much since the reference epoch, each in a
        random direction (:func:`~dishsurf.simulate.scenarios.random_mount_shift`);
        default none.
    fit_translation : bool
        Fit each camera's translation where its references lie at two depths
        (:func:`~dishsurf.photogrammetry.drift.estimate_drift`); False: rotations and
        scale alone.
    air : callable, optional
        ``air(rng) -> dishsurf.simulate.atmosphere.Air`` of the draw (called after
        the drift is drawn): refraction and turbulence along the sight lines. None:
        still, isothermal air. Rendered: each epoch is drawn in its air
        (:func:`~dishsurf.simulate.frames.render_epoch` ``air``) and, with turbulence,
        measured with the jitter estimated from the exposures' scatter
        (``target_displacements(turbulence_angle_rad=...)``, the recorded correlation
        angle); both epochs record their gradients as recorded
        (:func:`~dishsurf.simulate.frames.recorded_weather_fields`) and the measurement
        corrects by them, as the simulated path does (the measurement takes the local
        vertical from each epoch's elevation:
        :func:`~dishsurf.photogrammetry.refraction.local_up`).

    Returns
    -------
    dict
        Solve name -> :class:`DrawResult`.
    """
    from dishsurf.io.epoch import epoch_in_memory
    from dishsurf.photogrammetry.epoch import target_displacements
    from dishsurf.pipeline import USABLE_FLAGS, measure_epoch, truth_best_fit
    from dishsurf.simulate.atmosphere import Air
    from dishsurf.simulate.readings import simulate_targets
    from dishsurf.simulate.scenarios import random_drift, random_mount_shift, render_pair
    from dishsurf.simulate.truth import outside_basis, true_structure

    if not isinstance(scenario, Scenario):
        raise InputError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if readings not in ("rendered", "simulated"):
        raise InputError(f"readings must be 'rendered' or 'simulated', got {readings!r}")
    t0 = time.perf_counter()
    solves = {"default": {}} if solves is None else dict(solves)
    rng = np.random.default_rng(int(seed))
    structure = true_structure(
        tel,
        seed=0 if model_shapes else (1000 + int(seed) if truth_seed is None else truth_seed),
        shape_error=shape_error,
        shape_error_length_m=shape_error_length_m,
        shapes="model" if model_shapes else "true",
    )
    truth = scenario_truth_of(tel, scenario, rng, structure, inplane_rms_m=inplane_rms_m)
    drift = random_drift(tel, rng)
    # Drawn only when asked, so that draws without a shift keep their random streams.
    shifts = random_mount_shift(tel, rng, mount_shift_m) if mount_shift_m else {}
    the_air = None if air is None else air(rng)
    if the_air is not None and not isinstance(the_air, Air):
        raise InputError(f"air(rng) must return an atmosphere.Air, got {type(the_air).__name__}")
    if readings == "simulated":
        targets = simulate_targets(
            tel,
            truth.displacement,
            rng=rng,
            drift=drift,
            exposures=exposures,
            mount_translation_m=shifts,
            fit_translation=fit_translation,
            air=the_air,
        )
    else:
        for cid, t in shifts.items():
            drift[cid] = drift[cid].with_shift(tel.camera(cid).camera, t)
        if the_air is None:
            ref, ep = render_pair(tel, truth, exposures=exposures, rng=rng, drift=drift)
        else:
            ref, ep = _render_pair_in(
                tel, truth, the_air, exposures=exposures, rng=rng, drift=drift
            )
        reference = epoch_in_memory(
            tel.name,
            ref.frames,
            meta={"elevation_deg": tel.frame.rigging_elevation_deg, **ref.weather},
        )
        epoch = epoch_in_memory(
            tel.name, ep.frames, meta={"elevation_deg": scenario.elevation_deg, **ep.weather}
        )
        turbulent = the_air is not None and (
            the_air.now.turbulence_px > 0 or the_air.reference.turbulence_px > 0
        )
        angle = (the_air.recorded_now or the_air.now).correlation_angle_rad if turbulent else None
        targets = target_displacements(
            tel, reference, epoch, fit_translation=fit_translation, turbulence_angle_rad=angle
        )
    f = tel.focal_length_m
    act = tel.layout.actuators.xyz(f)
    true_fit = truth_best_fit(tel, truth.displacement)
    reading_z, reading_err = _reading_errors(
        tel, targets, truth, lambda r: set(r.flags) <= USABLE_FLAGS
    )
    rendered = time.perf_counter() - t0
    out = {}
    for name, options in solves.items():
        t1 = time.perf_counter()
        m = measure_epoch(tel, None, None, targets=targets, **options)
        if options.get("free_focal", False):
            # Against the truth's fit of the same terms.
            fit = truth_best_fit(tel, truth.displacement, free_focal=True)
        else:
            fit = true_fit
        # Against the basis this solve fitted (the order cross-validation chose).
        ob = outside_basis(truth, m.solution.basis, act, f)
        err = m.deviation_m - fit.actuator_deviation_m
        out[name] = DrawResult(
            error_rms_m=float(np.sqrt(np.mean(err**2))),
            error_max_m=float(np.abs(err).max()),
            z=err / m.sigma_m,
            outside_rms_m=float(ob.outside_rms_m),
            after_fit_rms_m=float(ob.after_fit_rms_m),
            reduced_chi2=float(m.solution.reduced_chi2),
            seconds=rendered + time.perf_counter() - t1,
            pointing_error_rad=m.beam.pointing_rad - fit.beam.pointing_rad,
            pointing_sigma_rad=np.sqrt(np.diag(m.beam.pointing_covariance_rad2)),
            beam_error_rad=m.beam.beam_rad - fit.beam.beam_rad,
            beam_sigma_rad=np.sqrt(np.diag(m.beam.beam_covariance_rad2)),
            feed_error_m=m.beam.feed_m - fit.beam.feed_m,
            feed_sigma_m=np.sqrt(np.diag(m.beam.feed_covariance_m2)),
            reading_z=reading_z,
            reading_error_m=reading_err,
        )
    return out


def _render_pair_in(tel, field, air, *, exposures, rng, drift):
    """:func:`~dishsurf.simulate.scenarios.render_pair` with each epoch in its air."""
    from dishsurf.simulate.frames import render_epoch

    # The reference drawn in its air and recorded as its sensors read it.
    at_reference = replace(air, now=air.reference, recorded_now=air.recorded_reference)
    ref = render_epoch(tel, exposures=exposures, rng=rng, air=at_reference)
    ep = render_epoch(
        tel,
        displacement_m=field.displacement(tel.target_table.xyz_m),
        drift=drift,
        plan=ref.plan,
        exposures=exposures,
        rng=rng,
        air=air,  # drawn in air.now, recorded as air.recorded_now with its sigma
    )
    return ref, ep


def run_scenario(tel, scenario, *, draws=10, seed=0, progress=None, **options):
    """Draws of one scenario: a :class:`ScenarioSummary` per solve.

    Parameters
    ----------
    tel : dishsurf.telescope.Telescope
        The description.
    scenario : Scenario
        The loads.
    draws : int
        Number of draws (seeds ``seed``, ``seed + 1``, ...).
    seed : int
        First seed.
    progress : callable, optional
        Called with (draw index, draws) after each draw.
    **options
        Passed to :func:`draw_scenario`.

    Returns
    -------
    dict
        Solve name -> ScenarioSummary.
    """
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise InputError(f"draws must be an integer >= 1, got {draws!r}")
    results = {}
    for i in range(draws):
        for name, r in draw_scenario(tel, scenario, seed=seed + i, **options).items():
            results.setdefault(name, []).append(r)
        if progress:
            progress(i + 1, draws)
    return {n: ScenarioSummary(scenario, tuple(rs)) for n, rs in results.items()}


def summarise(summaries):
    """The JSON-ready dict of :func:`run_scenario` results, solve by solve."""
    return {name: s.as_dict() for name, s in summaries.items()}
