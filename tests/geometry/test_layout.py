import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.geometry.layout import PanelLayout
from dishsurf.geometry.paraboloid import sag

QTT_BOUNDARIES = (
    6.0,
    8.65,
    11.15,
    13.65,
    15.95,
    18.25,
    20.7,
    23.15,
    25.7,
    28.25,
    30.95,
    33.65,
    36.375,
    39.1,
    41.675,
    44.25,
    46.475,
    48.7,
    50.85,
    53.0,
    55.0,
)
QTT_PANELS = (32,) * 4 + (64,) * 4 + (128,) * 12


@pytest.fixture
def qtt():
    return PanelLayout(QTT_BOUNDARIES, QTT_PANELS)


def test_qtt_counts(qtt):
    assert len(qtt.panels) == 1920
    assert len(qtt.actuators) == 2048
    per_boundary = np.bincount(qtt.actuators.boundary)
    assert per_boundary.tolist() == [32] * 4 + [64] * 4 + [128] * 13
    assert len(qtt.corner_points(36.3)) == 1920


def test_panel_corners_are_the_right_actuators(qtt):
    p, a = qtt.panels, qtt.actuators
    for k in np.random.default_rng(0).choice(len(p), 50, replace=False):
        c = p.corners[k]
        assert len(set(c.tolist())) == 4
        assert np.allclose(
            a.radius_m[c], [p.r_inner_m[k], p.r_inner_m[k], p.r_outer_m[k], p.r_outer_m[k]]
        )
        phi = np.mod(
            [p.phi_start_rad[k], p.phi_end_rad[k], p.phi_end_rad[k], p.phi_start_rad[k]], 2 * np.pi
        )
        assert np.allclose(np.exp(1j * a.azimuth_rad[c]), np.exp(1j * phi), atol=1e-12)
    # Every actuator carries at least one panel corner; shared ones up to four.
    uses = np.bincount(p.corners.ravel(), minlength=len(a))
    assert uses.min() >= 1 and uses.max() == 4
    assert uses.sum() == 4 * len(p)


def test_corner_points_are_on_the_surface_and_at_actuators(qtt):
    pts = qtt.corner_points(36.3)
    assert np.allclose(pts[:, 2], sag(pts[:, 0], pts[:, 1], 36.3))
    act = qtt.actuators.xyz(36.3)
    d = np.linalg.norm(pts[:, None, :] - act[None, :, :], axis=2).min(axis=1)
    assert d.max() < 1e-9


@pytest.mark.parametrize(
    ("boundaries", "panels", "message"),
    [
        ((1.0, 2.0, 1.5), (8, 8), "increasing"),
        ((1.0, 2.0, 3.0), (8,), "need 2 panel counts"),
        ((1.0, 2.0, 3.0), (8, 12), "divide"),
        ((1.0, 2.0), (0,), "whole numbers"),
    ],
)
def test_bad_layouts_are_refused(boundaries, panels, message):
    with pytest.raises(InputError, match=message):
        PanelLayout(boundaries, panels)
