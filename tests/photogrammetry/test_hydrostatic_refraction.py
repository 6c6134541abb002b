"""The pressure's fall with height bends the sight lines even in isothermal air.

The truth of the bend is a shooting ray trace (full ray equation ``d/ds (n t) = grad
n``) through the exact isothermal barometric index ``n - 1 = (n0 - 1) (P(h) / P0)
(T0 / T)``, ``P(h) = P exp(-g M h / (R T))``: not the model's linearised, paraxial
integral. Two elevations of qtt-stereo (30 and 90 deg) in isothermal air: the change
of a camera's images between them, as the correction predicts it and as traced.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dishsurf.photogrammetry.refraction import (
    HYDROSTATIC_K_PER_M,
    N_MINUS_1_STANDARD,
    STANDARD_PRESSURE_HPA,
    STANDARD_TEMPERATURE_C,
    Weather,
    local_up,
    refraction_correction,
)
from dishsurf.telescope import load_telescope

T_C, P_HPA = 5.0, 900.0  # a cold, high site: both scale the bend


def _index(h_m, t_c=T_C, p_hpa=P_HPA):
    """The isothermal atmosphere's refractive index at height h (m above the camera)."""
    t, t0 = t_c + 273.15, STANDARD_TEMPERATURE_C + 273.15
    lapse = 9.80665 * 0.0289644 / 8.314462618 / t  # 1/m, g M / (R T)
    n1 = N_MINUS_1_STANDARD * (p_hpa / STANDARD_PRESSURE_HPA) * (t0 / t) * np.exp(-lapse * h_m)
    return 1.0 + n1, -lapse * n1  # n, dn/dh


def traced_shift_m(origin, target, up):
    """Apparent minus true position of a target seen from origin, by ray shooting."""
    o, p, up = (np.asarray(v, dtype=float) for v in (origin, target, up))
    chord = p - o
    length = np.linalg.norm(chord)
    c = chord / length

    def rhs(_, y):
        x, t = y[:3], y[3:]
        n, dn = _index((x - o) @ up)
        g = dn * up
        return np.concatenate([t, (g - (g @ t) * t) / n])

    def miss(d):
        sol = solve_ivp(rhs, (0.0, length * 1.001), np.concatenate([o, d]), rtol=1e-12,
                        atol=1e-14, events=lambda s, y: (y[:3] - p) @ c)  # fmt: skip
        end = sol.y_events[0][0][:3] - p
        return end - (end @ c) * c

    d = c.copy()
    for _ in range(3):  # the miss is linear in the launch angle: Newton by L
        d = d - miss(d) / length
        d /= np.linalg.norm(d)
    return length * d - chord  # at the target's range, as the camera sees it


@pytest.fixture(scope="module")
def camera_and_points():
    tel = load_telescope("qtt-stereo")
    mc = next(m for m in tel.cameras_mounted if m.id == "U01CL")  # 37-56 m lines
    return mc.camera, tel.target_table.xyz_m[mc.targets]


def test_hydrostatic_bend_between_elevations_matches_a_ray_trace(camera_and_points):
    cam, xyz = camera_and_points
    o = cam.pose.centre_m
    traced = {
        el: np.array([traced_shift_m(o, p, local_up(el)) for p in xyz]) for el in (30.0, 90.0)
    }
    want = cam.project(xyz + traced[30.0]) - cam.project(xyz + traced[90.0])  # px
    air = {"temperature_c": T_C, "pressure_hpa": P_HPA}
    now, ref = Weather(up=local_up(30.0), **air), Weather(up=local_up(90.0), **air)
    got, floor = refraction_correction(cam, xyz, now, ref)
    print(f"\ntraced {np.round(want, 5).tolist()}\nmodel  {np.round(got, 5).tolist()}")
    assert np.sqrt(np.mean(want**2)) > 0.01  # px: the reviewer's 0.01 px scale
    np.testing.assert_allclose(got, want, rtol=0, atol=0.005 * np.abs(want).max())  # px
    assert floor.max() == 0.0
    # The same elevation: it cancels exactly.
    assert np.abs(refraction_correction(cam, xyz, ref, ref)[0]).max() == 0.0


def test_hydrostatic_term_is_the_pressure_lapse_at_the_air_s_density():
    # dn/dh of the exact index at h = 0 against the model's dn/dT (dT/dh + gM/R).
    _, dn = _index(0.0)
    w = Weather(temperature_c=T_C, pressure_hpa=P_HPA)
    assert w.dn_dt_per_k * HYDROSTATIC_K_PER_M == pytest.approx(dn, rel=1e-3)
    assert HYDROSTATIC_K_PER_M == pytest.approx(0.0342, abs=1e-4)  # K/m
    # dn/dT scales as P / T^2 from the standard air's -9.65e-7 /K.
    scale = (P_HPA / 1013.25) * (288.15 / (T_C + 273.15)) ** 2
    assert w.dn_dt_per_k == pytest.approx(-2.78e-4 / 288.15 * scale, rel=1e-12)
    assert math.isclose(Weather().dn_dt_per_k, -2.78e-4 / 288.15)


def test_actuator_error_with_and_without_the_hydrostatic_term():
    # Noiseless readings of an undeformed generic-small, epoch at 30 deg against its
    # 50 deg reference, isothermal air. Its 2-6 m lines bend by nanometres, so the
    # pressure is a thousand atmospheres (the bend is linear in it): corrected by
    # the recorded air the actuators are back to the still air's error; corrected
    # by the temperature gradients alone (the term left out) they are not.
    from dishsurf.blas_threads import one_blas_thread
    from dishsurf.pipeline import measure_epoch
    from dishsurf.simulate.atmosphere import Air
    from dishsurf.simulate.readings import simulate_targets

    tel = load_telescope("generic-small")
    p = 1000.0 * STANDARD_PRESSURE_HPA
    up_now, up_ref = local_up(30.0), local_up(tel.frame.rigging_elevation_deg)
    now, ref = Weather(up=up_now, pressure_hpa=p), Weather(up=up_ref, pressure_hpa=p)
    off = {"hydrostatic_k_per_m": 0.0, "pressure_hpa": p}
    airs = {
        "still": None,
        "corrected": Air(now=now, reference=ref),
        "without": Air(
            now=now,
            reference=ref,
            recorded_now=Weather(up=up_now, **off),
            recorded_reference=Weather(up=up_ref, **off),
        ),
    }
    rms = {}
    for name, air in airs.items():
        t = simulate_targets(tel, None, rng=3, air=air, centroid_sigma_px=1e-6)
        with one_blas_thread():
            m = measure_epoch(tel, None, None, targets=t, solve_method="dense")
        rms[name] = float(np.sqrt(np.mean(m.deviation_m**2)))
    print(f"\nactuator RMS error (um): { {k: round(v * 1e6, 3) for k, v in rms.items()} }")
    assert rms["without"] > 50e-6  # m: 0.12 mm, the term's bend left in
    assert rms["corrected"] < 2e-6 and rms["corrected"] < rms["without"] / 50  # m
