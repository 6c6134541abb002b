"""The datum: the dish frame from a survey, its covariance, and its refusals."""

import numpy as np
import pytest

from dishsurf.errors import InputError
from dishsurf.io.survey import Survey
from dishsurf.simulate.survey import simulate_survey, telescope_points
from dishsurf.surface.datum import realise_datum
from dishsurf.telescope import load_telescope

F = 36.3  # m, qtt-stereo's focal length
RIM = {"L01T11": 0.0, "L09T11": np.pi / 2, "L17T11": np.pi, "L25T11": 1.5 * np.pi}


@pytest.fixture(scope="module")
def dish():
    """qtt-stereo's targets on eight radial lines all round: ids, positions, facings."""
    tel = load_telescope("qtt-stereo")
    ids = [k for k in tel.target_table.ids if int(k[1:3]) % 4 == 1]
    xyz, facing = telescope_points(tel, ids)
    return ids, xyz, facing


def _frame_error(datum, draw):
    """(omega, t) of the realised frame against the true one (the instrument's truth)."""
    omega = (datum.rotation * draw.rotation).as_rotvec()
    t = datum.rotation.apply(draw.shift_m * draw.scale - datum.vertex_m)
    return np.concatenate([omega, t])


def test_frame_errors_match_the_covariance(dish):
    ids, xyz, facing = dish
    d2 = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        draw = simulate_survey(xyz, facing, ids, rng=rng, scale_sigma=0.0, blunders=2)
        datum = realise_datum(draw.survey, dish_ids=ids, azimuth=RIM)
        # A blunder on the paraboloid's normal is dropped, the others are harmless.
        assert set(datum.rejected_ids) <= set(draw.blunder_ids)
        e = _frame_error(datum, draw)
        d2.append(e @ np.linalg.solve(datum.covariance, e))
        # The true targets land on the design paraboloid: well within a millimetre.
        on = datum.to_dish(draw.survey.xyz_m)
        r2 = on[:, 0] ** 2 + on[:, 1] ** 2
        good = ~np.isin(ids, draw.blunder_ids)
        assert np.max(np.abs(on[good, 2] - r2[good] / (4 * F))) < 1e-3  # m
    # chi-square(6): mean 6, its 12-draw mean has a sigma of 1.
    assert 3.0 <= np.mean(d2) <= 9.0


def _survey(xyz, sigma=1e-4, seed=0):
    rng = np.random.default_rng(seed)
    pts = xyz + rng.normal(scale=sigma, size=xyz.shape)
    return Survey(tuple(f"P{i}" for i in range(len(xyz))), pts, np.full(len(xyz), sigma))


def _paraboloid(r, phi):
    x, y = (r * np.cos(phi)).ravel(), (r * np.sin(phi)).ravel()
    return np.column_stack([x, y, (x**2 + y**2) / (4 * F)])


def _refusal(survey, **kw):
    kw.setdefault("dish_ids", survey.ids)
    kw.setdefault("azimuth", {"P0": 0.0})
    with pytest.raises(InputError) as exc:
        realise_datum(survey, **kw)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


GRID = _paraboloid(*np.meshgrid([10.0, 25.0, 40.0, 55.0], np.radians(np.arange(0, 360, 30))))


def test_points_on_one_ring_are_refused():
    ring = _paraboloid(np.full(12, 30.0), np.radians(np.arange(0, 360, 30)))
    assert "datum undetermined by the dish points" in _refusal(_survey(ring))


def test_no_azimuth_point_is_refused():
    assert "no azimuth point" in _refusal(_survey(GRID), azimuth={})
    assert "'Q7' not surveyed" in _refusal(_survey(GRID), azimuth={"Q7": 0.0})


def test_azimuth_point_at_the_axis_is_refused():
    s = _survey(np.vstack([GRID, [[0.0, 0.0005, 0.0]]]))
    msg = _refusal(s, dish_ids=s.ids[:-1], azimuth={s.ids[-1]: 0.0})
    assert "known to" in msg and "expected at most 0.01 rad" in msg


def test_disagreeing_azimuth_points_are_refused_and_a_third_decides():
    s = _survey(GRID)
    # P1 sits at 0 deg on the 25 m ring; claim 1 deg for it.
    two = {"P0": 0.0, "P1": np.radians(1.0)}
    assert "disagree" in _refusal(s, azimuth=two)
    d = realise_datum(s, dish_ids=s.ids, azimuth={**two, "P2": 0.0})
    assert d.azimuth_ids == ("P0", "P2") and "P1" in d.rejected_ids


@pytest.mark.parametrize(
    ("true_sigma", "words"), [(2e-4, "reduced chi-square"), (1e-3, "dish points lie beyond 5")]
)
def test_residual_beyond_the_sigmas_is_refused(true_sigma, words):
    # Errors 2x the stated sigma: the chi-square says so; 10x: half the points would be
    # "blunders", which says the sigmas are wrong.
    s = _survey(GRID, sigma=true_sigma)
    claimed = Survey(s.ids, s.xyz_m, np.full(len(s), 1e-4))
    msg = _refusal(claimed)
    assert "exceeds the survey's sigmas 0.100 mm" in msg and words in msg


def test_too_few_dish_points_are_refused():
    s = _survey(GRID)
    assert "6 dish points; expected at least 7" in _refusal(s, dish_ids=s.ids[:6])
