"""Rendered epochs in temperature gradients, measured with and without the correction.

The truth: a random normal field (not the solve's Zernike basis) seen from a still,
isothermal reference; the epoch drawn in a vertical gradient and half that radially
(the study's 0.1 + 0.05 K/m and its 0.01 K/m sensor error, scaled by ``SCALE``:
generic-small's sight lines are 2-6 m against qtt-stereo's 9-56 m and a pixel spans
~7 mm at 4 m, so that 0.1 K/m moves its images by 1e-4 px, a hundredth of the
centroid noise; the model is linear in the gradient). A still epoch of the same
truth (its own noise) gives the error the correction should come back to.
"""

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from dishsurf.cli.main import app
from dishsurf.errors import InputError
from dishsurf.io.epoch import epoch_in_memory, read_epoch, read_truth
from dishsurf.photogrammetry.epoch import target_displacements
from dishsurf.photogrammetry.refraction import (
    Weather,
    local_up,
    recorded_weather,
    refraction_correction,
)
from dishsurf.pipeline import measure_epoch, truth_best_fit
from dishsurf.simulate.atmosphere import Air
from dishsurf.simulate.deformation import parse_deformation
from dishsurf.simulate.frames import render_epoch
from dishsurf.telescope import load_telescope

SCALE = 1000.0
VERTICAL, RADIAL, SENSOR = 0.1 * SCALE, 0.05 * SCALE, 0.01 * SCALE  # K/m
EXPOSURES = 4
# The solve: Zernike to order 3, no structure model (its sigma at the actuators is
# ~0.05 mm here, against ~2 mm with the structure's and order 6's poorly seen modes).
SOLVE = {"zernike_order": 3, "structure": "none"}


@pytest.fixture(scope="module")
def small():
    return load_telescope("generic-small")


@pytest.fixture(scope="module")
def epochs(small):
    el = small.frame.rigging_elevation_deg
    up = local_up(el)
    true = Weather(vertical_gradient_k_per_m=VERTICAL, radial_gradient_k_per_m=RADIAL, up=up)
    # The sensors off by one sigma in each component (fixed, not drawn: the test
    # states what is left).
    recorded = Weather(
        vertical_gradient_k_per_m=VERTICAL + SENSOR,
        radial_gradient_k_per_m=RADIAL - SENSOR,
        up=up,
    )
    rng = np.random.default_rng(1)
    field = parse_deformation(
        ["normal:rms_mm=0.1,corr_m=4"], focal_length_m=small.focal_length_m, radius_m=6.0, rng=rng
    )
    disp = field.displacement(small.target_table.xyz_m)
    ref = render_epoch(small, exposures=EXPOSURES, rng=rng, roi=True)
    still = render_epoch(small, exposures=EXPOSURES, rng=rng, plan=ref.plan, displacement_m=disp)
    air = Air(now=true, recorded_now=recorded, gradient_sigma_k_per_m=SENSOR)
    bent = render_epoch(
        small, exposures=EXPOSURES, rng=rng, plan=ref.plan, displacement_m=disp, air=air
    )
    meta = {"elevation_deg": el}
    exact = {"vertical_gradient_k_per_m": VERTICAL, "radial_gradient_k_per_m": RADIAL}
    reference = epoch_in_memory(small.name, ref.frames, meta=meta)
    pairs = {
        "still": epoch_in_memory(small.name, still.frames, meta=meta),
        "exact": epoch_in_memory(small.name, bent.frames, meta={**meta, **exact}),
        # What the renderer says the sensors recorded: the gradients with their error.
        "sensor": epoch_in_memory(small.name, bent.frames, meta={**meta, **bent.weather}),
    }
    targets = {k: target_displacements(small, reference, e) for k, e in pairs.items()}
    targets["uncorrected"] = target_displacements(
        small, reference, pairs["exact"], refraction=False
    )
    return true, recorded, field, bent, targets


def _offset_errors(small, field, true, targets):
    """Each row's offset error against the noiseless truth, and the bend it would have."""
    tt = small.target_table
    disp = field.displacement(tt.xyz_m)
    err, bend = [], []
    for r in targets.rows:
        cam = small.camera(r.camera).camera
        p = tt.xyz_m[tt.index(r.id)][None]
        truth = cam.project(p + disp[tt.index(r.id)]) - cam.project(p)
        err.append(np.asarray(r.offset_px) - truth[0])
        bend.append(refraction_correction(cam, p, true, Weather())[0][0])
    err, bend = np.array(err), np.array(bend)
    ok = np.isfinite(err).all(axis=1)
    return err[ok], bend[ok]


def test_the_offsets_bend_is_removed(small, epochs):
    # The share of the bend left in the offsets: their errors' regression on it.
    true, _, field, _, targets = epochs
    share = {}
    for name in ("still", "exact", "sensor", "uncorrected"):
        err, bend = _offset_errors(small, field, true, targets[name])
        share[name] = float(np.sum(err * bend) / np.sum(bend**2))
    assert np.sqrt(np.mean(bend**2)) > 5 * 0.018  # px: the bend well above the noise
    # Uncorrected: all but the part the drift fit takes as a turn (the references at
    # 1 m bend through a quarter of the targets' angle at 4 m).
    assert 0.6 < share["uncorrected"] < 0.85
    assert abs(share["exact"]) < 0.05  # of the bend
    assert abs(share["still"]) < 0.05  # the regression's own scatter
    # One sigma of sensor error in each component leaves ~10 % of either bend.
    assert abs(share["sensor"]) < 0.15


def test_actuator_error_returns_to_the_still_air_one(small, epochs):
    _, _, field, _, targets = epochs
    fit = truth_best_fit(small, field.displacement)
    err, z, sigma = {}, {}, {}
    for name, t in targets.items():
        m = measure_epoch(small, None, None, targets=t, **SOLVE)
        e = m.deviation_m - fit.actuator_deviation_m
        err[name] = math.sqrt(np.mean(e**2))
        z[name] = math.sqrt(np.mean((e / m.sigma_m) ** 2))
        sigma[name] = math.sqrt(np.mean(m.sigma_m**2))
    # Uncorrected: the bend dominates (0.31 mm against 0.07 mm in still air).
    assert err["uncorrected"] > 3 * err["still"]
    assert z["uncorrected"] > 4
    for name in ("exact", "sensor"):
        # Back to the still air's error within 1.5 times the stated sigma (the two
        # epochs' noise is independent), and the sigmas hold the errors.
        assert err[name] < err["still"] + 1.5 * sigma["still"], (name, err)  # m
        assert err[name] < err["uncorrected"] / 3, (name, err)
        assert z[name] < 2.0, (name, z)
    # The sensors' error widens the sigmas, exact gradients do not.
    assert sigma["sensor"] > 1.1 * sigma["exact"]
    assert sigma["exact"] == pytest.approx(sigma["still"], rel=0.1)


def test_the_pair_records_what_was_applied(small, epochs):
    _, recorded, _, bent, targets = epochs
    assert bent.weather == {
        "vertical_gradient_k_per_m": recorded.vertical_gradient_k_per_m,
        "radial_gradient_k_per_m": recorded.radial_gradient_k_per_m,
        "gradient_sigma_k_per_m": SENSOR,
        "temperature_c": 15.0,
        "pressure_hpa": 1013.25,
    }
    w = targets["sensor"].weather
    assert w["vertical_gradient_k_per_m_now"] == recorded.vertical_gradient_k_per_m
    assert w["vertical_gradient_k_per_m_reference"] == 0.0  # no fields: isothermal air
    assert w["gradients_recorded_reference"] is False and w["gradients_recorded_now"]
    assert w["gradient_sigma_k_per_m_now"] == SENSOR
    assert w["refraction_offset_rms_px"] > 0.05  # px
    assert targets["exact"].weather["refraction_sigma_rms_px"] == 0.0
    # Epochs without weather fields: no correction, no record, no note.
    assert targets["still"].weather == {} and targets["uncorrected"].weather == {}
    m = measure_epoch(small, None, None, targets=targets["sensor"], **SOLVE)
    assert m.summary()["air"]["gradient_sigma_k_per_m_now"] == SENSOR
    assert any(n.startswith("refraction corrected") and "reference recorded no gradients: "
               "not recorded" in n for n in m.notes)  # fmt: skip
    still = measure_epoch(small, None, None, targets=targets["still"], **SOLVE)
    assert still.summary()["air"] is None
    assert not any("refraction" in n for n in still.notes)


def test_local_vertical_follows_the_frame():
    # -y up at the horizon when +x raises the elevation (gravity along +y).
    assert local_up(0.0) == pytest.approx((0.0, -1.0, 0.0))
    assert local_up(0.0, x_axis_raises_elevation=False) == pytest.approx((0.0, 1.0, 0.0))
    assert local_up(30.0) == pytest.approx((0.0, -math.sqrt(3) / 2, 0.5))


def test_recorded_weather_refuses_bad_fields():
    with pytest.raises(InputError, match="no elevation_deg"):
        recorded_weather({"vertical_gradient_k_per_m": 0.1})
    with pytest.raises(InputError, match="radial_gradient_k_per_m"):
        recorded_weather({"elevation_deg": 45.0, "radial_gradient_k_per_m": "warm"})
    with pytest.raises(InputError, match="gradient_sigma_k_per_m"):
        recorded_weather(
            {"elevation_deg": 45.0, "radial_gradient_k_per_m": 0.1, "gradient_sigma_k_per_m": -1}
        )
    # Any gradient or its sigma needs the vertical (the hydrostatic term lies along it).
    with pytest.raises(InputError, match="radial_gradient_k_per_m but no elevation_deg"):
        recorded_weather({"radial_gradient_k_per_m": 0.05})
    with pytest.raises(InputError, match="gradient_sigma_k_per_m but no elevation_deg"):
        recorded_weather({"gradient_sigma_k_per_m": 0.01})
    # A sigma without gradients is kept: isothermal air recorded with that error.
    w, s = recorded_weather({"elevation_deg": 30.0, "gradient_sigma_k_per_m": 0.01})
    assert (w.vertical_gradient_k_per_m, s, w.up) == (0.0, 0.01, local_up(30.0))


def test_simulate_epoch_writes_the_recorded_gradients(tmp_path):
    def cli(*args):
        result = CliRunner().invoke(app, [str(a) for a in args])
        assert result.exit_code == 0, result.output
        return result

    tel = ["--telescope", "generic-small", "--elevation-deg", "50", "--exposures", "1"]
    air = ["--vertical-gradient-k-per-m", "30", "--radial-gradient-k-per-m", "15"]
    cli("simulate", "epoch", *tel, *air, "--gradient-error-k-per-m", "3", "--seed", "4",
        "--no-gravity", "--out", tmp_path / "ep")  # fmt: skip
    meta = read_epoch(tmp_path / "ep").meta
    truth = read_truth(tmp_path / "ep")["air"]
    assert (truth["vertical_gradient_k_per_m"], truth["radial_gradient_k_per_m"]) == (30.0, 15.0)
    assert truth["up"] == pytest.approx(local_up(50.0))
    # Recorded: the truth plus the sensors' error (a draw of --seed), and its sigma.
    got = np.array([meta["vertical_gradient_k_per_m"], meta["radial_gradient_k_per_m"]])
    assert np.all(np.abs(got - [30.0, 15.0]) < 4 * 3.0) and np.all(got != [30.0, 15.0])
    assert meta["gradient_sigma_k_per_m"] == 3.0
    # Without gradients: isothermal air, recorded as such (the pressure's fall with
    # height bends it too, and a pair at two elevations is corrected for it).
    cli("simulate", "epoch", *tel, "--reference", "--seed", "4", "--out", tmp_path / "ref")
    ref = read_epoch(tmp_path / "ref").meta
    assert (ref["vertical_gradient_k_per_m"], ref["gradient_sigma_k_per_m"]) == (0.0, 0.0)
    args = ["simulate", "epoch", *tel, "--reference", "--gradient-error-k-per-m", "-1"]
    bad = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "K/m" in bad.output


def test_a_pair_needs_both_elevations_once_one_records_air():
    # The reference records nothing and no elevation: its hydrostatic bend is unknown.
    from types import SimpleNamespace

    from dishsurf.photogrammetry.epoch import _recorded_air

    tel = load_telescope("generic-small")
    now = SimpleNamespace(meta={"elevation_deg": 30.0, "vertical_gradient_k_per_m": 0.1})
    with pytest.raises(InputError, match="reference records no elevation_deg"):
        _recorded_air(tel, SimpleNamespace(meta={}), now)
    got = _recorded_air(tel, SimpleNamespace(meta={"elevation_deg": 60.0}), now)
    assert got[1].up == local_up(60.0) and got[4] == ("reference",)
    assert _recorded_air(tel, SimpleNamespace(meta={}), SimpleNamespace(meta={})) is None
