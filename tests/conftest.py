"""Shared synthetic truth: dishes with known shape, pose and errors."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from dishsurf.geometry.frames import DishPose
from dishsurf.simulate.points import paraboloid_cloud

# The service's fixtures: a conftest.py in tests/service would take this module's name
# (``conftest``), which other tests import their helpers from.
pytest_plugins = ["service.service_fixtures"]


def dish_points(rng, n, focal_length, diameter, *, error_m=0.0, centre=(0.0, 0.0)):
    """``n`` points over a circular aperture (dish frame) and their normal errors."""
    cloud = paraboloid_cloud(n, focal_length, diameter, error_m=error_m, centre_m=centre, rng=rng)
    return cloud.points_m, cloud.normal_errors_m


@pytest.fixture
def paper_case():
    """seeds/003 s3.1: F = 8.75 m, 30 deg about x then 45 deg about y (passive, so
    -30 and -45 deg here), vertex at (1, 2, 3) m, errors up to 0.5 mm; 1000 points
    over D = 25 m (the paper gives neither)."""
    rng = np.random.default_rng(2010)
    pts, err = dish_points(rng, 1000, 8.75, 25.0, error_m=0.5e-3)
    pose = DishPose(np.radians(-30.0), np.radians(-45.0), np.array([1.0, 2.0, 3.0]))
    return pose.from_dish(pts), pose, err


@pytest.fixture(scope="session")
def epochs(tmp_path_factory):
    """generic-small epochs for the command-line tests of outputs (tests/cli).

    Folders ref, e2, e3, old-result (e2), new-result (e3) and files old.csv, new.csv;
    shared by the tests: a test that changes one copies it first.
    """
    from cli.epochs_support import simulate_epochs

    return simulate_epochs(tmp_path_factory.mktemp("epochs"))


# Every property test draws the same examples on every run (derandomised), so the
# suite's verdict is a property of the code, not of the day's draw; set
# HYPOTHESIS_PROFILE_DEFAULT=explore to search afresh (and keep what fails as an @example).
settings.register_profile("fixed", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE_DEFAULT", "fixed"))

# Hypothesis profiles for the readers' fuzz tests (tests/fuzz): "ci" in the suite,
# "thorough" with HYPOTHESIS_PROFILE=thorough. Only tests that ask for one use it.
settings.register_profile(
    "ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "thorough", max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
