"""Coverage: the paper's cameras fail, the feasible QTT system passes."""

import tomllib
from importlib import resources

import numpy as np
import pytest

from dishsurf.design.coverage import coverage
from dishsurf.telescope import load_telescope, telescope_from_dict


def test_the_papers_cameras_cannot_see_their_targets():
    tel = load_telescope("qtt-paper")
    cov = coverage(tel)
    c1 = next(c for c in cov.cameras if c.id == "U01C1")
    c2 = next(c for c in cov.cameras if c.id == "U01C2")
    # DESIGN.md s4: each camera sees about 1 of its 15 targets on a 13.1 x 9.6 mm sensor.
    assert len(c1.targets) == 15 and c1.on_sensor.sum() <= 2
    assert c2.on_sensor.sum() <= 2
    # Camera 1 needs about 32 x 65 deg of field, and has 12.5 x 9.1.
    assert np.degrees(c1.fov_needed_rad[1]) > 60 > 5 * np.degrees(c1.fov_rad[1])
    # Normal-facing outer targets are seen beyond 60 deg from the hub.
    assert np.degrees(c2.incidence_rad.max()) > 65
    assert len(cov.unseen) > 280
    assert not np.isfinite(cov.predicted_rms_normal_m)


def test_the_feasible_qtt_system_passes_every_check():
    tel = load_telescope("qtt")
    cov = coverage(tel)
    m = tel.measurement
    assert len(cov.unseen) == 0
    for c in cov.cameras:
        assert c.on_sensor.all(), c.id
        assert np.degrees(c.incidence_rad.max()) <= m.max_incidence_deg
        assert np.all(c.spacing_px > 2 * c.image_major_px.max())
    assert cov.predicted_rms_normal_m * 1e3 <= m.normal_rms_budget_mm
    assert cov.predicted_rms_normal_m * 1e3 == pytest.approx(0.0102, abs=2e-4)
    assert cov.epoch_time_s <= m.epoch_budget_s
    assert np.count_nonzero(cov.n_valid_cameras >= 2) == 32  # T6 on every line


def test_exposures_average_down_the_prediction():
    tel = load_telescope("generic-small")
    cov1 = coverage(tel)
    assert len(cov1.unseen) == 0
    assert cov1.predicted_rms_normal_m * 1e3 <= tel.measurement.normal_rms_budget_mm
    text = (resources.files("dishsurf") / "data" / "telescopes" / "generic-small.toml").read_text()
    data = tomllib.loads(text)
    assert data["cameras"][0]["exposures"] == 4
    data["cameras"][0]["exposures"] = 1
    cov1 = coverage(telescope_from_dict(data))
    sigma4 = coverage(tel).cameras[0].sigma_normal_m
    assert np.allclose(sigma4, cov1.cameras[0].sigma_normal_m / 2)
