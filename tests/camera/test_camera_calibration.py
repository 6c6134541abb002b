"""Camera calibration from a survey, against synthetic truth on the qtt-stereo geometry.

The truth: as-built cameras (the designed ones moved by ~5 mm and ~2 mrad, and for
the lens test with another focal length and distortion), true target and reference
centres at their design positions. The survey of them is drawn with a laser
tracker's errors (10 ppm scale, 0.5 mm target-centre eccentricity in the target
plane, 50 um noise, 2 % blunders of 10 mm), placed anywhere, written to a file in mm
and read back; image positions are the true cameras' projections of the true centres
plus centroid noise. No rendering.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from dishsurf.camera.calibration import calibrate_camera, pose_error
from dishsurf.errors import InputError
from dishsurf.io.survey import read_survey, write_survey
from dishsurf.photogrammetry.displacement import read_normal
from dishsurf.simulate.survey import calibration_scenario
from dishsurf.surface.datum import realise_datum
from dishsurf.telescope import load_telescope

# Four units a quarter turn apart: 24 cameras, ~230 points, a datum all round.
UNITS = (1, 5, 9, 13)
# Rim targets at their design azimuths fix the rotation about the axis.
AZIMUTH = {"L01T11": 0.0, "L09T11": np.pi / 2, "L17T11": np.pi, "L25T11": 1.5 * np.pi}
CENTROID_PX = 0.05
SCALE_SIGMA = 1e-5  # 10 ppm


@pytest.fixture(scope="module")
def tel():
    return load_telescope("qtt-stereo")


def _calibrated(tel, tmp_path, seed, *, units, intrinsics=False, lens=None, blunder_rate=0.02):
    """One survey draw, through a file, and every camera of the units calibrated from it.

    Returns the survey draw, the datum and a list of (view, result).
    """
    rng = np.random.default_rng(seed)
    tt, rt = tel.target_table, tel.reference_table
    scenario = calibration_scenario(
        tel,
        units=units,
        rng=rng,
        lens=lens,
        blunder_rate=blunder_rate,
        centroid_px=CENTROID_PX,
        scale_sigma=SCALE_SIGMA,
    )
    path = tmp_path / f"survey-{seed}.csv"
    write_survey(path, scenario.draw.survey, unit="mm")
    survey = read_survey(path, known_ids=tt.ids + rt.ids)
    dish = [k for k in survey.ids if k in set(tt.ids)]
    azimuth = {k: v for k, v in AZIMUTH.items() if k in survey.ids}
    datum = realise_datum(survey, dish_ids=dish, azimuth=azimuth, scale_sigma=SCALE_SIGMA)
    pxyz, pcov = datum.survey_in_dish(survey)
    fits = []
    for view in scenario.views:
        r = survey.index(view.ids)
        cal = calibrate_camera(
            view.mounted.camera,
            view.ids,
            view.uv_px,
            CENTROID_PX,
            pxyz[r],
            pcov[r],
            intrinsics=intrinsics,
            datum=datum,
        )
        fits.append((view, cal))
    return scenario.draw, datum, fits


def test_pose_errors_pass_chi_square_and_blunders_are_named(tel, tmp_path):
    d2, p = [], []
    for seed in range(5):
        draw, datum, fits = _calibrated(tel, tmp_path, seed, units=UNITS)
        named = set(datum.rejected_ids)
        for view, cal in fits:
            assert cal.converged
            e = pose_error(cal.camera.pose, view.true.pose)
            d2.append(e @ np.linalg.solve(cal.pose_covariance, e))
            p.append(chi2.sf(d2[-1], 6))
            named |= set(cal.blunder_ids)
        # Every blunder is named (by the datum or a camera that sees it), nothing else.
        assert named == set(draw.blunder_ids), (sorted(named), draw.blunder_ids)
    assert len(p) >= 96
    assert np.mean(np.array(p) > 1e-3) >= 0.99
    # Not honest by being huge: the squared distances average near chi-square(6)'s 6
    # (the isotropic survey sigma overstates the out-of-plane error, hence below 6).
    assert 3.0 <= np.mean(d2) <= 9.0


def test_calibrated_lens_removes_the_reading_bias(tel, tmp_path):
    # Truth: focal length 0.5 % longer, radial distortion 1 % of scale at the long edge.
    _, _, fits = _calibrated(
        tel, tmp_path, 7, units=(1,), intrinsics=True, lens=(1.005, 0.01), blunder_rate=0.0
    )
    tt = tel.target_table
    s = 2e-3  # m, a known displacement along the normal
    design_bias, calibrated_bias = [], []
    for view, cal in fits:
        m, true = view.mounted, view.true
        rows = [tt.index(k) for k in cal.ids if k in set(tt.ids)]
        xyz, n = tt.xyz_m[rows], tt.normals[rows]
        offset = true.project(xyz + s * n) - true.project(xyz)
        sigma = np.full_like(offset, CENTROID_PX)
        design_bias += list(read_normal(m.camera, xyz, n, offset, sigma).dn_m / s - 1)
        calibrated_bias += list(read_normal(cal.camera, xyz, n, offset, sigma).dn_m / s - 1)
        f_true, f_est = true.intrinsics.focal_length_m, cal.camera.intrinsics.focal_length_m
        assert abs(f_est - f_true) <= 4 * cal.sigmas[cal.parameter_names.index("focal_length_m")]
    design_bias, calibrated_bias = np.array(design_bias), np.array(calibrated_bias)
    # The designed lens reads 0.5 % (focal) plus 0-1 % (distortion, by field position) long.
    assert np.all((design_bias > 0.004) & (design_bias < 0.018))
    assert 0.006 <= design_bias.mean() <= 0.013
    # The calibrated one: 0.1 % RMS (a ninth of the mean bias), 0.3 % at worst (the
    # study over 96 cameras: 0.034 % RMS, 0.24 % at worst).
    assert np.sqrt(np.mean(calibrated_bias**2)) <= 0.001
    assert np.max(np.abs(calibrated_bias)) <= 0.003


def test_too_few_points_are_refused_in_one_line(tel):
    cam = tel.cameras_mounted[0].camera
    xyz = tel.target_table.xyz_m[:5]
    args = ([f"T{i}" for i in range(5)], cam.project(xyz), 0.05, xyz, np.zeros((5, 3, 3)))
    with pytest.raises(InputError, match="5 points; expected at least 6") as exc:
        calibrate_camera(cam, *args, intrinsics=True)
    assert "\n" not in str(exc.value)
    with pytest.raises(InputError, match="expected at least 4"):
        calibrate_camera(cam, *[a[:3] if i != 2 else a for i, a in enumerate(args)])
