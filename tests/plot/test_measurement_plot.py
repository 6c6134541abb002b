"""The one-page measurement figure: targets, solved surface, actuator strokes."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from dishsurf.errors import InputError
from dishsurf.plot.measurement import plot_measurement

RIM = 27.5  # a 55 m dish
HUB = 3.0
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _annulus(rng, n):
    """``n`` points spread uniformly in area over the annulus hub..rim, (n, 2) m."""
    r = np.sqrt(rng.uniform(HUB**2, RIM**2, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi)])


def _field_mm(xy):
    """A Zernike-like deformation (mm): astigmatism, coma, trefoil and a little focus."""
    rho = np.hypot(xy[:, 0], xy[:, 1]) / RIM
    theta = np.arctan2(xy[:, 1], xy[:, 0])
    return (
        0.35 * rho**2 * np.cos(2 * theta)
        + 0.20 * (3 * rho**3 - 2 * rho) * np.sin(theta)
        + 0.15 * rho**3 * np.cos(3 * theta)
        + 0.10 * (2 * rho**2 - 1)
    )


@pytest.fixture
def measurement():
    rng = np.random.default_rng(55)
    target_xy = _annulus(rng, 320)
    flagged = np.zeros(320, dtype=bool)
    flagged[rng.choice(320, 5, replace=False)] = True
    dn = _field_mm(target_xy) + rng.normal(0, 0.05, 320)
    dn[flagged] = np.nan
    dn[0] = 3.0  # one wild reading: the 99th-percentile scale must not follow it
    surface_xy = _annulus(rng, 6000)
    actuator_xy = _annulus(rng, 2048)
    stroke = -_field_mm(actuator_xy)
    actuator_flags = np.abs(stroke) > 0.45
    stroke = np.clip(stroke, -0.45, 0.45)
    stroke[:3] = np.nan
    actuator_flags[:3] = True
    return {
        "dish_radius_m": RIM,
        "hub_radius_m": HUB,
        "target_xy_m": target_xy,
        "target_dn_mm": dn,
        "target_flagged": flagged,
        "surface_xy_m": surface_xy,
        "surface_mm": _field_mm(surface_xy),
        "actuator_xy_m": actuator_xy,
        "stroke_mm": stroke,
        "actuator_flags": actuator_flags,
    }


def test_plot_measurement_writes_a_png(tmp_path, measurement):
    import matplotlib.pyplot as plt

    path = tmp_path / "measurement.png"
    before = set(plt.get_fignums())
    out = plot_measurement(
        path,
        **measurement,
        title="Synthetic 55 m dish",
        summary_lines=("RMS 0.21 mm after best fit", "315 of 320 targets"),
    )
    assert isinstance(out, Figure) and out.axes  # the figure, for a caller to use
    assert set(plt.get_fignums()) == before  # pyplot's figure list is left alone
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 50_000


def test_plot_measurement_without_a_path_only_returns_the_figure(tmp_path, measurement):
    from io import BytesIO

    fig = plot_measurement(None, **measurement)
    assert isinstance(fig, Figure) and not list(tmp_path.iterdir())
    buf = BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue().startswith(PNG_SIGNATURE)


def test_plot_measurement_tolerates_nan_and_flags(tmp_path, measurement):
    m = dict(measurement)
    m["target_dn_mm"] = np.where(np.arange(320) % 7 == 0, np.nan, m["target_dn_mm"])
    m["surface_mm"] = m["surface_mm"].copy()
    m["surface_mm"][::50] = np.nan
    m["stroke_mm"] = np.full(2048, np.nan)  # nothing determined
    m["actuator_flags"] = np.ones(2048, dtype=bool)
    path = tmp_path / "nan.png"
    plot_measurement(path, **m)
    assert path.read_bytes().startswith(PNG_SIGNATURE)

    # Every target flagged: an empty first panel, still a figure.
    m["target_dn_mm"] = np.full(320, np.nan)
    m["target_flagged"] = np.ones(320, dtype=bool)
    plot_measurement(path, **m)
    assert path.read_bytes().startswith(PNG_SIGNATURE)


@pytest.mark.parametrize(
    ("name", "bad", "match"),
    [
        ("target_dn_mm", np.zeros(319), "target_dn_mm"),
        ("target_flagged", np.zeros(321, dtype=bool), "target_flagged"),
        ("surface_mm", np.zeros(10), "surface_mm"),
        ("stroke_mm", np.zeros(2047), "stroke_mm"),
        ("actuator_flags", np.zeros(2049, dtype=bool), "actuator_flags"),
        ("target_xy_m", np.zeros((320, 3)), "target_xy_m"),
    ],
)
def test_plot_measurement_rejects_mismatched_lengths(tmp_path, measurement, name, bad, match):
    m = dict(measurement, **{name: bad})
    path = tmp_path / "bad.png"
    with pytest.raises(InputError, match=match) as info:
        plot_measurement(path, **m)
    assert "\n" not in str(info.value)
    assert not path.exists()


def test_plot_measurement_rejects_bad_radii(tmp_path, measurement):
    m = dict(measurement, hub_radius_m=30.0)
    with pytest.raises(InputError, match="hub_radius_m"):
        plot_measurement(tmp_path / "bad.png", **m)
