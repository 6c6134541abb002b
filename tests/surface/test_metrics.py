import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.surface import metrics


def test_rms_and_peak_to_valley():
    assert metrics.rms([1.0, -1.0, 1.0, -1.0]) == 1.0
    assert metrics.rms([1.0, 3.0], weights=[3.0, 1.0]) == pytest.approx(np.sqrt((3 + 9) / 4))
    assert metrics.peak_to_valley([-0.2, 0.5, 0.1]) == pytest.approx(0.7)
    with pytest.raises(InputError, match="NaN"):
        metrics.rms([1.0, np.nan])
    with pytest.raises(InputError, match="weights"):
        metrics.rms([1.0, 2.0], weights=[-1.0, 1.0])


def test_ruze_efficiency_and_its_inverse():
    # The QTT requirement of seeds/000: 0.2 mm RMS gives ~50 % at 3 mm.
    eta = metrics.ruze_efficiency(0.2e-3, 3e-3)
    assert eta == pytest.approx(np.exp(-((4 * np.pi * 0.2 / 3) ** 2)))
    assert 0.49 < eta < 0.51
    lam = metrics.shortest_wavelength(0.2e-3)
    assert metrics.ruze_efficiency(0.2e-3, lam) == pytest.approx(0.5, abs=1e-12)
    lam80 = metrics.shortest_wavelength(0.2e-3, efficiency=0.8)
    assert metrics.ruze_efficiency(0.2e-3, lam80) == pytest.approx(0.8, abs=1e-12)
    assert lam80 > lam
    with pytest.raises(InputError):
        metrics.shortest_wavelength(0.2e-3, efficiency=1.5)
    with pytest.raises(InputError):
        metrics.ruze_efficiency(0.2e-3, [3e-3, -1.0])


def test_efficiency_table_is_the_project_output_object():
    table = metrics.efficiency_table(0.1e-3, [3e-3, 7e-3])
    assert set(table) == {"wavelength_mm", "efficiency"}
    assert table["wavelength_mm"] == pytest.approx([3.0, 7.0])
    assert table["efficiency"][0] < table["efficiency"][1] < 1.0


def test_illumination_weights_taper():
    w = metrics.illumination_weights([0.0, 27.5, 55.0], diameter_m=110.0, edge_taper_db=12.0)
    assert w[0] == pytest.approx(1.0)
    assert w[2] == pytest.approx(10 ** (-12 / 20))
    assert w[0] > w[1] > w[2]


def test_area_weights_count_each_area_once():
    rng = np.random.default_rng(0)
    sparse = rng.uniform(0, 10, (200, 2))
    dense = rng.uniform(0, 1, (800, 2))  # one corner measured 4x as often in total
    xy = np.vstack([sparse, dense])
    w = metrics.area_weights(xy, cell_m=1.0)
    # The dense corner cell holds ~ 802 points yet weighs as much as any other cell.
    corner = (xy[:, 0] < 1) & (xy[:, 1] < 1)
    assert w[corner].sum() == pytest.approx(1.0)
    assert w.sum() == pytest.approx(len(np.unique(np.floor(xy), axis=0)))
    # A deviation confined to the dense corner then counts for its area, not its points.
    dev = np.where(corner, 1.0, 0.0)
    assert metrics.rms(dev, weights=w) < 0.15 < metrics.rms(dev)
